"""The drive-station firmware's command handling: decode, validate, apply, latch, clear.

A mixin of :class:`~ppcm_gui.devices.sim.station_node.StationNode` (which owns the loop, the
threads and the bus); here is what the firmware does with each received frame, and the safe
hold it latches. Also the ``PlantLike`` interface the node drives and the Table I interlock.
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections import Counter
from typing import Any
from typing import Protocol as TypingProtocol

import can
import numpy as np

from ppcm_gui.core import table_i
from ppcm_gui.core.config import Config
from ppcm_gui.core.station import GripperState, StationFault, StationState
from ppcm_gui.devices import secoc
from ppcm_gui.devices.bus_load import BusLoadMeter
from ppcm_gui.devices.protocol import (
    CONSOLE_TO_STATION,
    GRIPPER_CMD_SIGNALS,
    VELOCITY_IDS,
    VELOCITY_SIGNALS,
    CounterSupervisor,
    DropReason,
    FrameId,
    Protocol,
    ProtocolError,
    clear_auth_payload,
)
from ppcm_gui.devices.sim.pneumatics import four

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
    def read_grippers(self) -> tuple[GripperState, ...]: ...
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


class FirmwareCommands:
    """Command handling of the emulated firmware (state lives in ``StationNode``)."""

    _cfg: Config
    _proto: Protocol
    _supervisor: CounterSupervisor
    _plant: Any
    _plant_lock: threading.RLock
    _lock: threading.Lock
    _fw: threading.RLock
    _meter: BusLoadMeter
    _rx: int
    _rejects: Counter[str]
    _reject_times: list[float]
    _state: StationState
    _latched: StationFault
    _flags: StationFault
    _plant_faults: StationFault
    _freshness: int
    _estop_t: float
    _console_hb: float | None
    _watchdog_s: float
    _key: bytes
    _grip: tuple[bool, bool, bool, bool]
    _vel: np.ndarray
    _vel_t: list[float]
    _ballscrew_v: float
    _ballscrew_t: float
    _ballscrew_pos: float
    _tendon_max: float
    _ballscrew_max: float

    def _send_heartbeat(self, now: float) -> None:  # provided by the node
        raise NotImplementedError

    def _handle(self, msg: can.Message, now: float) -> None:
        """One received frame, ``now`` its reception stamp."""
        if msg.is_error_frame:
            return
        data = bytes(msg.data)
        self._meter.add(len(data), now)
        with self._lock:
            self._rx += 1
        try:
            d = self._proto.decode_received(msg, self._supervisor, now, accept=CONSOLE_TO_STATION)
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
        closed = four(bool(values[n]) for n in GRIPPER_CMD_SIGNALS)
        if table_i_allows(closed, self._area(self._ballscrew_pos)):  # position of the last period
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
