"""``StationNode``: the drive-station firmware, emulated on a python-can bus.

It behaves like the hardware would: it only sees CAN frames, validates every command like the
firmware (ID, DLC, CRC, alive counter, range, Table I), and answers with the feedback sample
every period and a heartbeat every 20 ms. Like firmware with a CAN receive interrupt, frames
are handled as they arrive, on a receive thread of their own, and stamped at reception; the
periodic thread only steps the plant. The physics sit behind the small ``Plant`` API
(``sim/plant.py``); the node depends on nothing else of it. ``service(now)`` runs the same
firmware in lock-step on a virtual clock (no threads), for deterministic tests.

Safety behaviour (documented in docs/protocol.md and docs/reliability.md):
- no console heartbeat for ``control.link_timeout_s`` once READY -> SAFE_HOLD + WATCHDOG,
  the emergency-stop frame -> SAFE_HOLD + EMERGENCY_STOP, and every fault the station detects
  itself (pressure, stall, sensor, limits, break) -> SAFE_HOLD at once; each stops every motor,
  closes every gripper (``plant.hold()``), is announced by an immediate heartbeat (not only the
  next 20 ms one) and stays latched until ClearFaults arrives with heartbeats current and the
  cause gone;
- ride-through: a velocity group not refreshed for ``VELOCITY_STALE_S`` counts as zero, a
  moving ballscrew whose drive command is older than ``BALLSCREW_STALE_S`` too, so a late
  console stops motion (tension held) without a latch, and the next fresh command resumes it.
"""

from __future__ import annotations

import contextlib
import logging
import math
import random
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any
from typing import Protocol as TypingProtocol

import can
import numpy as np

from ppcm_gui.core import table_i
from ppcm_gui.core.config import Config
from ppcm_gui.core.station import N_TENDONS, GripperState, StationFault, StationState
from ppcm_gui.devices import secoc
from ppcm_gui.devices.protocol import (
    CONSOLE_TO_STATION,
    GRIPPER_CMD_SIGNALS,
    VELOCITY_IDS,
    VELOCITY_SIGNALS,
    AliveCounters,
    BusLoadMeter,
    CounterSupervisor,
    DropReason,
    FeedbackSample,
    FrameId,
    Protocol,
    ProtocolError,
    ReceptionClock,
    clear_auth_payload,
    default_protocol,
    encode_feedback,
    heartbeat_values,
)

log = logging.getLogger(__name__)

HEARTBEAT_HZ = 50.0
# A period that starts late integrates the whole gap (up to this), so a simulator starved by a
# loaded host stays in real time with the console; the plant splits long steps itself.
MAX_CATCH_UP_S = 0.05
# The console re-sends a moving ballscrew's drive frame every DRIVE_MOVING_REFRESH_S (10 ms);
# 2.5 refreshes without one stop the ballscrew: 25 ms at 10 mm/s is 0.25 mm of run-on at most.
BALLSCREW_STALE_S = 0.025
# Ride-through: a velocity group older than this counts as zero, so a late console stops the
# motors (tension held) without a latch, and its next fresh command resumes them. Chosen from
# the command ages measured under load (benchmarks/link_gaps.py, docs/reliability.md): p99.9
# 10.5-14 ms, max 15.4 ms with the host at load 18. Bound on run-on after the last fresh
# command: 20 mm/s x (15 ms + one 2 ms station period) = 0.34 mm of tendon travel.
VELOCITY_STALE_S = 0.015
# An emergency stop's cause persists while its frames keep coming (a held button resends at
# 50 Hz or more): a clear within this long after the last EmergencyStop frame is refused.
ESTOP_PERSIST_S = 0.02
INVALID_BURST = 5  # rejected commands within INVALID_WINDOW_S -> COMMAND_INVALID
INVALID_WINDOW_S = 0.1
ALL_CLOSED = (True, True, True, True)
# Faults the station detects itself: each holds the robot at once (latched until cleared).
HOLD_ON = (
    StationFault.PRESSURE_LOW
    | StationFault.MOTOR_STALL
    | StationFault.TENSION_SENSOR
    | StationFault.TENSION_LIMIT
    | StationFault.BALLSCREW_LIMIT
    | StationFault.TENDON_BREAK
)


class PlantLike(TypingProtocol):
    """The part of ``sim.plant.Plant`` the node uses."""

    def step(
        self,
        dt: float,
        tendon_velocity_cmd_mm_s: np.ndarray,
        ballscrew_velocity_cmd_mm_s: float,
        gripper_cmd: tuple[bool, bool, bool, bool],
    ) -> None: ...
    def read_tendon_positions(self) -> np.ndarray: ...
    def read_tensions(self) -> np.ndarray: ...
    def read_grippers(self) -> tuple[GripperState, GripperState, GripperState, GripperState]: ...
    def read_ballscrew_position(self) -> float: ...
    def read_pressure(self) -> float: ...
    def faults(self) -> StationFault: ...
    def hold(self) -> None: ...


def table_i_allows(closed: tuple[bool, bool, bool, bool], d_area: int) -> bool:
    """Firmware interlock on a gripper command (``d_area`` 1..3, 0 outside every area).

    The one Table I definition (``devices/table_i.py``): with d closed a Table I row of d's
    area; with d open a, b, c closed (re-gripping) or every gripper open (the power-up
    calibration). Nothing else: a tube is never clamped by nothing.
    """
    return table_i.allows(closed, d_area, calibration=True)


class _LockedPlant:
    """Proxy that serialises calls into the plant with the node's loop."""

    def __init__(self, plant: Any, lock: threading.RLock) -> None:
        self._plant = plant
        self._lock = lock

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._plant, name)
        if not callable(attr):
            return attr

        def locked(*args: Any, **kwargs: Any) -> Any:
            with self._lock:
                return attr(*args, **kwargs)

        return locked


class StationNode:
    """The emulated drive station: one thread, one bus, one plant."""

    def __init__(
        self,
        bus: can.BusABC,
        plant: PlantLike,
        config: Config,
        *,
        rate_hz: float = 500.0,
        seed: int = 0,
        protocol: Protocol | None = None,
        clock: Callable[[], float] = time.perf_counter,
        key: bytes | None = None,
    ) -> None:
        """``key``: the robot's pairing key (SecOC, ``devices/secoc.py``); None reads the
        user's pairing key file, as the console does, so both ends of a simulator share it."""
        if not (isinstance(rate_hz, int | float) and 10.0 <= rate_hz <= 5000.0):
            raise ValueError(f"rate_hz = {rate_hz!r}: out of range, allowed [10, 5000]")
        self._bus = bus
        self._plant = plant
        self._key = bytes(key) if key is not None else secoc.load_or_create_key()
        if len(self._key) != secoc.KEY_BYTES:
            raise ValueError(f"key: {len(self._key)} bytes, expected {secoc.KEY_BYTES}")
        self._freshness = secoc.new_freshness()  # SecOC challenge in every heartbeat
        self._estop_t = -math.inf  # last EmergencyStop frame received
        self._cfg = config
        self._clock = clock
        self._stamp = ReceptionClock(clock)
        self._proto = protocol or default_protocol()
        self.rate_hz = float(rate_hz)
        self._period = 1.0 / self.rate_hz
        self._watchdog_s = config.control.link_timeout_s
        self._velocity_stale_s = VELOCITY_STALE_S
        self._tendon_max = config.drive.tendon_speed_max_mm_s
        self._ballscrew_max = config.drive.ballscrew_speed_max_mm_s
        self._hb_interval = 1.0 / HEARTBEAT_HZ - 0.5 * self._period
        self._last_hb_sent = -math.inf
        self._counters = AliveCounters()
        self._supervisor = CounterSupervisor(self._proto.specs)
        self._meter = BusLoadMeter(config.can.bitrate)
        self._rng = random.Random(seed)
        self._plant_lock = threading.RLock()
        self._lock = threading.Lock()  # guards the statistics read by other threads
        self._fw = threading.RLock()  # firmware state: receive thread vs periodic thread
        self._tx_lock = threading.Lock()  # alive counters and the bus, from both threads
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._rx_thread: threading.Thread | None = None
        self._next_t: float | None = None  # lock-step: when the next period is due
        self._last_step: float | None = None
        # firmware state (node thread only, except the flags set by injection methods)
        self._state = StationState.BOOT
        self._latched = StationFault.NONE
        self._flags = StationFault.NONE  # COMMAND_INVALID / INVALID_GRIPPER_COMBINATION
        self._console_hb: float | None = None
        self._vel = np.zeros(N_TENDONS)
        self._vel_t = [-math.inf] * 3
        self._ballscrew_v = 0.0
        self._ballscrew_t = -math.inf
        with self._plant_lock:
            grippers = plant.read_grippers()
        self._grip = tuple(g != GripperState.OPEN for g in grippers)
        with self._plant_lock:
            self._ballscrew_pos = float(plant.read_ballscrew_position())
        self._plant_faults = StationFault.NONE
        self._reject_times: list[float] = []
        self._sample = 0
        self._periods = 0
        # fault injection
        self._loss = 0.0
        self._silent = False
        self._bus_off_until = -math.inf
        # statistics
        self._rejects: Counter[str] = Counter()
        self._tx = 0
        self._rx = 0
        self._lost = 0
        self._overruns = 0
        self._tx_errors = 0
        self._tick_errors = 0

    # --- lifecycle -----------------------------------------------------------------------

    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("StationNode already started (a stopped node cannot restart)")
        self._thread = threading.Thread(target=self._run, name="ppcm-station-node", daemon=True)
        self._rx_thread = threading.Thread(target=self._rx_run, name="ppcm-station-rx", daemon=True)
        self._rx_thread.start()
        self._thread.start()

    def stop(self) -> None:
        """Stop the loop and join it; idempotent. The bus stays open (the caller owns it)."""
        if self._thread is None:
            return
        self._stop.set()
        for t in (self._thread, self._rx_thread):
            if t is not None and t is not threading.current_thread():
                t.join(timeout=2.0)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # --- fault injection -----------------------------------------------------------------

    @property
    def plant(self) -> Any:
        """The plant for fault injection (``node.plant.inject(...)``), safe from any thread:
        every method call runs under the lock the node's loop steps the plant with."""
        return _LockedPlant(self._plant, self._plant_lock)

    def inject_plant_fault(self, fault: Any, tendon: int | None = None, **params: Any) -> None:
        """Thread-safe pass-through of ``plant.inject``."""
        with self._plant_lock:
            self._plant.inject(fault, tendon, **params)  # type: ignore[attr-defined]

    def clear_plant_fault(self, fault: Any, tendon: int | None = None) -> None:
        with self._plant_lock:
            self._plant.clear_fault(fault, tendon)  # type: ignore[attr-defined]

    def inject_frame_loss(self, percent: float) -> None:
        """Drop this fraction of transmitted frames (seeded, reproducible)."""
        if not (isinstance(percent, int | float) and 0.0 <= percent <= 100.0):
            raise ValueError(f"percent = {percent!r}: out of range, allowed [0, 100]")
        self._loss = float(percent) / 100.0

    def set_silent(self, silent: bool) -> None:
        """Stop (or resume) transmitting entirely; the node keeps receiving and running."""
        self._silent = bool(silent)

    def inject_bus_off(self, duration_s: float = 0.2) -> None:
        """Go bus-off for ``duration_s``: no transmit, no receive, then recover."""
        if not (isinstance(duration_s, int | float) and 0.0 <= duration_s <= 60.0):
            raise ValueError(f"duration_s = {duration_s!r}: out of range, allowed [0, 60]")
        self._bus_off_until = self._clock() + float(duration_s)

    # --- ground truth (tests and recordings only) ----------------------------------------

    def _forward(self, name: str) -> Any:
        with self._plant_lock:
            return getattr(self._plant, name)()

    def sim_configuration(self) -> np.ndarray:
        return self._forward("sim_configuration")

    def sim_tensions(self) -> np.ndarray:
        return self._forward("sim_tensions")

    def sim_section_lengths(self) -> np.ndarray:
        return self._forward("sim_section_lengths")

    def sim_free_lengths(self) -> np.ndarray:
        return self._forward("sim_free_lengths")

    def sim_energy(self) -> float:
        return self._forward("sim_energy")

    def sim_state(self) -> tuple[StationState, StationFault]:
        """Station mode and fault bits as the next heartbeat will report them."""
        return self._state, self._fault_bits()

    def sim_rejects(self) -> dict[str, int]:
        """Rejected received frames by reason (firmware view)."""
        with self._lock:
            return dict(self._rejects)

    def sim_stats(self) -> dict[str, float]:
        with self._lock:
            return {
                "periods": self._periods,
                "overruns": self._overruns,
                "tx_frames": self._tx,
                "rx_frames": self._rx,
                "lost_frames": self._lost,
                "tx_errors": self._tx_errors,
                "tick_errors": self._tick_errors,
            }

    def sim_frames_per_second(self) -> float:
        """Frames sent and received by the node over the last second."""
        return self._meter.frames_per_second(self._clock())

    def sim_bus_load_percent(self) -> float:
        """Worst-case-stuffing bus load over the last second, as the node sees the bus."""
        return self._meter.load_percent(self._clock())

    # --- the loop ------------------------------------------------------------------------

    def _run(self) -> None:
        """Periodic thread: sleep to each deadline, step the plant, send the sample."""
        next_t = self._clock()
        last_step = next_t
        while not self._stop.is_set():
            remaining = next_t - self._clock()
            if remaining > 0.0 and self._stop.wait(remaining):
                break
            now = self._clock()
            dt = min(now - last_step, max(MAX_CATCH_UP_S, self._period))
            last_step = now
            self._guarded_tick(now, dt)
            next_t += self._period
            late = self._clock() - next_t
            if late > self._period:  # skip missed periods instead of bursting
                with self._lock:
                    self._overruns += 1
                next_t = self._clock() + self._period

    def _rx_run(self) -> None:
        """Receive thread (the CAN interrupt): each frame handled and stamped on arrival."""
        while not self._stop.is_set():
            msg = self._recv(0.05)
            if msg is not None:
                self._handle(msg, self._stamp(msg))

    def service(self, now: float) -> None:
        """Lock-step: handle every frame waiting now, then run the period if it is due."""
        if self._thread is not None:
            raise RuntimeError("service() is for a node that was not started (lock-step)")
        while (msg := self._recv(0.0)) is not None:
            self._handle(msg, now)
        if self._next_t is None:
            self._next_t = self._last_step = now
        if now + 1e-9 < self._next_t:
            return
        assert self._last_step is not None
        dt = min(max(now - self._last_step, 1e-6), max(MAX_CATCH_UP_S, self._period))
        self._last_step = now
        self._guarded_tick(now, dt)
        self._next_t = max(self._next_t + self._period, now + 0.5 * self._period)

    def _guarded_tick(self, now: float, dt: float) -> None:
        try:
            self._tick(now, dt)
        except Exception:  # like a firmware: latch FAULT, hold, keep reporting
            with self._lock:
                self._tick_errors += 1
                first = self._tick_errors <= 3
            if first:
                log.exception("station node tick failed")
            with self._fw:
                self._enter_fault()

    def _recv(self, timeout: float) -> can.Message | None:
        if self._clock() < self._bus_off_until:
            with contextlib.suppress(can.CanError):  # bus-off: frames on the bus are not seen
                self._bus.recv(timeout)
            return None
        try:
            return self._bus.recv(timeout)
        except can.CanError as exc:
            log.debug("station node recv failed: %s", exc)
            if timeout > 0.0:
                time.sleep(min(timeout, 0.005))
            return None

    def _tick(self, now: float, dt: float) -> None:
        with self._fw:
            before = self._state
            velocity, ballscrew, grip = self._commands_now(now)
            hb_due = now - self._last_hb_sent >= self._hb_interval or self._state != before
        if hb_due:  # by time, before the plant step, so a slow period does not starve the
            self._send_heartbeat(now)  # console's supervision
        with self._plant_lock:
            self._plant.step(dt, velocity, ballscrew, grip)
            fb = FeedbackSample(
                tendon_position_mm=np.asarray(self._plant.read_tendon_positions(), dtype=float),
                tendon_tension_n=np.asarray(self._plant.read_tensions(), dtype=float),
                grippers=tuple(self._plant.read_grippers()),  # type: ignore[arg-type]
                ballscrew_position_mm=float(self._plant.read_ballscrew_position()),
                pressure_mpa=float(self._plant.read_pressure()),
            )
            plant_faults = StationFault(self._plant.faults())
        with self._fw:
            self._ballscrew_pos = fb.ballscrew_position_mm
            self._plant_faults = plant_faults
            new = plant_faults & HOLD_ON & ~self._latched
            if new:
                self._latch(new)  # hold at once, announce at once
        if new:
            self._send_heartbeat(now)
        with self._tx_lock:
            sample = self._sample
            self._sample = (self._sample + 1) % 16
        for fid, data in encode_feedback(self._proto, sample, fb):
            self._transmit(fid, data, now)

    def _commands_now(self, now: float) -> tuple[np.ndarray, float, tuple[bool, ...]]:
        """Motor and gripper commands for this period; stale commands count as zero."""
        self._periods += 1
        hb_ok = self._console_hb is not None and now - self._console_hb <= self._watchdog_s
        if self._state == StationState.BOOT and hb_ok:
            self._state = StationState.READY
        elif self._state == StationState.READY and not hb_ok:
            self._latch(StationFault.WATCHDOG)
        velocity = np.zeros(N_TENDONS)
        ballscrew = 0.0
        grip = self._grip
        if self._state == StationState.READY:
            for g in range(3):
                if now - self._vel_t[g] <= self._velocity_stale_s:
                    velocity[3 * g : 3 * g + 3] = self._vel[3 * g : 3 * g + 3]
            if now - self._ballscrew_t <= BALLSCREW_STALE_S:
                ballscrew = self._ballscrew_v
        elif self._state in (StationState.SAFE_HOLD, StationState.FAULT):
            grip = ALL_CLOSED
        return velocity, ballscrew, grip

    def _send_heartbeat(self, now: float) -> None:
        with self._fw:
            self._last_hb_sent = now
            values = heartbeat_values(self._state, self._fault_bits(), self._freshness)
        fid = FrameId.STATION_HEARTBEAT
        with self._tx_lock:
            data = self._proto.encode(fid, self._counters.next(fid), values)
        self._transmit(fid, data, now)

    def _fault_bits(self) -> StationFault:
        return self._latched | self._flags | self._plant_faults

    def _transmit(self, fid: int, data: bytes, now: float) -> None:
        if self._silent or now < self._bus_off_until:
            return
        if self._loss and self._rng.random() < self._loss:
            with self._lock:
                self._lost += 1
            return
        try:
            with self._tx_lock:
                self._bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        except can.CanError as exc:
            log.debug("station node send failed: %s", exc)
            with self._lock:
                self._tx_errors += 1
            return
        with self._lock:
            self._tx += 1
        self._meter.add(len(data), now)

    # --- commands ------------------------------------------------------------------------

    def _handle(self, msg: can.Message, now: float) -> None:
        """One received frame, ``now`` its reception stamp."""
        if msg.is_error_frame:
            return
        data = bytes(msg.data)
        self._meter.add(len(data), now)
        with self._lock:
            self._rx += 1
        try:
            d = self._proto.decode(
                msg.arbitration_id,
                data,
                accept=CONSOLE_TO_STATION,
                is_extended=msg.is_extended_id,
                is_remote=msg.is_remote_frame,
            )
            self._supervisor.check(d.frame_id, d.counter, now)
        except ProtocolError as exc:
            with self._fw:
                self._reject(exc.reason.value, now)
            return
        with self._fw:
            announce = self._dispatch(d.frame_id, d.values, now, data)
        if announce:
            self._send_heartbeat(now)

    def _dispatch(self, fid: int, values: dict[str, float], now: float, data: bytes = b"") -> bool:
        """Apply one valid command; True if the station state changed (announce it now)."""
        before = self._state
        if fid == FrameId.EMERGENCY_STOP:
            self._estop_t = now
            self._latch(StationFault.EMERGENCY_STOP)
        elif fid == FrameId.CONSOLE_HEARTBEAT:
            self._console_hb = now
        elif fid == FrameId.CLEAR_FAULTS:
            self._clear(now, values, data)
        elif fid == FrameId.DRIVE_COMMAND:
            self._drive_command(values, now)
        else:
            self._velocity_command(fid, values, now)
        return self._state != before

    def _velocity_command(self, fid: int, values: dict[str, float], now: float) -> None:
        g = VELOCITY_IDS.index(fid)
        names = VELOCITY_SIGNALS[3 * g : 3 * g + 3]
        v = np.array([values[n] for n in names])
        if np.any(np.abs(v) > self._tendon_max + 0.005):
            self._reject("over_speed_limit", now)
            return
        if self._state == StationState.READY:
            self._vel[3 * g : 3 * g + 3] = v
            self._vel_t[g] = now

    def _drive_command(self, values: dict[str, float], now: float) -> None:
        v = values["BallscrewVelocity"]
        if abs(v) > self._ballscrew_max + 0.005:
            self._reject("over_speed_limit", now)
            return
        if self._state != StationState.READY:
            return
        closed = tuple(bool(values[n]) for n in GRIPPER_CMD_SIGNALS)
        if table_i_allows(closed, self._area(self._ballscrew_pos)):  # position of the last period  # type: ignore[arg-type]
            self._grip = closed
            self._flags &= ~StationFault.INVALID_GRIPPER_COMBINATION
        else:
            self._reject("invalid_gripper_combination", now)
            self._flags |= StationFault.INVALID_GRIPPER_COMBINATION
        self._ballscrew_v = v
        self._ballscrew_t = now

    def _area(self, pos: float) -> int:
        bounds = self._cfg.drive.area_bounds_mm
        for k in range(3):
            if bounds[k] <= pos < bounds[k + 1] or (k == 2 and pos == bounds[3]):
                return k + 1
        return 0

    def _reject(self, reason: str, now: float) -> None:
        with self._lock:
            self._rejects[reason] += 1
        if reason == DropReason.UNKNOWN_ID:
            return  # other devices' traffic on a shared bus is not a bad command
        self._reject_times = [t for t in self._reject_times if now - t <= INVALID_WINDOW_S]
        self._reject_times.append(now)
        if len(self._reject_times) >= INVALID_BURST:
            self._flags |= StationFault.COMMAND_INVALID

    def _latch(self, fault: StationFault) -> None:
        self._latched |= fault
        if self._state != StationState.SAFE_HOLD:
            self._state = StationState.SAFE_HOLD
            self._freshness = secoc.new_freshness()  # a clear from before the hold is void
            with self._plant_lock:
                self._plant.hold()
        self._grip = ALL_CLOSED
        self._vel[:] = 0.0
        self._vel_t = [-math.inf] * 3
        self._ballscrew_v, self._ballscrew_t = 0.0, -math.inf

    def _enter_fault(self) -> None:
        """Internal failure (the plant step raised): no feedback, FAULT in the heartbeat."""
        if self._state != StationState.FAULT:
            self._state = StationState.FAULT
            with contextlib.suppress(Exception), self._plant_lock:
                self._plant.hold()
        self._grip = ALL_CLOSED
        self._vel[:] = 0.0
        self._vel_t = [-math.inf] * 3

    def _clear(self, now: float, values: dict[str, float], data: bytes) -> None:
        """Authenticated release (SecOC, docs/protocol.md); every refusal counted by reason.

        The challenge is renewed after every clear received, so none verifies twice.
        """
        freshness = self._freshness
        self._freshness = secoc.new_freshness()
        low = freshness % (1 << secoc.FRESHNESS_TX_BITS)
        if int(values.get("FreshnessLow", -1)) != low:
            self._reject("clear_stale_freshness", now)
            return
        mac = int(values.get("Mac", -1))
        if not secoc.verify_clear(
            self._key, FrameId.CLEAR_FAULTS, clear_auth_payload(data), freshness, mac
        ):
            self._reject("clear_bad_mac", now)
            return
        hb_ok = self._console_hb is not None and now - self._console_hb <= self._watchdog_s
        if not hb_ok:  # the watchdog's cause persists
            self._reject("clear_without_heartbeat", now)
            return
        if self._plant_faults & HOLD_ON or now - self._estop_t < ESTOP_PERSIST_S:
            self._reject("clear_while_fault_present", now)
            return
        self._latched = StationFault.NONE
        self._flags = StationFault.NONE
        self._reject_times = []
        if self._state in (StationState.SAFE_HOLD, StationState.FAULT):
            self._state = StationState.READY  # grippers stay closed until commanded
            release = getattr(self._plant, "release_hold", None)  # the plant latches hold() too
            if release is not None:
                with self._plant_lock:
                    release()
