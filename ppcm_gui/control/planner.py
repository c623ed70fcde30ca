"""The worker's goal planner: operator velocities, go-to goals and manual grippers.

It turns what the commands asked for into requests to the controller (curvature/bend rates)
and to the push-pull sequencer (which tube moves, how fast), and ends them: a velocity not
refreshed within ``VELOCITY_TIMEOUT_S`` (dead man), a go-to whose lengths are reached, a manual
gripper state once motion starts. Runs on the loop thread only; it never sends to the station.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ppcm_gui.control.clearance_guard import ClearanceGuard
from ppcm_gui.control.controller import Controller
from ppcm_gui.control.gripper_states import ALL_CLOSED, ActuatorState
from ppcm_gui.control.grippers import BackboneActuator
from ppcm_gui.core import commands as cmd
from ppcm_gui.core.station import StationFeedback

GOAL_LENGTH_TOL_MM = 0.2  # GoToConfiguration: a section length this close is reached
GOAL_LENGTH_GAIN_PER_S = 2.0  # push-pull speed per mm of remaining length error
GOAL_LENGTH_MIN_SPEED_MM_S = 0.5


class GoalPlanner:
    """What motion is asked for now; see the module docstring."""

    def __init__(
        self,
        controller: Controller,
        actuator: BackboneActuator,
        guard: ClearanceGuard,
        say: Callable[[str], None],
    ) -> None:
        self._controller = controller
        self._actuator = actuator
        self._guard = guard
        self._say = say
        self.velocity_t: float | None = None  # when the last velocity command arrived
        self.goal_lengths: np.ndarray | None = None  # GoToConfiguration's s, one tube at a time
        self.goal_section: int | None = None  # the tube being pushed toward its goal length
        self.manual_active = False  # a manual SetGrippers state is held by the actuator

    def cancel(self) -> None:
        """Forget the operator's velocity and any go-to (the caller stops the controller)."""
        self.velocity_t = None
        self.goal_lengths = None

    def set_velocity(self, cdot: np.ndarray, section: int | None, s_dot: float, now: float) -> None:
        if not np.all(np.isfinite(cdot)) or not math.isfinite(s_dot):
            raise ValueError(f"velocity must be finite, got {cdot.tolist()}, s_dot {s_dot!r}")
        for msg in self._controller.set_velocity(cdot):
            self._say(msg)
        limit = self._controller.config.control.s_rate_max_mm_s
        if abs(s_dot) > limit:
            self._say(f"s_dot {s_dot:g} mm/s clamped to {limit:g} mm/s")
            s_dot = math.copysign(limit, s_dot)
        self._actuator.request(section if s_dot else None, s_dot)
        self.velocity_t = now if (np.any(cdot[:, :2]) or s_dot) else None
        self._guard.operator(cdot, section if s_dot else None, s_dot)  # metal14 clearance guard

    def go_to(self, goal_lengths_mm: np.ndarray) -> None:
        self.goal_lengths = goal_lengths_mm
        self.goal_section = None

    def tick(self, now: float) -> None:
        """Dead man on the operator's velocity; one step of a go-to's push-pull."""
        if self.velocity_t is not None and now - self.velocity_t > cmd.VELOCITY_TIMEOUT_S:
            self.velocity_t = None
            self._controller.stop()
            self._actuator.request(None, 0.0)
            self._say(f"velocity command not refreshed within {cmd.VELOCITY_TIMEOUT_S} s: stopped")
        if self.goal_lengths is not None:
            self._request_goal_length(self.goal_lengths)

    def _request_goal_length(self, goal: np.ndarray) -> None:
        """Push-pull toward GoToConfiguration's lengths: the tube furthest off first, slowing
        as it nears (the sequencer ramps and re-grips); done within GOAL_LENGTH_TOL_MM."""
        err = goal - self._controller.commanded[:, 2]
        k = self.goal_section
        if k is None or abs(err[k]) <= GOAL_LENGTH_TOL_MM:  # finish a tube before the next
            k = int(np.argmax(np.abs(err)))
            self.goal_section = k
        if abs(err[k]) <= GOAL_LENGTH_TOL_MM:
            self.goal_lengths = self.goal_section = None
            self._actuator.request(None, 0.0)
            return
        limit = self._controller.config.control.s_rate_max_mm_s
        speed = min(limit, max(GOAL_LENGTH_MIN_SPEED_MM_S, GOAL_LENGTH_GAIN_PER_S * abs(err[k])))
        self._actuator.request(k, math.copysign(speed, err[k]))

    def set_grippers(
        self, closed: tuple[bool, ...], refusal: str, fb: StationFeedback | None
    ) -> None:
        """A manual gripper state; ``refusal`` is why motion is not allowed now ("" if it is)."""
        if len(closed) != 4:
            raise ValueError(f"closed = {closed!r}: expected 4 booleans (a, b, c, d)")
        if refusal:
            raise ValueError(refusal)
        if self._actuator.state is not ActuatorState.IDLE or self.velocity_t is not None:
            raise ValueError("grippers are set manually only while nothing moves")
        if fb is None:
            raise ValueError("no station feedback yet: gripper state unknown")
        # The actuator validates against Table I and closes the union of the present and the
        # target jaws before it opens any, so no tube is ever held by nothing in between.
        a, b, c, d = (bool(x) for x in closed)
        self._actuator.set_manual((a, b, c, d), fb.ballscrew_position_mm)
        self.manual_active = any(not x for x in closed[:3]) or not closed[3]

    def end_manual_grippers(self, fb: StationFeedback | None) -> None:
        """Motion starts from all closed: a manual gripper state does not outlive it."""
        if self.manual_active and fb is not None:
            self.manual_active = False
            self._actuator.set_manual(ALL_CLOSED, fb.ballscrew_position_mm)
