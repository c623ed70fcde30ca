"""Points along the simulated backbone and their exact derivatives with respect to curvature.

The plant's gravity and contact terms need positions of points on the backbone (disk centres
for the lumped masses; closely spaced samples for contact) and their Jacobians with respect to
the six curvature components ``u``. Within a section every segment is the same rigid transform
(half disk, arc, half disk), so the frame after ``j`` segments is a rotation about one axis by
``j kappa a``: written in ``u`` through the entire functions ``S(q) = sin(r)/r`` and
``C(q) = (1 - cos r)/q`` of ``q = r^2`` (no ``phi``, no singularity at the straight pose):

    R(t) = I + t S(q_t) [w]x + t^2 C(q_t) [w]x^2,    w = (-u_y, u_x, 0),  q_t = t^2 |u|^2
    arc(t) = (t^2 C(q_t) u_x, t^2 C(q_t) u_y, t S(q_t))

Derivatives are taken by the complex step (``u + i h e_l``, ``h = 1e-10``): every operation is
analytic in ``u``, so the imaginary part is the derivative to rounding (error ~h^2 = 1e-20, no
cancellation), for all six components in one batched evaluation. Deliberately independent of
``geometry.segment_frames`` (homogeneous transforms), which the tests compare it with.
"""

from __future__ import annotations

import math

import numpy as np

from ppcm_gui.devices.sim.geometry import N_SECTIONS, PlantGeometry

_H = 1e-10  # complex step: error ~h^2 (1e-20), far from subnormal products
_Q_SERIES = 1e-2
_STEP_BATCH = np.eye(2 * N_SECTIONS) * (1j * _H)


def _s_c(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """S(q) = sin(sqrt q)/sqrt q and C(q) = (1 - cos sqrt q)/q, elementwise, complex-safe."""
    small = np.abs(q) < _Q_SERIES
    qs = np.where(small, q, 0.0)
    s_ser = 1.0 - qs / 6.0 + qs * qs / 120.0 - qs**3 / 5040.0 + qs**4 / 362880.0
    c_ser = 0.5 - qs / 24.0 + qs * qs / 720.0 - qs**3 / 40320.0 + qs**4 / 3628800.0
    qb = np.where(small, 1.0, q)
    r = np.sqrt(qb)
    return np.where(small, s_ser, np.sin(r) / r), np.where(small, c_ser, (1.0 - np.cos(r)) / qb)


class Backbone:
    """Sample points of the backbone in the port frame, and their Jacobians in ``u``.

    Per segment: the disk centre that starts it (the section base for the first one), then
    ``m_k + 1`` points along its arc, so neighbouring samples are at most ``spacing_mm`` apart
    at the longest section length. The last point of each section is its tip (a disk centre).
    ``disk_index`` selects the disk centres (segment ends, the masses' positions). The three
    sections are evaluated together (padded to the longest), then chained.
    """

    def __init__(self, geom: PlantGeometry, spacing_mm: float = 2.5) -> None:
        if not 0.1 <= spacing_mm <= 50.0:
            raise ValueError(f"spacing_mm = {spacing_mm!r}: out of range, allowed [0.1, 50]")
        self.geom = geom
        self.h = geom.disk_height_mm
        self.n = [int(x) for x in geom.n_segments]
        a_max = geom.arc_lengths(geom.s_max_mm)
        self.m = [max(1, math.ceil(float(a) / spacing_mm)) for a in a_max]
        self._nmax, mmax = max(self.n), max(self.m)
        # arc fractions per section, padded with 1.0 (the padding is never gathered)
        self._frac = np.ones((N_SECTIONS, mmax + 1))
        for k, m in enumerate(self.m):
            self._frac[k, : m + 1] = np.arange(m + 1) / m
        self._j = np.arange(self._nmax + 1, dtype=float)
        # gather: flat index into the padded (3, nmax, mmax + 2) local points + 3 tips
        per = mmax + 2  # a segment's start + its M = mmax + 1 arc points
        block = self._nmax * per + 1  # one section: padded segments, then its tip
        gather: list[int] = []
        disk: list[int] = []
        section: list[int] = []
        for k in range(N_SECTIONS):
            first = len(gather)
            for j in range(self.n[k]):
                base = k * block + j * per
                gather.extend(range(base, base + self.m[k] + 2))
            gather.append(k * block + block - 1)
            seg = self.m[k] + 2
            disk.extend(first + seg * np.arange(1, self.n[k] + 1))
            section.extend([k] * (len(gather) - first))
        self._gather = np.array(gather)
        self.disk_index = np.array(disk)
        self.section_of_point = np.array(section)
        self.size = len(gather)
        self.disk_section = self.section_of_point[self.disk_index]
        self._n_idx = np.array(self.n)
        self._sec = np.arange(N_SECTIONS)
        self._m_last = np.array(self.m)

    def points(self, u: np.ndarray, s: np.ndarray) -> np.ndarray:
        """(N, 3) sample points at curvature u (6,) and section lengths s (3,)."""
        out: np.ndarray = self._chain(np.asarray(u, dtype=float)[None, :], s)[0]
        return out

    def points_and_jacobian(self, u: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) points and (N, 3, 6) exact Jacobian d point / d u (complex step)."""
        batch = np.asarray(u, dtype=float)[None, :] + _STEP_BATCH
        out = self._chain(batch, s)  # (6, N, 3) complex
        return out[0].real, np.moveaxis(out.imag / _H, 0, -1)

    def _chain(self, U: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Each section is planar: in its base frame a point is ``(xi u_x, xi u_y, Z)`` with
        ``xi = X / kappa`` and ``Z`` functions of ``|u|^2`` (entire in u); rotating by the
        bending angle ``alpha`` uses ``c = cos alpha`` and ``sigma = sin alpha / kappa``."""
        B = U.shape[0]
        nmax = self._nmax
        a = self.geom.arc_lengths(s)  # (3,)
        h2 = 0.5 * self.h
        ux, uy = U[:, 0::2, None], U[:, 1::2, None]  # (B, 3, 1)
        kk = ux * ux + uy * uy
        # segment-start frames j = 0..nmax: bending angle j kappa a
        t = a[:, None] * self._j  # (3, nmax+1)
        S, C = _s_c(kk * (t * t))
        sig, cos = t * S, 1.0 - kk * (t * t) * C  # (B, 3, nmax+1)
        # arc points of one segment in its start frame, and the segment's translation
        tf = a[:, None] * self._frac  # (3, M)
        Sf, Cf = _s_c(kk * (tf * tf))
        xi_f, z_f = tf * tf * Cf, h2 + tf * Sf  # (B, 3, M)
        xi_s = xi_f[:, self._sec, self._m_last] + h2 * sig[:, :, 1]  # (B, 3)
        z_s = z_f[:, self._sec, self._m_last] + h2 * cos[:, :, 1]
        kk0 = kk[:, :, 0]
        step_xi = cos[:, :, :nmax] * xi_s[:, :, None] + sig[:, :, :nmax] * z_s[:, :, None]
        step_z = (
            cos[:, :, :nmax] * z_s[:, :, None]
            - kk0[:, :, None] * sig[:, :, :nmax] * xi_s[:, :, None]
        )
        zero = np.zeros((B, 3, 1), dtype=U.dtype)
        st_xi = np.concatenate([zero, np.cumsum(step_xi, 2)], 2)  # (B, 3, nmax+1)
        st_z = np.concatenate([zero, np.cumsum(step_z, 2)], 2)
        c4, s4 = cos[:, :, :nmax, None], sig[:, :, :nmax, None]
        xf, zf = xi_f[:, :, None, :], z_f[:, :, None, :]
        p_xi = st_xi[:, :, :nmax, None] + c4 * xf + s4 * zf  # (B, 3, nmax, M)
        p_z = st_z[:, :, :nmax, None] + c4 * zf - kk0[:, :, None, None] * s4 * xf
        p_xi = np.concatenate([st_xi[:, :, :nmax, None], p_xi], 3).reshape(B, 3, -1)
        p_z = np.concatenate([st_z[:, :, :nmax, None], p_z], 3).reshape(B, 3, -1)
        tip_xi = st_xi[:, self._sec, self._n_idx][:, :, None]
        tip_z = st_z[:, self._sec, self._n_idx][:, :, None]
        xi = np.concatenate([p_xi, tip_xi], 2)  # (B, 3, P)
        z = np.concatenate([p_z, tip_z], 2)
        local = np.stack([xi * ux, xi * uy, z], -1)  # (B, 3, P, 3) in the section bases
        # section end rotation R = I + sigma [w]x + (1 - c)/|u|^2 [w]x^2, w = (-uy, ux, 0)
        sn = sig[:, self._sec, self._n_idx]  # (B, 3)
        vn = (t[self._sec, self._n_idx] ** 2) * C[:, self._sec, self._n_idx]  # (1-c)/|u|^2
        x_, y_ = ux[:, :, 0], uy[:, :, 0]
        R = np.empty((B, 3, 3, 3), dtype=U.dtype)
        R[..., 0, 0], R[..., 1, 1] = 1.0 - vn * x_ * x_, 1.0 - vn * y_ * y_
        R[..., 0, 1] = R[..., 1, 0] = -vn * x_ * y_
        R[..., 0, 2], R[..., 1, 2] = sn * x_, sn * y_
        R[..., 2, 0], R[..., 2, 1] = -sn * x_, -sn * y_
        R[..., 2, 2] = 1.0 - vn * kk0
        ends = local[:, :, -1, :]  # (B, 3, 3) section tips in their bases
        rot1 = R[:, 0]
        rot2 = rot1 @ R[:, 1]
        pos1 = ends[:, 0]
        pos2 = pos1 + (rot1 @ ends[:, 1, :, None])[..., 0]
        w0 = local[:, 0]
        w1 = pos1[:, None, :] + local[:, 1] @ np.swapaxes(rot1, 1, 2)
        w2 = pos2[:, None, :] + local[:, 2] @ np.swapaxes(rot2, 1, 2)
        world = np.concatenate([w0, w1, w2], 1)  # (B, 3P, 3)
        return world[:, self._gather]
