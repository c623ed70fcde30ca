"""Elastic energy of the simulated backbone and tendons, and its equilibrium solver.

The energy (bending of the Ni-Ti tubes and disk springs + stretch of the taut tendons, plus the
optional gravity and scene-contact terms) is a function of the six curvature components; the
plant settles into its minimum by a warm-started, line-searched Newton iteration. Deliberately
independent of ``ppcm_gui.control`` (see ``geometry.py``) so the simulator checks the console's
kinematics instead of echoing them. docs/simulator.md has every modelling choice.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ppcm_gui.core.backbone import bending_stiffness_nmm2
from ppcm_gui.core.config import Config
from ppcm_gui.devices.sim.contact import ExternalLoads
from ppcm_gui.devices.sim.geometry import N_SECTIONS, N_TENDONS, PlantGeometry, sinc_q

_DU_MAX = 0.01  # trust region: largest curvature change per Newton iteration [1/mm]
_DECREMENT_TOL = 1e-10  # Newton decrement [N mm] for convergence: ~30x the energy roundoff
_ROUNDOFF = 1e-12  # expected decrease, relative to the energy, that is no descent any more
_FULL_STEP_DONE = 1e-4  # after a full Newton step from a decrement below this, the next is ~0
_DIAG6 = np.diag_indices(2 * N_SECTIONS)


@dataclass
class _Evaluation:
    energy: float
    grad: np.ndarray  # (6,)
    hess: np.ndarray  # (6, 6) exact (piecewise) Hessian, may be indefinite
    hess_gn: np.ndarray  # (6, 6) Gauss-Newton part, always positive definite


class ElasticModel:
    """Elastic energy of the backbone and tendons as a function of the curvature vectors u.

    ``set_state`` fixes the section lengths and the tendon free lengths for one solve; the
    energy, its analytic gradient and Hessian, tensions and axial section forces follow.
    """

    def __init__(self, geom: PlantGeometry, config: Config) -> None:
        self.geom = geom
        self.ea_n = config.tendon.axial_stiffness_n
        self.ei = bending_stiffness_nmm2(config)
        self.gravity_m_s2 = config.sim.gravity_m_s2
        self.disk_mass_kg = np.array(
            [sec.section_mass_g / 1000.0 / sec.n_segments for sec in config.sections]
        )
        # without a scene gravity acts along the port frame's -y (docs/simulator.md)
        self.external = ExternalLoads(
            geom, self.disk_mass_kg, np.array([0.0, -self.gravity_m_s2, 0.0])
        )
        self._mask = geom.crosses.astype(float)
        self._lengths: np.ndarray | None = None  # the lengths the s-terms were computed for
        self._straight = geom.drive_path_mm + geom.disk_height_mm * (
            self._mask @ geom.n_segments
        )  # the part of every path that does not depend on u: drive path + disks
        self.set_state(
            geom.s_min_mm.copy(), np.full(N_TENDONS, 1.0), np.ones(N_TENDONS, dtype=bool)
        )

    def set_state(self, s: np.ndarray, free: np.ndarray, carrying: np.ndarray) -> None:
        """Section lengths (3,), tendon free lengths (9,) and which tendons carry load (9,)."""
        g = self.geom
        s = np.array(s, dtype=float)  # copies: callers may change theirs in place
        if self._lengths is None or not np.array_equal(s, self._lengths):  # lengths changed
            self._lengths = s.copy()
            self.s = s
            self.a = g.arc_lengths(self.s)
            self._w = self._mask * (g.n_segments * self.a)  # (9, 3)
            self._bend = np.repeat(self.ei * g.n_segments * self.a, 2)  # (6,)
            self._a2 = self.a * self.a
            self._a2_list = self._a2.tolist()
        self.free = np.array(free, dtype=float)
        self.carrying = np.array(carrying, dtype=bool)
        self._ka = np.where(self.carrying, self.ea_n / self.free, 0.0)
        self._cache: tuple[np.ndarray | None, np.ndarray] = (None, np.zeros(N_TENDONS))

    # -- pieces -----------------------------------------------------------------------------
    def _sinc(self, u3: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """q_k = a_k^2 |u_k|^2 / 4 and S, dS/dq, d2S/dq2 per section (scalar math: 3 values)."""
        rows = []
        for (ux, uy), a2 in zip(u3.tolist(), self._a2_list, strict=True):
            q = a2 * (ux * ux + uy * uy) / 4.0
            rows.append((q, *sinc_q(q)))
        vals = np.array(rows)
        return vals[:, 0], vals[:, 1], vals[:, 2], vals[:, 3]

    def paths(self, u: np.ndarray) -> np.ndarray:
        """Geometric length drum -> anchor of every tendon (drive path included). (9,)"""
        u3 = u.reshape(N_SECTIONS, 2)
        _, s0, _, _ = self._sinc(u3)
        m = 1.0 - self.geom.pitch_radius_mm * (self.geom.hole_dirs @ u3.T)
        paths: np.ndarray = self._straight + (self._w * m) @ s0
        return paths

    def tensions(self, u: np.ndarray) -> np.ndarray:
        """True tendon tensions [N]: EA * stretch / free length, zero when slack or broken."""
        cached_u, ext = self._cache
        if cached_u is not u:  # the solver's last evaluation is usually at this very u
            ext = self.paths(u) - self.free
        tensions: np.ndarray = self._ka * np.maximum(ext, 0.0)
        return tensions

    def gravity_energy(self, u: np.ndarray) -> float:
        """Potential of the disk-lumped section masses [N mm] (``contact.ExternalLoads``)."""
        return self.external.gravity_energy(u, self.s)

    def energy(self, u: np.ndarray) -> float:
        """Bending + tendon stretch (+ gravity + contact) energy [N mm]."""
        ext = self.paths(u) - self.free
        self._cache = (u, ext)
        ext = np.maximum(ext, 0.0)
        elastic = 0.5 * float(self._bend @ (u * u) + self._ka @ (ext * ext))
        return elastic + self.external.energy(u, self.s)

    def evaluate(self, u: np.ndarray) -> _Evaluation:
        """Energy, analytic gradient, exact and Gauss-Newton Hessians at u."""
        g = self.geom
        d = g.pitch_radius_mm
        e = g.hole_dirs
        u3 = u.reshape(N_SECTIONS, 2)
        _, s0, s1, s2 = self._sinc(u3)
        gk = s1 * self._a2 / 2.0  # d sinc / d u = gk * u
        hk = (s2 * self._a2 * self._a2 / 4.0).tolist()
        m = 1.0 - d * (e @ u3.T)  # (9, 3)
        ext = self._straight + (self._w * m) @ s0 - self.free
        self._cache = (u, ext)
        taut = ext > 0.0
        kt = np.where(taut, self._ka, 0.0)
        t = kt * ext
        # dP_i/du_k = w_ik [m_ik gk u_k - d s0_k e_i]
        jac = (
            self._w[:, :, None]
            * (m[:, :, None] * (gk[:, None] * u3)[None] - d * s0[None, :, None] * e[:, None, :])
        ).reshape(N_TENDONS, 2 * N_SECTIONS)
        energy = 0.5 * float(self._bend @ (u * u) + t @ ext)
        grad = self._bend * u + jac.T @ t
        hess_gn = (jac.T * kt) @ jac
        hess_gn[_DIAG6] += self._bend
        gk = gk.tolist()
        # curvature of the paths, block-diagonal per section:
        # sum_i t_i d2P_i/du_k2 = alpha_k (gk I + hk u u^T) - d gk (u beta^T + beta u^T)
        tw = t[:, None] * self._w
        alpha = np.sum(tw * m, axis=0).tolist()
        beta = (tw.T @ e).tolist()  # (3, 2)
        hess = hess_gn.copy()
        for k, ((ux, uy), (bx, by)) in enumerate(zip(u3.tolist(), beta, strict=True)):
            ag, ah, dg = alpha[k] * gk[k], alpha[k] * hk[k], d * gk[k]
            i = 2 * k
            hess[i, i] += ag + ah * ux * ux - 2.0 * dg * ux * bx
            hess[i + 1, i + 1] += ag + ah * uy * uy - 2.0 * dg * uy * by
            off = ah * ux * uy - dg * (ux * by + bx * uy)
            hess[i, i + 1] += off
            hess[i + 1, i] += off
        if self.external.active:  # gravity and contact: exact gradient, Gauss-Newton Hessian
            e_ext, g_ext, h_ext = self.external.evaluate(u, self.s)
            energy += e_ext
            grad = grad + g_ext
            hess_gn += h_ext
            hess += h_ext
        return _Evaluation(energy, grad, hess, hess_gn)

    def axial_forces(self, u: np.ndarray) -> np.ndarray:
        """dE/ds_k at fixed u [N]: the force with which tendons and bending shorten section k."""
        u3 = u.reshape(N_SECTIONS, 2)
        q, s0, s1, _ = self._sinc(u3)
        m = 1.0 - self.geom.pitch_radius_mm * (self.geom.hole_dirs @ u3.T)
        t = self.tensions(u)
        dpath_ds = self._mask * m * (s0 + 2.0 * q * s1)[None, :]
        forces: np.ndarray = 0.5 * self.ei * np.einsum("ij,ij->i", u3, u3) + t @ dpath_ds
        if self.external.scene is not None:  # the metal pushes back along the sections
            forces = forces + self.external.contact_axial_forces(u, self.s)
        return forces

    # -- equilibrium ------------------------------------------------------------------------
    def solve(
        self, u: np.ndarray, max_iter: int, *, tracking: bool = False
    ) -> tuple[np.ndarray, bool]:
        """Minimise the energy from u (warm start). Returns (u, converged).

        ``tracking`` (the per-step use) ends after a full Newton step from a small decrement
        without the confirming evaluation (reported as not converged): the next step's warm
        start continues from there.
        """
        u = np.array(u, dtype=float)
        for _ in range(max_iter):
            ev = self.evaluate(u)
            step, exact = self._newton_step(ev)
            decrement = -float(ev.grad @ step)
            if decrement < _DECREMENT_TOL:
                return u, True
            biggest = float(np.hypot(step[0::2], step[1::2]).max())
            if biggest > _DU_MAX:
                step *= _DU_MAX / biggest
                decrement *= _DU_MAX / biggest
                exact = False
            t = 1.0
            while True:
                trial = u + t * step
                e_trial = self.energy(trial)
                if e_trial <= ev.energy - 1e-4 * t * decrement:
                    u = trial
                    if tracking and exact and t == 1.0 and decrement < _FULL_STEP_DONE:
                        return u, False  # quadratic convergence: skip the confirming evaluation
                    break
                t *= 0.5
                # no descent left at the energy roundoff: treat as converged. A step that is
                # still a clear descent direction keeps halving: a Newton step planned
                # without a contact that it runs into can be ~1e4 times too long, and
                # stopping there froze the plant against metal with the tendons' gradient
                # unbalanced (the tube never pressed in; tensions rose to the ceiling)
                if t < 1e-3 and (t * decrement < _ROUNDOFF * max(1.0, ev.energy) or t < 1e-12):
                    return u, True
        return u, False

    @staticmethod
    def _newton_step(ev: _Evaluation) -> tuple[np.ndarray, bool]:
        """Exact Newton step where the Hessian is convex, else Gauss-Newton; (step, exact)."""
        try:
            np.linalg.cholesky(ev.hess)
            return np.linalg.solve(ev.hess, -ev.grad), True
        except np.linalg.LinAlgError:
            return np.linalg.solve(ev.hess_gn, -ev.grad), False
