"""Table I of the paper: the one definition of the allowed gripper combinations (no Qt).

Imported by the console's push-pull sequencer (``control/grippers.py``), the station firmware
(``devices/sim/station_node.py``) and the physical simulator (``devices/sim/plant.py``), so the
three can never disagree. Grippers a, b, c hold tubes 1, 2, 3; gripper d rides the ballscrew and
holds the tube of the area it is in (1..3, 0 outside every area).

Allowed (a tube is never clamped by nothing):

- the four rows of Table I with d closed: (a, b, c) = (open, open, open) with d in area I,
  (closed, open, open) in II, (closed, closed, open) in III, and all closed with d anywhere;
- d open with a, b, c closed (re-gripping: every tube is held by its own gripper);
- every gripper open, *only* where the caller allows the power-up calibration (paper Sec. IV:
  the operator guides the backbone by hand while the tendons are tensioned). The station and
  the plant allow it (they cannot tell a calibration from a bug; docs/reliability.md lists the
  residual risk), the console's manual command does not.

Any other combination is invalid (Table I: "any other combination ... is invalid").
"""

from __future__ import annotations

import enum


class TubeStatus(enum.Enum):
    """Table I tube status."""

    CONTROLLABLE = "Controllable"
    MOVABLE = "Movable"
    FIXED = "Fixed"


_C, _M, _F = TubeStatus.CONTROLLABLE, TubeStatus.MOVABLE, TubeStatus.FIXED

# Table I with d closed: (a, b, c closed?) -> (d area -> tube statuses). "Any" area is 0..3.
TABLE_I: dict[tuple[bool, bool, bool], dict[int, tuple[TubeStatus, TubeStatus, TubeStatus]]] = {
    (False, False, False): {1: (_C, _M, _M)},
    (True, False, False): {2: (_F, _C, _M)},
    (True, True, False): {3: (_F, _F, _C)},
    (True, True, True): {0: (_F, _F, _F), 1: (_F, _F, _F), 2: (_F, _F, _F), 3: (_F, _F, _F)},
}
ALL_CLOSED = (True, True, True, True)
D_OPEN = (True, True, True, False)  # re-gripping
ALL_OPEN = (False, False, False, False)  # power-up calibration only

AREA_NAMES = ("outside every area", "I", "II", "III")


def describe(closed: tuple[bool, ...], d_area: int) -> str:
    """Human-readable combination, e.g. "a closed, b open, c open, d open in area II"."""
    parts = [f"{n} {'closed' if s else 'open'}" for n, s in zip("abcd", closed, strict=False)]
    where = "outside every area" if d_area == 0 else f"in area {AREA_NAMES[d_area]}"
    return f"{', '.join(parts)} (d {where})"


def refusal(
    closed: tuple[bool, bool, bool, bool], d_area: int, *, calibration: bool = False
) -> str | None:
    """Why Table I refuses (a, b, c, d closed?) with d in ``d_area``; None if allowed.

    ``calibration`` allows every gripper open (the power-up calibration).
    """
    a, b, c, d = (bool(x) for x in closed)
    if d:
        row = TABLE_I.get((a, b, c))
        if row is not None and d_area in row:
            return None
        return f"{describe((a, b, c, d), d_area)} is not a Table I state"
    if (a, b, c) == (True, True, True):
        return None
    if calibration and (a, b, c) == (False, False, False):
        return None
    return (
        f"{describe((a, b, c, d), d_area)} holds a tube by nothing: d may only open while "
        "a, b, c are closed"
    )


def allows(
    closed: tuple[bool, bool, bool, bool], d_area: int, *, calibration: bool = False
) -> bool:
    """True if Table I (plus re-gripping and, if allowed, calibration) lists the combination."""
    return refusal(closed, d_area, calibration=calibration) is None
