"""Tip Jacobians of the three-section manipulator in curvature-vector coordinates.

Parameters per section are (ux, uy, s) (:mod:`ppcm_gui.console.rates`): smooth at the straight
pose, where (kappa, phi) are not. The angular one is analytic, the positional one by central
differences (cheap enough at the input poll rate and exact to O(h^2)).
"""

from __future__ import annotations

import math

import numpy as np

from ppcm_gui.console.rates import configuration_from_u, curvature_vectors
from ppcm_gui.control.kinematics import ManipulatorModel


def _hat(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _left_jacobian(r: np.ndarray) -> np.ndarray:
    """SO(3) left Jacobian: spatial angular velocity = J_l(r) r_dot for R = exp([r])."""
    theta = float(np.linalg.norm(r))
    t2 = theta * theta
    if theta < 1e-3:
        a = 0.5 - t2 / 24.0 + t2 * t2 / 720.0
        b = 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0
    else:
        a = (1.0 - math.cos(theta)) / t2
        b = (theta - math.sin(theta)) / (t2 * theta)
    h = _hat(r)
    jac: np.ndarray = np.eye(3) + a * h + b * (h @ h)
    return jac


def tip_angular_jacobian(model: ManipulatorModel, C: np.ndarray) -> np.ndarray:
    """(3, 9) world angular velocity of the tip per (ux, uy, s) of each section (analytic).

    A torsion-free arc turns about (-sin phi, cos phi, 0) by kappa ell: its rotation vector is
    ell (-uy, ux, 0), linear in u, so only the SO(3) left Jacobian and the base frames enter.
    """
    frames = model.section_frames(C)
    u = curvature_vectors(C)
    out = np.zeros((3, 9))
    for k in range(3):
        ell = float(C[k, 2]) - model.sections[k].disk_length
        r = np.array([-ell * u[k, 1], ell * u[k, 0], 0.0])
        m = frames[k][:3, :3] @ _left_jacobian(r)
        out[:, 3 * k] = m[:, 1] * ell
        out[:, 3 * k + 1] = -m[:, 0] * ell
        out[:, 3 * k + 2] = m @ np.array([-u[k, 1], u[k, 0], 0.0])
    return out


def section_tip_position_jacobian(
    model: ManipulatorModel, C: np.ndarray, tip: int, steps: tuple[float, float] = (1e-6, 1e-3)
) -> np.ndarray:
    """(3, 9) d(position of section ``tip``'s end)/d(ux, uy, s per section), central differences.

    Frames are smooth in u (not in kappa, phi), so differencing in u is exact to O(h^2) even at
    the straight pose. Columns of sections beyond ``tip`` are zero.
    """
    u = curvature_vectors(C)
    base = np.column_stack([u, C[:, 2]])
    out = np.zeros((3, 9))
    for k in range(tip):
        for j in range(3):
            h = steps[1] if j == 2 else steps[0]
            pts = []
            for sign in (1.0, -1.0):
                q = base.copy()
                q[k, j] += sign * h
                c = configuration_from_u(q[:, :2], q[:, 2], C[:, 1])
                pts.append(model.section_frames(c)[tip][:3, 3])
            out[:, 3 * k + j] = (pts[0] - pts[1]) / (2.0 * h)
    return out
