"""The four pneumatic grippers of the simulated drive station and Table I's refusal."""

from __future__ import annotations

from collections.abc import Iterable
from typing import TypeVar

from ppcm_gui.core import table_i
from ppcm_gui.core.config import Config
from ppcm_gui.core.station import GripperState

_T = TypeVar("_T")


def four(values: Iterable[_T]) -> tuple[_T, _T, _T, _T]:
    """Grippers a-d as a 4-tuple (the plant and the frame give them as a sequence)."""
    a, b, c, d = values  # ValueError on any other count
    return a, b, c, d


# Table I: gripper a, b, c closed? -> areas of gripper d allowed while d is closed. Derived from
# the one definition in devices/table_i.py (shared with the station and the console).
VALID_COMBINATIONS: dict[tuple[bool, bool, bool], frozenset[int]] = {
    abc: frozenset(a for a in row if a != 0) for abc, row in table_i.TABLE_I.items()
}


def is_valid_combination(closed_abc: tuple[bool, bool, bool], d_area: int) -> bool:
    """True if (a, b, c closed?, area of d) is one of Table I's rows with d closed."""
    abc = tuple(bool(x) for x in closed_abc)
    return d_area != 0 and table_i.allows((*abc, True), d_area)  # type: ignore[arg-type]


class Grippers:
    """Four pneumatic grippers: accepted command, jaw travel and holding, Table I refusal."""

    def __init__(self, config: Config) -> None:
        self.close_time = config.drive.gripper_close_time_s
        self.open_time = config.drive.gripper_open_time_s
        self.command: tuple[bool, bool, bool, bool] = (True, True, True, True)
        self.jaw = [1.0, 1.0, 1.0, 1.0]  # 0 open .. 1 closed

    def request(self, cmd: tuple[bool, bool, bool, bool], d_area: int) -> bool:
        """Accept a new command unless Table I forbids it (devices/table_i.py).

        Refused: d closed outside its area's row, and d open unless a, b, c are closed (or all
        four open: the power-up calibration). The previous command is kept.
        """
        if cmd == self.command:
            return True
        if not table_i.allows(cmd, d_area, calibration=True):
            return False
        self.command = cmd
        return True

    def advance(self, dt: float, pressure_ok: bool) -> None:
        if not pressure_ok:
            return  # no air: jaws cannot move
        jaw = self.jaw
        if all(j == (1.0 if c else 0.0) for j, c in zip(jaw, self.command, strict=True)):
            return  # every jaw at its command's end: nothing moves
        for i, closed in enumerate(self.command):
            target = 1.0 if closed else 0.0
            duration = self.close_time if closed else self.open_time
            if duration <= 0.0:
                self.jaw[i] = target
            else:
                delta = dt / duration + 1e-12  # absorbs rounding: n steps of T/n arrive
                self.jaw[i] = (
                    min(target, self.jaw[i] + delta) if closed else max(target, self.jaw[i] - delta)
                )

    def holding(self, pressure_ok: bool) -> tuple[bool, bool, bool, bool]:
        """Which grippers clamp their tube: fully closed and enough pressure (a, b, c, d)."""
        a, b, c, d = (j >= 1.0 and pressure_ok for j in self.jaw)
        return a, b, c, d

    def states(self, pressure_ok: bool) -> tuple[GripperState, ...]:
        out = []
        for i, closed in enumerate(self.command):
            jaw = self.jaw[i]
            if not pressure_ok and (closed or jaw > 0.0):
                out.append(GripperState.FAULT)
            elif jaw >= 1.0:
                out.append(GripperState.CLOSED)
            elif jaw <= 0.0:
                out.append(GripperState.OPEN)
            else:
                out.append(GripperState.MOVING)
        return tuple(out)
