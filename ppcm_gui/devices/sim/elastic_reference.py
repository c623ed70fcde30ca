"""The elastic model's previous, vectorised formulation (numpy on the (9, 3) tendon arrays).

``elastic.ElasticModel`` evaluates the same energy, gradient and Hessians in scalar Python
(faster for 9 tendons and 3 sections); this subclass keeps the numpy form as the independent
reference the tests compare it with and the benchmark measures it against.
"""

from __future__ import annotations

import numpy as np

from ppcm_gui.devices.sim.elastic import ElasticModel, _Evaluation
from ppcm_gui.devices.sim.geometry import N_SECTIONS, N_TENDONS, sinc_q

_DIAG6 = np.diag_indices(2 * N_SECTIONS)


class ReferenceElasticModel(ElasticModel):
    """:class:`ElasticModel` with its energy, gradient, Hessians and Newton step in numpy."""

    def _sinc_arrays(self, u3: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        rows = []
        for (ux, uy), a2 in zip(u3.tolist(), self._a2_list, strict=True):
            q = a2 * (ux * ux + uy * uy) / 4.0
            rows.append((q, *sinc_q(q)))
        vals = np.array(rows)
        return vals[:, 0], vals[:, 1], vals[:, 2], vals[:, 3]

    def paths(self, u: np.ndarray) -> np.ndarray:
        u3 = u.reshape(N_SECTIONS, 2)
        _, s0, _, _ = self._sinc_arrays(u3)
        m = 1.0 - self.geom.pitch_radius_mm * (self.geom.hole_dirs @ u3.T)
        paths: np.ndarray = self._straight + (self._w * m) @ s0
        return paths

    def tensions(self, u: np.ndarray) -> np.ndarray:
        ext = self.paths(u) - self.free
        tensions: np.ndarray = self._ka * np.maximum(ext, 0.0)
        return tensions

    def energy(self, u: np.ndarray) -> float:
        ext = self.paths(u) - self.free
        ext = np.maximum(ext, 0.0)
        elastic = 0.5 * float(self._bend @ (u * u) + self._ka @ (ext * ext))
        return elastic + self.external.energy(u, self.s)

    def evaluate(self, u: np.ndarray) -> _Evaluation:
        g = self.geom
        d = g.pitch_radius_mm
        e = g.hole_dirs
        u3 = u.reshape(N_SECTIONS, 2)
        _, s0, s1, s2 = self._sinc_arrays(u3)
        gk = s1 * self._a2 / 2.0  # d sinc / d u = gk * u
        hk = (s2 * self._a2 * self._a2 / 4.0).tolist()
        m = 1.0 - d * (e @ u3.T)  # (9, 3)
        ext = self._straight + (self._w * m) @ s0 - self.free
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
        if self.external.active:
            e_ext, g_ext, h_ext = self.external.evaluate(u, self.s)
            energy += e_ext
            grad = grad + g_ext
            hess_gn += h_ext
            hess += h_ext
        return _Evaluation(energy, grad, hess, hess_gn)
