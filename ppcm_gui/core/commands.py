"""Typed commands from the console (or a script) to the control worker.

Commands are immutable and go through the worker's thread-safe queue; the worker applies them
between ticks. Velocity commands are a dead-man signal: the sender repeats them while the
operator holds the input, and the worker zeroes motion if no refresh arrives within
``VELOCITY_TIMEOUT_S`` (a frozen GUI therefore stops the robot).
"""

from __future__ import annotations

from dataclasses import dataclass, field

VELOCITY_TIMEOUT_S = 0.25


@dataclass(frozen=True, slots=True)
class SetSectionVelocity:
    """Configuration velocity of one section (0 proximal, 1 middle, 2 distal); others stop.

    kappa_dot in 1/(mm s), phi_dot in rad/s, s_dot in mm/s (s_dot starts a push-pull sequence).
    """

    section: int
    kappa_dot: float = 0.0
    phi_dot: float = 0.0
    s_dot: float = 0.0


@dataclass(frozen=True, slots=True)
class SetConfigurationVelocity:
    """Velocities of all sections at once, rows proximal/middle/distal, columns kappa, phi, s."""

    cdot: tuple[tuple[float, float, float], ...]


@dataclass(frozen=True, slots=True)
class StopMotion:
    """Zero every configuration velocity (normal stop, not latched)."""


@dataclass(frozen=True, slots=True)
class EmergencyStop:
    """Latched safe stop: tendons stop, grippers close, until acknowledged."""

    reason: str = "operator emergency stop"


@dataclass(frozen=True, slots=True)
class AcknowledgeSafeStop:
    """Operator acknowledges the safe-stop banner; clears the latch if the cause is gone."""


@dataclass(frozen=True, slots=True)
class StartCalibration:
    """Run the paper's constant-force calibration (grippers open, tendons to F_ref)."""

    section_lengths_mm: tuple[float, float, float] | None = None  # measured; None = s_min


@dataclass(frozen=True, slots=True)
class CancelCalibration:
    pass


@dataclass(frozen=True, slots=True)
class Straighten:
    """Drive every section back to zero curvature (home), keeping lengths."""


@dataclass(frozen=True, slots=True)
class GoToConfiguration:
    """Drive to a stored configuration (3x3) within the rate limits, e.g. a saved view.

    Curvature and plane move at once; the lengths follow by push-pull, one tube at a time.
    """

    configuration: tuple[tuple[float, float, float], ...]


@dataclass(frozen=True, slots=True)
class SetGrippers:
    """Manual gripper command (a, b, c, d closed?); only while no motion and valid per Table I."""

    closed: tuple[bool, bool, bool, bool]


@dataclass(frozen=True, slots=True)
class UpdateControlParams:
    """Change control parameters at run time (keys of the [control] config table)."""

    # c11 (mypy of console/script.py): values are numbers or text (compensation_mode = "group")
    changes: dict[str, float | str] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class SetCompensation:
    """Switch the PID tension compensation on or off (for the paper's comparison runs)."""

    enabled: bool


@dataclass(frozen=True, slots=True)
class ClearanceOverride:
    """Suspend (or restore) the clearance guard for a deliberate touch; always logged.

    While on, motion toward metal is neither slowed nor stopped by the guard (metal14)."""

    enabled: bool
    reason: str = ""


@dataclass(frozen=True, slots=True)
class Shutdown:
    """End the loop: stop motion, hold grippers, close the station."""


Command = (
    SetSectionVelocity
    | SetConfigurationVelocity
    | StopMotion
    | EmergencyStop
    | AcknowledgeSafeStop
    | StartCalibration
    | CancelCalibration
    | Straighten
    | GoToConfiguration
    | SetGrippers
    | UpdateControlParams
    | SetCompensation
    | ClearanceOverride
    | Shutdown
)
