"""Drive an approved plan through the worker's own commands, with pause, take-over and retract.

No new worker command: each waypoint goes down as ``GoToConfiguration`` (curvature and plane at
once, lengths by push-pull one tube at a time, all within the worker's rate limits and safety
checks) and the next one is sent when the snapshot's commanded configuration has reached it. A
plan's length phases change one section at constant curvature, so a single waypoint per phase
is exact follow-the-leader; bend phases are split into small steps (planner.CURVATURE_WAYPOINT).

- ``pause()`` stops motion (StopMotion) and keeps the place in the plan; ``resume()`` goes on.
- ``take_over()`` stops and hands the robot to the operator: the executor sends nothing more.
- ``retract()`` drives the waypoints back from where the robot is to the start: the same path.

Qt-free; :meth:`update` is called with every snapshot (the console's timer, a headless loop or a
lock-step test) and returns the commands to send.
"""

from __future__ import annotations

import enum
from typing import TYPE_CHECKING

import numpy as np

from ppcm_gui.core import commands as cmd

if TYPE_CHECKING:
    from ppcm_gui.core.snapshot import Snapshot
    from ppcm_gui.planning.planner import Plan

#: A waypoint is reached when the commanded configuration is this close.
S_TOL_MM = 0.3
U_TOL_PER_MM = 2e-4  # curvature vector


class State(enum.Enum):
    IDLE = "idle"
    RUNNING = "running"
    PAUSED = "paused"
    RETRACTING = "retracting"
    DONE = "done"  # the view is reached
    RETRACTED = "retracted"  # back at the start
    MANUAL = "manual"  # the operator took over
    FAILED = "failed"


def reached(commanded: np.ndarray, waypoint: np.ndarray) -> bool:
    c, w = np.asarray(commanded, dtype=float), np.asarray(waypoint, dtype=float)
    uc = c[:, :1] * np.column_stack([np.cos(c[:, 1]), np.sin(c[:, 1])])
    uw = w[:, :1] * np.column_stack([np.cos(w[:, 1]), np.sin(w[:, 1])])
    return bool(
        np.all(np.abs(c[:, 2] - w[:, 2]) <= S_TOL_MM) and np.all(np.abs(uc - uw) <= U_TOL_PER_MM)
    )


class PlanExecutor:
    """Feeds a plan's waypoints to the worker one at a time (see the module docstring)."""

    def __init__(self, plan: Plan) -> None:
        self.plan = plan
        self.state = State.IDLE
        self.index = 0  # waypoint the robot is at or heading to
        self._route: list[int] = []
        self._sent: int | None = None
        self.failure = ""
        self.log: list[str] = []

    # ------------------------------------------------------------------ operator actions

    def start(self) -> None:
        if self.state not in (State.IDLE, State.PAUSED, State.RETRACTED):
            raise ValueError(f"cannot start the plan while {self.state.value}")
        self._go(list(range(self.index, len(self.plan.waypoints))), State.RUNNING)

    def pause(self) -> list[cmd.Command]:
        if self.state not in (State.RUNNING, State.RETRACTING):
            return []
        self._paused_from = self.state
        self.state = State.PAUSED
        self._sent = None
        self.log.append(f"paused at waypoint {self.index}")
        return [cmd.StopMotion()]

    def resume(self) -> None:
        if self.state is not State.PAUSED:
            raise ValueError(f"cannot resume while {self.state.value}")
        if self._paused_from is State.RETRACTING:
            self._go(list(range(self.index, -1, -1)), State.RETRACTING)
        else:
            self._go(list(range(self.index, len(self.plan.waypoints))), State.RUNNING)

    def take_over(self) -> list[cmd.Command]:
        """Stop and leave the robot to the operator (the executor sends nothing more)."""
        if self.state in (State.MANUAL, State.DONE, State.RETRACTED):
            self.state = State.MANUAL
            return []
        self.state = State.MANUAL
        self._sent = None
        self.log.append(f"operator took over at waypoint {self.index}")
        return [cmd.StopMotion()]

    def retract(self) -> None:
        """Back along the same waypoints from the current one to the start."""
        if self.state is State.MANUAL:
            raise ValueError("the operator has the robot: retract along the plan needs it back")
        self._go(list(range(self.index, -1, -1)), State.RETRACTING)

    def _go(self, route: list[int], state: State) -> None:
        self._route = route
        self._sent = None
        self.state = state
        self.log.append(f"{state.value} from waypoint {self.index}")

    # ------------------------------------------------------------------ the loop

    def update(self, snapshot: Snapshot | None) -> list[cmd.Command]:
        """Commands for this snapshot (empty when idle, paused, manual or finished)."""
        if self.state not in (State.RUNNING, State.RETRACTING) or snapshot is None:
            return []
        if snapshot.safe_stop is not None:
            self.state = State.FAILED
            self.failure = (
                f"safe stop: {snapshot.safe_stop.cause.value}: {snapshot.safe_stop.detail}"
            )
            return []
        for message in snapshot.messages:
            if message.startswith("GoToConfiguration refused"):
                self.state = State.FAILED
                self.failure = message
                return []
        while self._route and reached(snapshot.commanded, self.plan.waypoints[self._route[0]]):
            self.index = self._route.pop(0)
            self._sent = None
        if not self._route:
            self.state = State.DONE if self.state is State.RUNNING else State.RETRACTED
            self.log.append(f"{self.state.value} at waypoint {self.index}")
            return []
        target = self._route[0]
        if self._sent == target:
            return []
        self._sent = target
        w = self.plan.waypoints[target]
        rows = tuple((float(r[0]), float(r[1]), float(r[2])) for r in w)
        return [cmd.GoToConfiguration(rows)]
