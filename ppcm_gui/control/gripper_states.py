"""What a gripper state means: Table I lookups, gripper d's areas and strokes, actuator types.

Pure functions over :mod:`ppcm_gui.core.table_i` (the one Table I, shared with the station and
the plant): which tube a combination holds, fixes or lets move, where d is, how far it may
travel in an area. The push-pull sequencer (:mod:`grippers`) and the worker's snapshot use
them; :mod:`grippers` re-exports every public name, its historical home.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from ppcm_gui.core import table_i
from ppcm_gui.core.config import DriveConfig
from ppcm_gui.core.snapshot import TubeStatus
from ppcm_gui.core.station import GRIPPERS, GripperState
from ppcm_gui.core.table_i import AREA_NAMES

_C, _M, _F = TubeStatus.CONTROLLABLE, TubeStatus.MOVABLE, TubeStatus.FIXED

# Table I: the one definition (devices/table_i.py), shared with the station and the plant.
_TABLE_I = table_i.TABLE_I
# The a, b, c pattern that makes tube k+1 controllable with d in area k+1 (k = section index).
RELEASE_PATTERN: tuple[tuple[bool, bool, bool], ...] = (
    (False, False, False),
    (True, False, False),
    (True, True, False),
)
ALL_CLOSED = table_i.ALL_CLOSED
_VALID_IN_AREA = {
    area: {abc for abc, row in _TABLE_I.items() if area in row} for area in (0, 1, 2, 3)
}
_D_OPEN = table_i.D_OPEN


class InvalidGripperState(ValueError):
    """A gripper combination that Table I does not list."""


def _describe(a: bool, b: bool, c: bool, d_area: int) -> str:
    where = "d outside every area" if d_area == 0 else f"d in area {AREA_NAMES[d_area]}"
    parts = [f"{n} {'closed' if s else 'open'}" for n, s in zip("abc", (a, b, c), strict=True)]
    return f"{', '.join(parts)}, {where}"


def tube_status(
    a_closed: bool, b_closed: bool, c_closed: bool, d_area: int
) -> tuple[TubeStatus, TubeStatus, TubeStatus]:
    """Tube 1..3 statuses of a Table I state (d closed in ``d_area``; 0 = outside every area).

    Raises :class:`InvalidGripperState` naming the combination if Table I does not list it.
    """
    if isinstance(d_area, bool) or not isinstance(d_area, int | np.integer) or not 0 <= d_area <= 3:
        raise InvalidGripperState(
            f"d_area = {d_area!r}: out of range, allowed 1, 2, 3 (areas I..III) or 0 (outside)"
        )
    key = (bool(a_closed), bool(b_closed), bool(c_closed))
    row = _TABLE_I.get(key)
    if row is None or d_area not in row:
        raise InvalidGripperState(f"{_describe(*key, int(d_area))} is not a Table I state")
    return row[int(d_area)]


def physical_tube_status(
    grippers: tuple[GripperState, ...], d_area: int
) -> tuple[TubeStatus, TubeStatus, TubeStatus]:
    """What each tube can actually do given *confirmed* gripper states; never raises.

    A tube is Fixed when its own gripper is confirmed closed, Controllable when d is confirmed
    closed in its area, else Movable (a moving or faulted jaw holds nothing). On every Table I
    state with d closed this equals :func:`tube_status`; it also covers d open and transients.
    """
    d_holds = grippers[3] == GripperState.CLOSED
    out = []
    for i in range(3):
        if grippers[i] == GripperState.CLOSED:
            out.append(_F)
        elif d_holds and d_area == i + 1:
            out.append(_C)
        else:
            out.append(_M)
    return out[0], out[1], out[2]


def area_of(ballscrew_mm: float, config: DriveConfig) -> int:
    """Area 1..3 of gripper d at ``ballscrew_mm``, 0 outside; the last area includes its end."""
    x = float(ballscrew_mm)
    if not math.isfinite(x):
        raise ValueError(f"ballscrew_mm = {ballscrew_mm!r}: expected a finite position")
    b = config.area_bounds_mm
    if b[0] <= x < b[1]:
        return 1
    if b[1] <= x < b[2]:
        return 2
    if b[2] <= x <= b[3]:
        return 3
    return 0


def stroke_range(area: int, config: DriveConfig) -> tuple[float, float]:
    """Usable ballscrew stroke inside ``area`` (1..3): ``area_stroke_mm`` centred in the area.

    Centring leaves the same margin to both neighbouring areas, so d driving a tube can never
    slide across an area boundary while closed.
    """
    if not 1 <= area <= 3:
        raise ValueError(f"area = {area!r}: out of range, allowed 1..3")
    lo, hi = config.area_bounds_mm[area - 1], config.area_bounds_mm[area]
    margin = 0.5 * (hi - lo - config.area_stroke_mm)
    return lo + margin, hi - margin


class ActuatorState(enum.Enum):
    IDLE = "idle"  # all closed, holding
    CLOSING_ALL = "closing all"
    OPENING_D = "opening d"
    MOVING_D = "moving d"
    CLOSING_D = "closing d"
    RELEASING = "releasing"  # opening what Table I needs for the driven tube
    DRIVING = "driving"
    STOPPING = "stopping"  # ramping the ballscrew down before closing all
    FAULT = "fault"  # all closed, holding, until the request is released


@dataclass(frozen=True, slots=True)
class ActuatorOutput:
    gripper_cmd: tuple[bool, bool, bool, bool]  # a, b, c, d closed?
    ballscrew_velocity_mm_s: float
    moving_section: int | None  # section whose length the ballscrew changes right now
    s_dot_mm_s: float  # expected rate of that section's length (= ballscrew velocity), else 0
    tubes: tuple[TubeStatus, TubeStatus, TubeStatus]  # from the confirmed gripper states
    sequence: str  # step in progress, "" when idle
    fault: str | None  # set once when a timeout/refusal ends in all-closed
    notice: str | None = None  # set once: a normal stop or refusal worth telling the operator


Closed = tuple[bool, bool, bool, bool]  # a, b, c, d commanded closed?
Feedback = tuple[GripperState, ...]  # a, b, c, d as the station reports them


def union_closed(now: Closed, new: Closed) -> Closed:
    """Closed in either: what to close first on the way from one state to another."""
    return (now[0] or new[0], now[1] or new[1], now[2] or new[2], now[3] or new[3])


def manual_command(closed: tuple[bool, ...], area: int) -> tuple[bool, bool, bool, bool]:
    """A manual gripper command as four booleans, if allowed with d in ``area``: a Table I row
    with d closed, or d open with a, b, c closed; else :class:`InvalidGripperState` says why."""
    if len(closed) != 4:
        raise InvalidGripperState(f"closed = {closed!r}: expected 4 states (a, b, c, d)")
    cmd = (bool(closed[0]), bool(closed[1]), bool(closed[2]), bool(closed[3]))
    if cmd[3]:
        tube_status(cmd[0], cmd[1], cmd[2], area)
    elif (why := table_i.refusal(cmd, area)) is not None:
        raise InvalidGripperState(why)
    return cmd


def input_fault(
    drive: DriveConfig,
    grippers: tuple[GripperState, ...],
    pos: float,
    pressure: float,
    where: str,
) -> str | None:
    """Why the station's gripper/ballscrew feedback forbids acting now ("while ``where``")."""
    if not pressure >= drive.min_hold_pressure_mpa:  # also catches NaN
        return (
            f"supply pressure {pressure:.3g} MPa below min_hold_pressure_mpa "
            f"{drive.min_hold_pressure_mpa:g} MPa while {where}"
        )
    if not math.isfinite(pos):
        return f"ballscrew position {pos!r} is not finite while {where}"
    for name, g in zip(GRIPPERS, grippers, strict=True):
        if g == GripperState.FAULT:
            return f"gripper {name} reports FAULT while {where}"
    return None
