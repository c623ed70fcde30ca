"""``CanDriveStation``: the console side of the drive-station CAN protocol.

Reception runs on a python-can ``Notifier`` thread; everything it learns is published as
immutable objects (``StationFeedback``) or copied out under a lock (``LinkHealth``), so the
control worker can read from any thread without blocking on the bus. Nothing received can
raise into the control loop: every bad frame is dropped and counted under a reason.
Send methods are called from the worker thread; bus failures are counted, not raised.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter
from collections.abc import Callable

import can
import numpy as np

from ppcm_gui.core.config import Config
from ppcm_gui.core.station import (
    N_TENDONS,
    LinkHealth,
    StationFault,
    StationFeedback,
    StationState,
)
from ppcm_gui.devices import secoc
from ppcm_gui.devices.bus_integrity import (  # noqa: F401 - the limits stay importable here
    INTEGRITY_HOLD_S,
    INTEGRITY_JUMP_SLACK_MM,
    INTEGRITY_SPEED_MARGIN,
    BusIntegrity,
)
from ppcm_gui.devices.messages import gripper_states
from ppcm_gui.devices.protocol import (
    COUNTER_MODULO,
    FEEDBACK_IDS,
    POSITION_SIGNALS,
    STATION_TO_CONSOLE,
    TENSION_SIGNALS,
    AliveCounters,
    BusLoadMeter,
    CounterSupervisor,
    DropReason,
    FrameId,
    Protocol,
    ProtocolError,
    ReceptionClock,
    default_protocol,
    drive_command_values,
    encode_clear_faults,
    encode_tendon_velocities,
)

log = logging.getLogger(__name__)

MIN_EVENT_INTERVAL_S = 0.010  # heartbeat, emergency stop, clear faults: at most 100 frames/s
MIN_DRIVE_INTERVAL_S = 0.0019  # drive command changes: at most one per 2 ms tick
DRIVE_REFRESH_S = 0.020  # drive command re-sent this often so the station sees it alive
# ... and this often while the ballscrew moves: the station stops a moving ballscrew whose
# command is 25 ms old (ride-through), so motion after the last fresh command stays bounded.
DRIVE_MOVING_REFRESH_S = 0.010
SEND_TIMEOUT_S = 0.002  # never block the control tick on a full transmit queue
BUS_OFF_AFTER_FAILED_SENDS = 10
BUS_STATE_POLL_S = 0.1
SEND_FAILED = "send_failed"  # key in LinkHealth.dropped for frames we could not transmit
RX_ERROR = "rx_error"  # key for exceptions raised by the interface while receiving
VELOCITY_LIMIT_MM_S = 100.0  # DBC range of Velocity1..9
IMPLAUSIBLE_SAMPLE = DropReason.IMPLAUSIBLE_SAMPLE.value  # key in LinkHealth.dropped
BALLSCREW_LIMIT_MM_S = 50.0  # DBC range of BallscrewVelocity


class _Receiver(can.Listener):
    """Notifier callback; swallows everything so the notifier thread never dies."""

    def __init__(self, station: CanDriveStation) -> None:
        self._station = station

    def on_message_received(self, msg: can.Message) -> None:
        try:
            self._station._on_frame(msg)
        except Exception:  # pragma: no cover - a bug in our decoder must not kill reception
            log.exception("drive-station frame handling failed")
            self._station._count(RX_ERROR)

    def on_error(self, exc: Exception) -> None:
        """Interface error while receiving: count it, back off briefly, keep the thread alive."""
        self._station._on_rx_error(exc)
        time.sleep(0.005)  # a dead interface raises on every recv; do not spin


class CanDriveStation:
    """:class:`~ppcm_gui.core.station.DriveStation` over python-can and ``ppcm.dbc``."""

    def __init__(
        self,
        bus: can.BusABC,
        config: Config,
        *,
        description: str,
        protocol: Protocol | None = None,
        owns_bus: bool = True,
        clock: Callable[[], float] = time.perf_counter,
        notifier: bool = True,
        key: bytes | None = None,
    ) -> None:
        """``notifier=False`` receives only in :meth:`poll` (lock-step runs on a virtual
        ``clock``: every timestamp and age is then in the caller's time). ``key``: the robot's
        pairing key for the authenticated ClearFaults; None reads (on first pairing creates)
        the user's pairing key file (``devices/secoc.py``)."""
        self._key = bytes(key) if key is not None else secoc.load_or_create_key()
        if len(self._key) != secoc.KEY_BYTES:
            raise ValueError(f"key: {len(self._key)} bytes, expected {secoc.KEY_BYTES}")
        self._freshness = 0  # the station's SecOC challenge from its newest heartbeat
        self._bus = bus
        self._clock = clock
        self._stamp = ReceptionClock(clock)
        self._owns_bus = owns_bus
        self._description = description
        self._link_timeout_s = config.control.link_timeout_s
        self._tendon_max = config.drive.tendon_speed_max_mm_s
        self._ballscrew_max = config.drive.ballscrew_speed_max_mm_s
        self._proto = protocol or default_protocol()
        self._counters = AliveCounters()
        self._supervisor = CounterSupervisor(self._proto.specs)
        self._meter = BusLoadMeter(config.can.bitrate)
        self._lock = threading.Lock()
        self._tx_lock = threading.Lock()
        self._closed = False
        # receive-side state (guarded by _lock)
        self._rx_frames = 0
        self._tx_frames = 0
        self._dropped: Counter[str] = Counter()
        self._bus_errors = 0
        self._failed_sends_in_row = 0
        self._bus_state_off = False
        self._bus_state_polled = -math.inf
        self._last_heartbeat: float | None = None
        self._state = StationState.BOOT
        self._faults = StationFault.NONE
        self._partial_counter: int | None = None
        self._partial: dict[str, float] = {}
        self._partial_ids: set[int] = set()
        self._sample_raw: int | None = None
        self._sample_ext = -1
        self._latest: StationFeedback | None = None
        specs = self._proto.specs
        self._integrity = BusIntegrity(  # guarded by _lock
            {fid: (specs[fid].name, specs[fid].max_rate_hz) for fid in STATION_TO_CONSOLE},
            sample_cycle_s=specs[FrameId.FEEDBACK_DRIVE].cycle_s or 0.002,
            tendon_max_mm_s=self._tendon_max,
            ballscrew_max_mm_s=self._ballscrew_max,
        )
        self._n_feedback = len(FEEDBACK_IDS)
        # send-side state (worker thread)
        self._last_sent: dict[int, float] = {}
        self._drive: tuple[tuple[bool, bool, bool, bool], float] = ((True,) * 4, 0.0)
        self._drive_active = False  # nothing sent before the first drive command
        self._drive_dirty = False
        self._listener = _Receiver(self)
        self._notifier = can.Notifier(bus, [self._listener], timeout=0.02) if notifier else None

    # --- DriveStation: commands ----------------------------------------------------------

    def send_tendon_velocities(self, velocity_mm_s: np.ndarray) -> None:
        arr = np.asarray(velocity_mm_s, dtype=float)
        if arr.shape != (N_TENDONS,):
            raise ValueError(f"velocity_mm_s shape {arr.shape}: expected ({N_TENDONS},)")
        v = arr.tolist()  # plain floats: cheaper than numpy checks on 9 values
        for i, x in enumerate(v):
            if not abs(x) <= VELOCITY_LIMIT_MM_S:  # also NaN
                raise ValueError(
                    f"velocity_mm_s[{i}] = {x!r}: out of range, allowed "
                    f"[-{VELOCITY_LIMIT_MM_S}, {VELOCITY_LIMIT_MM_S}] mm/s"
                )
        if self._closed:
            return
        with self._tx_lock:
            for fid, data in encode_tendon_velocities(self._proto, self._counters, v):
                self._send(fid, data)
            self._service_drive(self._clock())

    def command_drive(
        self, closed: tuple[bool, bool, bool, bool], ballscrew_velocity_mm_s: float
    ) -> None:
        if len(closed) != 4 or not all(isinstance(c, bool | np.bool_) for c in closed):
            raise ValueError(f"closed = {closed!r}: expected 4 booleans for grippers a, b, c, d")
        v = float(ballscrew_velocity_mm_s)
        if not math.isfinite(v) or abs(v) > BALLSCREW_LIMIT_MM_S:
            raise ValueError(
                f"ballscrew velocity_mm_s = {ballscrew_velocity_mm_s!r}: out of range, allowed "
                f"[-{BALLSCREW_LIMIT_MM_S}, {BALLSCREW_LIMIT_MM_S}] mm/s"
            )
        if self._closed:
            return
        a, b, c, d = (bool(x) for x in closed)
        pair = ((a, b, c, d), v)
        with self._tx_lock:
            if pair != self._drive or not self._drive_active:
                self._drive, self._drive_dirty = pair, True
            self._drive_active = True
            self._service_drive(self._clock())

    def send_heartbeat(self) -> None:
        self._send_event(FrameId.CONSOLE_HEARTBEAT, {})

    def emergency_stop(self) -> None:
        self._send_event(FrameId.EMERGENCY_STOP, {"Source": 1})

    def clear_faults(self) -> None:
        """Authenticated clear answering the newest heartbeat's challenge (one per 10 ms)."""
        if self._closed:
            return
        fid = FrameId.CLEAR_FAULTS
        with self._tx_lock:
            now = self._clock()
            if now - self._last_sent.get(fid, -math.inf) < MIN_EVENT_INTERVAL_S:
                return
            with self._lock:
                freshness = self._freshness
            data = encode_clear_faults(self._proto, self._counters.next(fid), self._key, freshness)
            if self._send(fid, data):
                self._last_sent[fid] = now

    # --- DriveStation: supervision -------------------------------------------------------

    def latest(self) -> StationFeedback | None:
        return self._latest

    @property
    def polled(self) -> bool:
        """True when only :meth:`poll` receives (no notifier thread): the owner must call it."""
        return self._notifier is None

    def poll(self) -> int:
        """Receive every frame waiting on the bus now (lock-step mode); returns how many."""
        n = 0
        while not self._closed:
            try:
                msg = self._bus.recv(0.0)
            except can.CanError as exc:
                self._on_rx_error(exc)
                return n
            if msg is None:
                return n
            self._listener.on_message_received(msg)
            n += 1
        return n

    def health(self) -> LinkHealth:
        now = self._clock()
        bus_off = self._poll_bus_off(now)
        with self._lock:
            age = math.inf if self._last_heartbeat is None else now - self._last_heartbeat
            return LinkHealth(
                connected=age <= self._link_timeout_s and not self._closed,
                heartbeat_age_s=age,
                rx_frames=self._rx_frames,
                tx_frames=self._tx_frames,
                dropped=dict(self._dropped),
                bus_errors=self._bus_errors,
                bus_off=bus_off,
                bus_load_percent=self._meter.load_percent(now),
                description=self._description,
                integrity=self._integrity.current(now),
            )

    def integrity_violations(self) -> int:
        """Bus-integrity violations detected since the driver opened (statistics)."""
        with self._lock:
            return self._integrity.events

    def station_state(self) -> tuple[StationState, StationFault]:
        """State and fault bits of the newest station heartbeat."""
        with self._lock:
            return self._state, self._faults

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
        if self._notifier is not None:
            self._notifier.stop(timeout=1.0)
            if self._notifier.exception is not None:
                log.warning("drive-station notifier ended with %r", self._notifier.exception)
        if self._owns_bus:
            self._bus.shutdown()

    def __enter__(self) -> CanDriveStation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- sending -------------------------------------------------------------------------

    def _send_event(self, fid: FrameId, values: dict[str, float]) -> None:
        if self._closed:
            return
        with self._tx_lock:
            now = self._clock()
            if now - self._last_sent.get(fid, -math.inf) < MIN_EVENT_INTERVAL_S:
                return  # the previous one is on the bus; this keeps the load budget
            data = self._proto.encode(fid, self._counters.next(fid), values)
            if self._send(fid, data):
                self._last_sent[fid] = now

    def _service_drive(self, now: float) -> None:
        """Send the drive command if it changed (<= 1 per tick) or is due for a refresh."""
        if not self._drive_active:
            return
        since = now - self._last_sent.get(FrameId.DRIVE_COMMAND, -math.inf)
        refresh = DRIVE_MOVING_REFRESH_S if self._drive[1] else DRIVE_REFRESH_S
        if (self._drive_dirty and since >= MIN_DRIVE_INTERVAL_S) or since >= refresh:
            fid = FrameId.DRIVE_COMMAND
            values = drive_command_values(*self._drive)
            if self._send(fid, self._proto.encode(fid, self._counters.next(fid), values)):
                self._last_sent[fid] = now
                self._drive_dirty = False

    def _send(self, fid: int, data: bytes) -> bool:
        msg = can.Message(arbitration_id=fid, data=data, is_extended_id=False)
        try:
            self._bus.send(msg, timeout=SEND_TIMEOUT_S)
        except (can.CanError, OSError) as exc:
            with self._lock:
                self._dropped[SEND_FAILED] += 1
                self._failed_sends_in_row += 1
            log.debug("send 0x%x failed: %s", fid, exc)
            return False
        with self._lock:
            self._tx_frames += 1
            self._failed_sends_in_row = 0
        self._meter.add(len(data), self._clock())
        return True

    # --- receiving (notifier thread) -----------------------------------------------------

    def _count(self, reason: str) -> None:
        with self._lock:
            self._dropped[reason] += 1

    def _on_rx_error(self, exc: Exception) -> None:
        log.debug("drive-station receive error: %s", exc)
        with self._lock:
            self._bus_errors += 1
            self._dropped[RX_ERROR] += 1

    def _on_frame(self, msg: can.Message) -> None:
        now = self._stamp(msg)  # when it arrived, not when this thread got to it
        if msg.is_error_frame:
            with self._lock:
                self._bus_errors += 1
            return
        data = msg.data
        self._meter.add(len(data), now)
        try:
            decoded = self._proto.decode_received(
                msg, self._supervisor, now, accept=STATION_TO_CONSOLE
            )
        except ProtocolError as exc:
            with self._lock:
                self._rx_frames += 1
                self._dropped[exc.reason.value] += 1
                if exc.reason in (DropReason.REPEATED_COUNTER, DropReason.STALE_COUNTER):
                    self._integrity.counter_event(msg.arbitration_id, exc.reason, now)
            return
        fid, counter, values = decoded
        with self._lock:
            self._rx_frames += 1
            self._integrity.frame(fid, now)
            if fid == FrameId.STATION_HEARTBEAT:
                self._last_heartbeat = now
                self._state = StationState(int(values["State"]))
                self._faults = StationFault(int(values["Faults"]))
                self._freshness = int(values["Freshness"])
            else:
                self._assemble(fid, counter, values, now)

    def _assemble(self, fid: int, counter: int, values: dict[str, float], now: float) -> None:
        """Merge feedback frames by sample counter; publish when all six arrived."""
        if counter != self._partial_counter:
            if self._partial_ids:
                self._dropped[DropReason.INCOMPLETE_SAMPLE.value] += 1
            self._partial_counter = counter
            self._partial = {}
            self._partial_ids = set()
        self._partial.update(values)
        self._partial_ids.add(fid)
        if len(self._partial_ids) < self._n_feedback:
            return
        v = self._partial
        self._partial_ids = set()
        self._partial_counter = None
        positions = [v[n] for n in POSITION_SIGNALS]
        ballscrew = v["BallscrewPosition"]
        if not self._integrity.plausible(counter, positions, ballscrew, now):
            self._dropped[IMPLAUSIBLE_SAMPLE] += 1
            return
        if self._sample_raw is None:
            self._sample_ext = counter
        else:
            self._sample_ext += (counter - self._sample_raw) % COUNTER_MODULO or COUNTER_MODULO
        self._sample_raw = counter
        self._latest = StationFeedback(
            t=now,
            sample=self._sample_ext,
            tendon_position_mm=np.array(positions),
            tendon_tension_n=np.array([v[n] for n in TENSION_SIGNALS]),
            grippers=gripper_states(v),
            ballscrew_position_mm=ballscrew,
            pressure_mpa=v["Pressure"],
            state=self._state,
            faults=self._faults,
        )

    def _poll_bus_off(self, now: float) -> bool:
        """Bus-off from the interface (where it reports one) or from failing sends."""
        if now - self._bus_state_polled >= BUS_STATE_POLL_S and not self._closed:
            self._bus_state_polled = now
            try:
                self._bus_state_off = self._bus.state == can.BusState.ERROR
            except Exception:  # interface cannot tell; rely on failing sends
                self._bus_state_off = False
        with self._lock:
            return self._bus_state_off or self._failed_sends_in_row >= BUS_OFF_AFTER_FAILED_SENDS
