"""The configuration that moves the camera by the planned baseline, keeping its orientation.

No new worker command: the console sends this configuration as ``GoToConfiguration`` (the
worker's rate limits, limit checks and clearance guard apply) and later the view-A one to
return. Only curvatures change (the curvature vectors ``u = kappa (cos phi, sin phi)`` of the
three sections), never the lengths: a length change
is a push-pull re-gripping sequence, far too coarse and slow for a millimetre baseline.

Solved by damped Gauss-Newton on the kinematic model; the result is refused (ValueError naming
the residual or the limit) when the pose cannot be reached closely enough.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.measurement.motion_error import rotation_log

Array = NDArray[np.float64]
#: Accepted residual of the move: a fraction of its length, and a rotation (rad). View B's pose
#: is the *measured* one anyway; these only keep the feature in view and the path as planned.
MOVE_TOL = 0.1
MAX_TURN_RAD = math.radians(8.0)


def _u_of(c: Array) -> Array:
    out: Array = (c[:, :1] * np.column_stack([np.cos(c[:, 1]), np.sin(c[:, 1])])).reshape(6)
    return out


def _c_of(u: Array, c0: Array) -> Array:
    uu = u.reshape(3, 2)
    kappa = np.hypot(uu[:, 0], uu[:, 1])
    phi = np.where(kappa > 1e-12, np.arctan2(uu[:, 1], uu[:, 0]), c0[:, 1])
    out: Array = np.column_stack([kappa, phi, c0[:, 2]])
    return out


def _residual(model: ManipulatorModel, c: Array, mount: Array, target: Array) -> Array:
    pose = model.tip_pose(c) @ mount
    rv = rotation_log(pose[:3, :3] @ target[:3, :3].T)
    out: Array = np.concatenate([pose[:3, 3] - target[:3, 3], rv])
    return out


def baseline_configuration(
    model: ManipulatorModel,
    c_a: Array,
    move_base: Array,
    *,
    mount: Array | None = None,
    kappa_max: Array | None = None,
    max_turn_rad: float = MAX_TURN_RAD,
) -> Array:
    """(3, 3) configuration whose camera is view A's translated by ``move_base`` (mm, base
    frame), reached with the smallest curvature change (minimum-norm Gauss-Newton on the three
    translation components). The camera may turn a little (the measured pose of view B is used,
    so a known turn costs nothing) but not more than ``max_turn_rad``: the feature must stay
    in view. Holding the orientation exactly would need opposed bends of the sections, a far
    larger motion of the arm than the baseline itself. ``kappa_max`` (3,) per-section limits."""
    c0 = np.asarray(c_a, dtype=float).reshape(3, 3)
    mv = np.asarray(move_base, dtype=float).reshape(3)
    if not (np.all(np.isfinite(c0)) and np.all(np.isfinite(mv))):
        raise ValueError(f"configuration {c0.tolist()} / move {mv.tolist()}: must be finite")
    m = np.eye(4) if mount is None else np.asarray(mount, dtype=float)
    target = model.tip_pose(c0) @ m
    target[:3, 3] += mv
    u0 = _u_of(c0)
    u = u0.copy()
    h = 1e-7
    for _ in range(12):
        r = _residual(model, _c_of(u, c0), m, target)[:3]
        if np.linalg.norm(r) < 1e-4:
            break
        jac = np.zeros((3, 6))
        for i in range(6):
            du = np.zeros(6)
            du[i] = h
            jac[:, i] = (
                _residual(model, _c_of(u + du, c0), m, target)[:3]
                - _residual(model, _c_of(u - du, c0), m, target)[:3]
            ) / (2 * h)
        # minimum-norm step that also pulls u back towards view A's (null-space term)
        pinv = np.linalg.pinv(jac, rcond=1e-9)
        u = u - pinv @ r + (np.eye(6) - pinv @ jac) @ (u0 - u)
    c = _c_of(u, c0)
    res = _residual(model, c, m, target)
    length = float(np.linalg.norm(mv))
    turn = float(np.linalg.norm(res[3:]))
    if np.linalg.norm(res[:3]) > MOVE_TOL * max(length, 0.1):
        raise ValueError(
            f"baseline move {mv.round(3).tolist()} mm not reachable by bending alone: residual "
            f"{np.linalg.norm(res[:3]):.3f} mm"
        )
    if turn > max_turn_rad:
        raise ValueError(
            f"baseline move {mv.round(3).tolist()} mm turns the camera "
            f"{math.degrees(turn):.1f} deg: allowed {math.degrees(max_turn_rad):.1f} deg "
            "(the feature would leave the view)"
        )
    if kappa_max is not None:
        km = np.asarray(kappa_max, dtype=float).reshape(3)
        for k in range(3):
            if c[k, 0] > km[k]:
                raise ValueError(
                    f"baseline move needs section {k} kappa = {c[k, 0]:.5f} 1/mm: allowed "
                    f"[0, {km[k]:.5f}]"
                )
    return c
