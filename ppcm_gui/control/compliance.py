"""Compliance feed-forward: wind in the tendon stretch a commanded bend will need.

A bend is held by differential tension (statics below), and every newton of it stretches a
tendon by ``free / EA``: about 8x the geometric length change at the proximal section. A purely
kinematic command therefore lags (the proximal ~5 deg behind at the operator's top rate) and the
lag is only removed by the configuration loop afterwards: the section goes on moving after the
operator has let go, and the tension step of one section bends the sections it passes through
(the middle's tendons pull the proximal along). Both were measured in the lock-step simulator
(docs/validation.md, "Compliance feed-forward").

Statics of the constant-curvature backbone, by virtual work on the curvature vectors
``u_k = kappa_k (cos phi_k, sin phi_k)``: the bending energy ``1/2 EI_k l_k |u_k|^2`` (``l_k`` the
bent length ``s_k - n_k h``) is balanced by the tendon tensions,

    EI_k l_k u_k + sum_j T_j dL_j/du_k = 0,   i.e.   J_u^T T = -EI l u,

six equations for nine tensions; the three free directions are the groups' common modes (the
tension PID sets those). The minimum-norm solution is the differential tension, and its rate
``T' = -J_u (J_u^T J_u)^-1 EI l u'`` for the *commanded* ``u'`` gives the motor velocity that
absorbs the stretch, ``-free T' / (EA (1 + T/EA))`` (the same relation as the controller's
measured-stretch term, but fed from the command, so load-cell noise never enters it).
"""

from __future__ import annotations

import numpy as np

from ppcm_gui.core.backbone import bending_stiffness_nmm2
from ppcm_gui.core.config import Config

_KAPPA_FLOOR = 1e-7  # 1/mm: dL/dphi / kappa is finite at the straight pose; avoid 0/0
_RIDGE = 1e-12  # relative Tikhonov term: a section at its shortest (no bent length) has dL/du = 0


class ComplianceFeedforward:
    """Motor velocity that winds in the stretch of the tensions a commanded bend needs."""

    def __init__(self, config: Config, n_h_mm: np.ndarray) -> None:
        self.gain = config.control.compliance_feedforward_gain
        self._ei = bending_stiffness_nmm2(config)
        self._n_h = np.asarray(n_h_mm, dtype=float)
        self._ea = config.tendon.axial_stiffness_n

    @staticmethod
    def curvature_jacobian(jac: np.ndarray, point: np.ndarray) -> np.ndarray:
        """(9, 6) dL/du from the (9, 9) dL/d(kappa, phi, s) at ``point`` (3, 3)."""
        kappa = np.maximum(point[:, 0], _KAPPA_FLOOR)
        c, s = np.cos(point[:, 1]), np.sin(point[:, 1])
        dk, dp = jac[:, 0::3], jac[:, 1::3] / kappa  # (9, 3) each
        ju = np.empty((jac.shape[0], 6))
        ju[:, 0::2] = dk * c - dp * s
        ju[:, 1::2] = dk * s + dp * c
        return ju

    def tension_rate(
        self, dt: float, old: np.ndarray, new: np.ndarray, ju: np.ndarray
    ) -> np.ndarray:
        """(9,) differential tension rate [N/s] that holds the step ``old`` -> ``new``."""
        u_old = old[:, 0:1] * np.column_stack((np.cos(old[:, 1]), np.sin(old[:, 1])))
        u_new = new[:, 0:1] * np.column_stack((np.cos(new[:, 1]), np.sin(new[:, 1])))
        bent = np.maximum(new[:, 2] - self._n_h, 0.0)
        force_rate = ((self._ei * bent)[:, None] * (u_new - u_old) / dt).ravel()
        normal = ju.T @ ju
        normal[np.diag_indices(6)] += _RIDGE * (np.trace(normal) + 1.0)
        result: np.ndarray = -ju @ np.linalg.solve(normal, force_rate)
        return result

    def velocity(
        self,
        dt: float,
        old: np.ndarray,
        new: np.ndarray,
        jac: np.ndarray,
        point: np.ndarray,
        free_mm: np.ndarray,
        stretch: np.ndarray,
    ) -> np.ndarray:
        """(9,) motor velocity [mm/s, positive pays out] for the commanded step's stretch."""
        if self.gain == 0.0 or np.array_equal(old[:, :2], new[:, :2]):
            # off, or no bend commanded this tick (idle, push-pull only): no tension to add
            return np.zeros(jac.shape[0])
        t_rate = self.tension_rate(dt, old, new, self.curvature_jacobian(jac, point))
        result: np.ndarray = -self.gain * free_mm * t_rate / (self._ea * stretch)
        return result
