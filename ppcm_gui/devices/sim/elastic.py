"""Elastic energy of the simulated backbone and tendons, and its equilibrium solver.

The energy (bending of the Ni-Ti tubes and disk springs + stretch of the taut tendons, plus the
optional gravity and scene-contact terms) is a function of the six curvature components; the
plant settles into its minimum by a warm-started, line-searched Newton iteration. Deliberately
independent of ``ppcm_gui.control`` (see ``geometry.py``) so the simulator checks the console's
kinematics instead of echoing them. docs/simulator.md has every modelling choice.
"""

from __future__ import annotations

import math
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
        self._crosses = geom.crosses.tolist()
        self._dirs = [(float(x), float(y)) for x, y in geom.hole_dirs.tolist()]
        self._d = float(geom.pitch_radius_mm)
        self._lengths: np.ndarray | None = None  # the lengths the s-terms were computed for
        self._lengths_list: list[float] | None = None
        self._straight = geom.drive_path_mm + geom.disk_height_mm * (
            self._mask @ geom.n_segments
        )  # the part of every path that does not depend on u: drive path + disks
        self._straight_list = self._straight.tolist()
        self.set_state(
            geom.s_min_mm.copy(), np.full(N_TENDONS, 1.0), np.ones(N_TENDONS, dtype=bool)
        )

    def set_state(self, s: np.ndarray, free: np.ndarray, carrying: np.ndarray) -> None:
        """Section lengths (3,), tendon free lengths (9,) and which tendons carry load (9,)."""
        g = self.geom
        s = np.array(s, dtype=float)  # copies: callers may change theirs in place
        s_list = s.tolist()
        if s_list != self._lengths_list:  # lengths changed
            self._lengths = s.copy()
            self._lengths_list = s_list
            self.s = s
            self.a = g.arc_lengths(self.s)
            self._w = self._mask * (g.n_segments * self.a)  # (9, 3)
            self._bend = np.repeat(self.ei * g.n_segments * self.a, 2)  # (6,)
            self._a2 = self.a * self.a
            self._a2_list = self._a2.tolist()
            self._bend_list = self._bend.tolist()
            w = self._w.tolist()
            # per tendon: (section, w_ik, e_x, e_y) of every section it crosses
            self._rows = [
                [(k, w[i][k], ex, ey) for k in range(N_SECTIONS) if self._crosses[i][k]]
                for i, (ex, ey) in enumerate(self._dirs)
            ]
        self.free = np.array(free, dtype=float)
        self.carrying = np.array(carrying, dtype=bool)
        free_l = self.free.tolist()
        ea = self.ea_n
        self._ka_list = [
            ea / f if c else 0.0 for f, c in zip(free_l, self.carrying.tolist(), strict=True)
        ]
        self._ka = np.array(self._ka_list)
        # path minus free length at u = 0
        self._base = [p - f for p, f in zip(self._straight_list, free_l, strict=True)]
        self._cache: tuple[np.ndarray | None, list[float]] = (None, [0.0] * N_TENDONS)

    # -- pieces -----------------------------------------------------------------------------
    def _sinc(self, u: list[float]) -> list[tuple[float, float, float]]:
        """S, dS/dq, d2S/dq2 of q_k = a_k^2 |u_k|^2 / 4 per section."""
        return [
            sinc_q(a2 * (u[2 * k] * u[2 * k] + u[2 * k + 1] * u[2 * k + 1]) / 4.0)
            for k, a2 in enumerate(self._a2_list)
        ]

    def _extensions(self, u: list[float]) -> list[float]:
        """Path minus free length of every tendon (stretch when > 0). (9,)"""
        d = self._d
        s0 = [x[0] for x in self._sinc(u)]
        out = []
        for base, row in zip(self._base, self._rows, strict=True):
            ext = base
            for k, w, ex, ey in row:
                ext += w * (1.0 - d * (ex * u[2 * k] + ey * u[2 * k + 1])) * s0[k]
            out.append(ext)
        return out

    def paths(self, u: np.ndarray) -> np.ndarray:
        """Geometric length drum -> anchor of every tendon (drive path included). (9,)"""
        paths: np.ndarray = np.array(self._extensions(u.tolist())) + self.free
        return paths

    def tensions(self, u: np.ndarray) -> np.ndarray:
        """True tendon tensions [N]: EA * stretch / free length, zero when slack or broken."""
        cached_u, ext = self._cache
        if cached_u is not u:  # the solver's last evaluation is usually at this very u
            ext = self._extensions(u.tolist())
        return np.array(
            [ka * e if e > 0.0 else 0.0 for ka, e in zip(self._ka_list, ext, strict=True)]
        )

    def gravity_energy(self, u: np.ndarray) -> float:
        """Potential of the disk-lumped section masses [N mm] (``contact.ExternalLoads``)."""
        return self.external.gravity_energy(u, self.s)

    def energy(self, u: np.ndarray) -> float:
        """Bending + tendon stretch (+ gravity + contact) energy [N mm]."""
        ul = u.tolist()
        ext = self._extensions(ul)
        self._cache = (u, ext)
        stretch = 0.0
        for ka, e in zip(self._ka_list, ext, strict=True):
            if e > 0.0:
                stretch += ka * e * e
        bend = 0.0
        for b, x in zip(self._bend_list, ul, strict=True):
            bend += b * x * x
        return 0.5 * (bend + stretch) + self.external.energy(u, self.s)

    def evaluate(self, u: np.ndarray) -> _Evaluation:
        """Energy, analytic gradient, exact and Gauss-Newton Hessians at u.

        Scalar math over the 9 tendons and the sections each crosses (tendon i's path is
        ``P_i = straight_i + sum_k w_ik m_ik S_k``, ``m_ik = 1 - d e_i . u_k``); the numpy form
        is ``elastic_reference.ReferenceElasticModel``."""
        d = self._d
        ul = u.tolist()
        sinc = self._sinc(ul)
        s0 = [x[0] for x in sinc]
        gk = [x[1] * a2 / 2.0 for x, a2 in zip(sinc, self._a2_list, strict=True)]  # dS/du = gk u
        n6 = 2 * N_SECTIONS
        grad = [b * x for b, x in zip(self._bend_list, ul, strict=True)]
        jrows: list[list[float]] = []  # dP_i/du of the taut tendons
        kts: list[float] = []
        alpha = [0.0] * N_SECTIONS
        beta = [[0.0, 0.0] for _ in range(N_SECTIONS)]
        stretch = 0.0
        exts = []
        for base, row, ka in zip(self._base, self._rows, self._ka_list, strict=True):
            ext = base
            jac = [0.0] * n6
            wms = []
            for k, w, ex, ey in row:
                ux, uy = ul[2 * k], ul[2 * k + 1]
                m = 1.0 - d * (ex * ux + ey * uy)
                wm = w * m
                wms.append(wm)
                ext += wm * s0[k]
                # dP_i/du_k = w_ik [m_ik gk u_k - d s0_k e_i]
                mg, ds = m * gk[k], d * s0[k]
                jac[2 * k] = w * (mg * ux - ds * ex)
                jac[2 * k + 1] = w * (mg * uy - ds * ey)
            exts.append(ext)
            if not (ext > 0.0 and ka != 0.0):
                continue  # slack or not carrying: no tension, no stiffness
            t = ka * ext
            stretch += t * ext
            for k, _, _, _ in row:
                grad[2 * k] += jac[2 * k] * t
                grad[2 * k + 1] += jac[2 * k + 1] * t
            jrows.append(jac)
            kts.append(ka)
            for (k, w, ex, ey), wm in zip(row, wms, strict=True):
                alpha[k] += t * wm
                tw = t * w
                b = beta[k]
                b[0] += tw * ex
                b[1] += tw * ey
        self._cache = (u, exts)
        bend = 0.0
        for b_, x in zip(self._bend_list, ul, strict=True):
            bend += b_ * x * x
        energy = 0.5 * (bend + stretch)
        if jrows:
            jm = np.array(jrows)
            hgn_a = (jm.T * np.array(kts)) @ jm
        else:
            hgn_a = np.zeros((n6, n6))
        hgn_a.flat[:: n6 + 1] += self._bend
        # curvature of the paths, block-diagonal per section:
        # sum_i t_i d2P_i/du_k2 = alpha_k (gk I + hk u u^T) - d gk (u beta^T + beta u^T)
        blocks = [[0.0] * n6 for _ in range(n6)]
        for k in range(N_SECTIONS):
            ux, uy = ul[2 * k], ul[2 * k + 1]
            bx, by = beta[k]
            a2 = self._a2_list[k]
            hk = sinc[k][2] * a2 * a2 / 4.0
            ag, ah, dg = alpha[k] * gk[k], alpha[k] * hk, d * gk[k]
            i = 2 * k
            blocks[i][i] = ag + ah * ux * ux - 2.0 * dg * ux * bx
            blocks[i + 1][i + 1] = ag + ah * uy * uy - 2.0 * dg * uy * by
            off = ah * ux * uy - dg * (ux * by + bx * uy)
            blocks[i][i + 1] = off
            blocks[i + 1][i] = off
        hess_a = hgn_a + np.array(blocks)
        grad_a = np.array(grad)
        if self.external.active:  # gravity and contact: exact gradient, Gauss-Newton Hessian
            e_ext, g_ext, h_ext = self.external.evaluate(u, self.s)
            energy += e_ext
            grad_a += g_ext
            hgn_a += h_ext
            hess_a += h_ext
        return _Evaluation(energy, grad_a, hess_a, hgn_a)

    def axial_forces(self, u: np.ndarray) -> np.ndarray:
        """dE/ds_k at fixed u [N]: the force with which tendons and bending shorten section k."""
        u3 = u.reshape(N_SECTIONS, 2)
        sinc = self._sinc(u.tolist())
        q = np.array(
            [
                a2 * (x * x + y * y) / 4.0
                for (x, y), a2 in zip(u3.tolist(), self._a2_list, strict=True)
            ]
        )
        s0 = np.array([x[0] for x in sinc])
        s1 = np.array([x[1] for x in sinc])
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
            sl = step.tolist()
            biggest = max(math.hypot(sl[i], sl[i + 1]) for i in range(0, len(sl), 2))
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
