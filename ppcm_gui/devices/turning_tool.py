"""The turning tool: the motor that rotates an engine's spool during a blade-by-blade survey.

A real tool sits on the gearbox or the accessory drive and turns the spool slowly (0.1-1 rpm at
the blades); some report the spool position from an encoder, some do not. Everything the console
needs is behind :class:`TurningTool`, so the simulated tool (``devices/sim/turning.py``) and the
serial driver (``devices/serial_turning_tool.py``) plug in alike. No Qt here.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

MIN_RPM = 0.01
MAX_RPM = 5.0  # a turning tool, not a starter: refuse anything faster


class TurningToolError(RuntimeError):
    """The tool refused a command, is not connected, or answered something unexpected."""


class Direction(enum.Enum):
    """Forward turns the spool the way the engine runs (blade numbers pass in increasing order)."""

    FORWARD = 1
    REVERSE = -1

    @property
    def sign(self) -> int:
        return self.value


@dataclass(frozen=True, slots=True)
class ToolState:
    """What the console shows about the tool (status bar, panel) and checks the count against."""

    connected: bool
    running: bool
    rpm: float  # set speed at the blades, > 0
    direction: Direction
    position_deg: float | None  # spool angle from the tool's encoder, None when it has none
    indexing: bool = False  # an index-to-next-blade move is in progress
    error: str = ""

    def label(self) -> str:
        if not self.connected:
            return "turning tool: not connected"
        what = "indexing" if self.indexing else ("turning" if self.running else "stopped")
        pos = "" if self.position_deg is None else f", {self.position_deg % 360.0:.1f} deg"
        arrow = "fwd" if self.direction is Direction.FORWARD else "rev"
        return f"turning tool: {what} {self.rpm:.2f} rpm {arrow}{pos}" + (
            f" ({self.error})" if self.error else ""
        )


def check_rpm(rpm: float) -> float:
    """A speed the console may send: finite and within [MIN_RPM, MAX_RPM]."""
    if isinstance(rpm, bool) or not isinstance(rpm, int | float) or not math.isfinite(rpm):
        raise TurningToolError(f"speed = {rpm!r}: expected a number in [{MIN_RPM}, {MAX_RPM}] rpm")
    if not MIN_RPM <= rpm <= MAX_RPM:
        raise TurningToolError(f"speed = {rpm} rpm: out of range, allowed [{MIN_RPM}, {MAX_RPM}]")
    return float(rpm)


@runtime_checkable
class TurningTool(Protocol):
    """Start, stop, speed, direction, index to the next blade, and the position when known.

    ``stop`` must be safe to call at any time and from any thread: every safe stop and e-stop of
    the console calls it.
    """

    description: str

    def connect(self) -> None:
        """Open the link; raises :class:`TurningToolError` with the reason."""

    def close(self) -> None:
        """Stop the spool and release the link; idempotent."""

    def start(self) -> None:
        """Turn continuously at the set speed and direction."""

    def stop(self) -> None:
        """Stop turning (also cancels an index move)."""

    def set_speed(self, rpm: float) -> None:
        """Speed at the blades in rpm, [MIN_RPM, MAX_RPM]; applies at once when turning."""

    def set_direction(self, direction: Direction) -> None: ...

    def turn_by(self, degrees: float) -> None:
        """Turn by ``degrees`` of spool angle (signed: < 0 = reverse) at the set speed, stop."""

    def index(self, blades: int, blade_count: int) -> None:
        """Turn by ``blades`` pitches of a ``blade_count`` stage (signed: < 0 = reverse), stop."""

    def state(self) -> ToolState: ...


def index_degrees(blades: int, blade_count: int) -> float:
    """Spool angle of ``blades`` pitches of a ``blade_count`` stage (checked)."""
    if isinstance(blades, bool) or not isinstance(blades, int) or blades == 0:
        raise TurningToolError(f"index by {blades!r} blades: expected a non-zero integer")
    if isinstance(blade_count, bool) or not isinstance(blade_count, int):
        raise TurningToolError(f"blade_count = {blade_count!r}: expected an integer in [1, 500]")
    if not 1 <= blade_count <= 500:
        raise TurningToolError(f"blade_count = {blade_count}: allowed [1, 500]")
    return blades * 360.0 / blade_count
