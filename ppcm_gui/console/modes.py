"""Teleoperation modes beyond section-by-section driving: camera steering and platform motion.

Pure logic (no Qt, no threads), evaluated by the input mapper at the poll rate from the newest
measured configuration. Every mode returns a configuration velocity (3, 3) (rows proximal,
middle, distal; columns kappa_dot [1/(mm s)], phi_dot [rad/s], s_dot [mm/s]) that is within the
``[control]`` rate limits, pushes at most one section's length (the worker's push-pull rule) and
never drives a section beyond kappa_max, bend_max or its length range (the solver is
:mod:`ppcm_gui.console.bounded_solve`; retraction is :mod:`ppcm_gui.console.retraction`).
Conventions (see docs/teleoperation.md): the camera is the tip frame, it looks along +z, image
right is +x and image up is -y (as in the endoscope renderer).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ppcm_gui.console.bounded_solve import solve_mode
from ppcm_gui.console.jacobians import section_tip_position_jacobian, tip_angular_jacobian
from ppcm_gui.console.rates import (
    POLL_DT_S,
    S_DEADBAND,
    RateLimits,
    check_configuration,
    stick,
)
from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.core.config import ControlConfig


class CameraSteering:
    """Stick -> tip rotation about the camera's x/y axes, as on a videoscope.

    ``up`` turns the view up (tip z towards camera -y: rotation about +x), ``right`` turns it
    right (towards +x: rotation about +y); both in [-1, 1], full stick = ``rate_rad_s``. The
    roll about the viewing axis is left free (the manipulator is torsion-free). Only the
    curvature of ``sections`` moves (default distal only); lengths never change here.
    """

    def __init__(
        self,
        model: ManipulatorModel,
        control: ControlConfig,
        sections: Sequence[int] = (2,),
        *,
        rate_rad_s: float | None = None,
        dt: float = POLL_DT_S,
    ) -> None:
        self.model = model
        self.limits = RateLimits.from_control(control)
        self.sections = sections
        # TODO(config): a [control] key for the camera-mode turn rate; phi's limit meanwhile.
        self.rate = self.limits.phi if rate_rad_s is None else float(rate_rad_s)
        if not self.rate > 0.0:
            raise ValueError(f"rate_rad_s = {rate_rad_s!r}: expected > 0")
        self.dt = dt

    @property
    def sections(self) -> tuple[int, ...]:
        return self._sections

    @sections.setter
    def sections(self, value: Sequence[int]) -> None:
        chosen = tuple(sorted(set(value)))
        if not chosen or any(isinstance(k, bool) or k not in (0, 1, 2) for k in chosen):
            raise ValueError(f"sections = {value!r}: expected a non-empty subset of (0, 1, 2)")
        self._sections = chosen

    def velocity(self, C: object, up: float, right: float) -> np.ndarray:
        arr = check_configuration(C)
        omega = np.array([stick("up", up), stick("right", right)]) * self.rate
        if not np.any(omega):
            return np.zeros((3, 3))
        rot = self.model.tip_pose(arr)[:3, :3]
        params = [(k, j) for k in self._sections for j in (0, 1)]
        jac = tip_angular_jacobian(self.model, arr)
        # Body angular velocity about camera x and y: rows x^T and y^T of the tip rotation.
        return solve_mode(self.model, arr, rot[:, :2].T, jac, omega, params, self.limits, self.dt)


class PlatformMode:
    """Proximal and middle move the distal section like a mobile base (paper Sec. IV-B).

    ``right``/``up``/``forward`` in [-1, 1] ask the distal base (tip of the middle section) to
    move along camera +x / -y / +z at up to ``speed_mm_s``; the distal configuration is not
    touched. The worker pushes one section's length at a time, so the middle's length is used
    and the proximal's only when the middle's is at its bound.
    """

    def __init__(
        self,
        model: ManipulatorModel,
        control: ControlConfig,
        *,
        speed_mm_s: float | None = None,
        dt: float = POLL_DT_S,
    ) -> None:
        self.model = model
        self.limits = RateLimits.from_control(control)
        self.speed = self.limits.s if speed_mm_s is None else float(speed_mm_s)
        if not self.speed > 0.0:
            raise ValueError(f"speed_mm_s = {speed_mm_s!r}: expected > 0")
        self.dt = dt

    def velocity(self, C: object, right: float, up: float, forward: float) -> np.ndarray:
        arr = check_configuration(C)
        v_cam = np.array([stick("right", right), -stick("up", up), stick("forward", forward)])
        if not np.any(v_cam):
            return np.zeros((3, 3))
        v = self.model.tip_pose(arr)[:3, :3] @ (v_cam * self.speed)
        jac = section_tip_position_jacobian(self.model, arr, tip=2)
        bend = [(k, j) for k in (0, 1) for j in (0, 1)]
        for pusher in (1, 0):
            cdot = solve_mode(
                self.model, arr, np.eye(3), jac, v, [*bend, (pusher, 2)], self.limits, self.dt
            )
            if abs(cdot[pusher, 2]) >= S_DEADBAND * self.limits.s:
                return cdot
        return solve_mode(self.model, arr, np.eye(3), jac, v, bend, self.limits, self.dt)
