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

import can
import numpy as np

from ppcm_gui.core.config import Config
from ppcm_gui.core.station import N_TENDONS, GripperState, StationFault, StationState
from ppcm_gui.devices import secoc
from ppcm_gui.devices.protocol import (
    AliveCounters,
    BusLoadMeter,
    CounterSupervisor,
    FeedbackSample,
    FrameId,
    Protocol,
    ReceptionClock,
    default_protocol,
    encode_feedback,
    heartbeat_values,
)
from ppcm_gui.devices.sim.station_firmware import (
    ALL_CLOSED,
    ESTOP_PERSIST_S,
    HOLD_ON,
    INVALID_BURST,
    INVALID_WINDOW_S,
    FirmwareCommands,
    PlantLike,
    _LockedPlant,
    four,
    table_i_allows,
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

__all__ = [
    "ALL_CLOSED",
    "BALLSCREW_STALE_S",
    "ESTOP_PERSIST_S",
    "HOLD_ON",
    "INVALID_BURST",
    "INVALID_WINDOW_S",
    "VELOCITY_STALE_S",
    "PlantLike",
    "StationNode",
    "table_i_allows",
]


class StationNode(FirmwareCommands):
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
        self._grip = four(g != GripperState.OPEN for g in grippers)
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
            self._plant.inject(fault, tendon, **params)

    def clear_plant_fault(self, fault: Any, tendon: int | None = None) -> None:
        with self._plant_lock:
            self._plant.clear_fault(fault, tendon)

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
        value: np.ndarray = self._forward("sim_configuration")
        return value

    def sim_tensions(self) -> np.ndarray:
        value: np.ndarray = self._forward("sim_tensions")
        return value

    def sim_section_lengths(self) -> np.ndarray:
        value: np.ndarray = self._forward("sim_section_lengths")
        return value

    def sim_free_lengths(self) -> np.ndarray:
        value: np.ndarray = self._forward("sim_free_lengths")
        return value

    def sim_energy(self) -> float:
        energy: float = self._forward("sim_energy")
        return energy

    def sim_contacts(self) -> list[dict[str, Any]]:
        """Every true contact with the scene (``Plant.sim_contacts``), as plain dicts."""
        return [c.as_dict() for c in self._forward("sim_contacts")]

    def sim_clearance(self) -> Any:
        """True minimum clearance to the scene (``Plant.sim_clearance``), None without one."""
        return self._forward("sim_clearance")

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
                grippers=four(self._plant.read_grippers()),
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
