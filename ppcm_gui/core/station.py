"""The drive-station interface: the one contract between the control code and any station.

The controller and worker talk to a :class:`DriveStation`; whether it is the CAN driver on real
hardware or on the simulator's virtual bus is invisible above ``ppcm_gui/devices/``.

Sign conventions (all SI-ish engineering units, mm, mm/s, N, MPa):
- ``tendon_position_mm[i]``: length tendon ``i+1`` has been paid out by its winding unit since the
  station's zero; positive lengthens the tendon inside the manipulator. A velocity command of the
  same sign pays out.
- ``ballscrew_position_mm``: gripper d along the ballscrew, 0 at the port end of area I; positive
  pushes the gripped tube out of the port (lengthens the section it drives).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

N_TENDONS = 9
STATION_SAMPLE_HZ = 500.0  # the station's feedback sample rate (protocol): its own clock
# What a simulated station offers beside the protocol: fault injection and ground truth, the
# methods a simulator handle forwards across a process boundary (and nothing else).
SIMULATOR_CALLS = frozenset(
    {
        "inject_plant_fault",
        "clear_plant_fault",
        "inject_frame_loss",
        "set_silent",
        "inject_bus_off",
        "sim_configuration",
        "sim_tensions",
        "sim_section_lengths",
        "sim_free_lengths",
        "sim_energy",
        "sim_state",
        "sim_rejects",
        "sim_stats",
        "sim_frames_per_second",
        "sim_bus_load_percent",
        "sim_contacts",  # metal14: true contacts with the scene
        "sim_clearance",  # metal14: true minimum clearance to the scene
    }
)
GRIPPERS = ("a", "b", "c", "d")


class GripperState(enum.IntEnum):
    """Confirmed state of one pneumatic gripper, as reported by the station."""

    OPEN = 0
    CLOSED = 1
    MOVING = 2  # valve switched, jaw not yet confirmed
    FAULT = 3  # no confirmation within the actuation timeout / no pressure


class StationState(enum.IntEnum):
    """Station-level mode reported in its heartbeat."""

    BOOT = 0
    READY = 1  # accepting motion commands
    SAFE_HOLD = 2  # latched: motors stopped, grippers closed, until cleared
    FAULT = 3  # latched fault; also holds


class StationFault(enum.IntFlag):
    """Fault bits the station reports (several can be active)."""

    NONE = 0
    WATCHDOG = 1 << 0  # no console heartbeat for the watchdog time
    EMERGENCY_STOP = 1 << 1  # emergency stop frame received
    INVALID_GRIPPER_COMBINATION = 1 << 2  # command violates Table I, refused
    PRESSURE_LOW = 1 << 3  # supply below the holding pressure
    MOTOR_STALL = 1 << 4  # a tendon or ballscrew motor does not follow
    TENSION_SENSOR = 1 << 5  # a load cell out of range, stuck or absent
    TENSION_LIMIT = 1 << 6  # station-side tension ceiling hit
    BALLSCREW_LIMIT = 1 << 7  # ballscrew at an end of travel
    COMMAND_INVALID = 1 << 8  # command out of range or bad counter/CRC repeatedly
    TENDON_BREAK = 1 << 9  # station-side detection of a broken tendon


@dataclass(frozen=True, slots=True)
class StationFeedback:
    """Newest complete feedback sample from the station (immutable, safe to share)."""

    t: float  # host time.perf_counter() when the sample was completed
    sample: int  # station sample counter (monotonic, wraps as the protocol defines)
    tendon_position_mm: np.ndarray  # (9,)
    tendon_tension_n: np.ndarray  # (9,)
    grippers: tuple[GripperState, GripperState, GripperState, GripperState]
    ballscrew_position_mm: float
    pressure_mpa: float
    state: StationState
    faults: StationFault

    def __post_init__(self) -> None:
        self.tendon_position_mm.setflags(write=False)
        self.tendon_tension_n.setflags(write=False)


@dataclass(frozen=True, slots=True)
class LinkHealth:
    """What the driver knows about the link; never raises, always current."""

    connected: bool  # a station heartbeat arrived within the link timeout
    heartbeat_age_s: float  # since the last station heartbeat (inf if never)
    rx_frames: int
    tx_frames: int
    dropped: dict[str, int] = field(default_factory=dict)  # reason -> count
    bus_errors: int = 0
    bus_off: bool = False
    bus_load_percent: float = 0.0  # measured over the last second, worst-case stuffing
    description: str = ""  # e.g. "virtual:ppcm (simulator)" or "socketcan:can0"
    # Bus integrity: why the driver believes a second node sends as the station ("" if not);
    # set while a violation is younger than the driver's hold time (docs/protocol.md).
    integrity: str = ""


@runtime_checkable
class DriveStation(Protocol):
    """Anything that drives the PPCM: the CAN driver (real or simulated station)."""

    def send_tendon_velocities(self, velocity_mm_s: np.ndarray) -> None:
        """Command all 9 winding units for this tick (mm/s, positive pays out)."""

    def command_drive(
        self, closed: tuple[bool, bool, bool, bool], ballscrew_velocity_mm_s: float
    ) -> None:
        """Grippers a, b, c, d (True = closed) and the ballscrew (gripper d) velocity, together.

        One call per tick sets both halves of the one drive frame, so the station never sees
        this tick's grippers with the previous tick's ballscrew velocity (Table I interlock).
        """

    def send_heartbeat(self) -> None:
        """Tell the station the console's control loop is alive (watchdog)."""

    def emergency_stop(self) -> None:
        """Highest-priority stop: station stops every motor, closes every gripper, latches."""

    def clear_faults(self) -> None:
        """Ask the station to clear latched faults (watchdog, emergency stop)."""

    def latest(self) -> StationFeedback | None:
        """Newest complete feedback sample, or None before the first one."""

    def health(self) -> LinkHealth:
        """Link supervision figures; cheap, call every tick."""

    def close(self) -> None:
        """Stop reception and release the bus; idempotent."""
