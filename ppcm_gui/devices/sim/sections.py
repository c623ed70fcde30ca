"""Gravity and a few backbone samples from the three section transforms, in scalar math.

The plant's gravity term needs only sums over each section's disks, and the contact term the
points and Jacobians of the few samples its broad phase keeps (usually 0-15 of 231), so the
frames of all 28 segments (``frames.SegmentChain``, a few dozen numpy calls on (28, 3, 3)
arrays) are more than a plant step needs. A torsion-free section is planar in its base frame:
a point there is ``(xi u_x, xi u_y, Z)`` with ``xi`` and ``Z`` functions of ``K = |u|^2`` only,
and every segment adds the same step (half disk, arc, half disk) turned by the angle turned so
far, ``alpha = kappa a`` per segment, through ``c = cos alpha`` and ``sigma = sin alpha /
kappa`` (entire in ``K``). The recursion over the segments carries each value with its
``d/dK`` (forward mode), so ``d/du = 2 (d/dK) u`` plus the explicit ``u`` factors:

    d(xi u)/du = xi I + 2 xi' u u^T,    dZ/du = 2 Z' u^T.

The section's end turns by ``exp([phi]x)``, ``phi = n a (-u_y, u_x, 0)``, whose derivative is
the SO(3) left Jacobian ``J_l(phi) dphi/du`` (as in ``frames.py``); a point beyond section i
moves with its tip rigidly. Gravity's gradient is then statics per section: the weight and the
moment of everything beyond a section's tip against that tip's translation and rotation
Jacobians, plus the section's own disks. Tests hold all of it equal to ``frames.SegmentChain``
and to finite differences.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ppcm_gui.devices.sim.backbone import Backbone
from ppcm_gui.devices.sim.frames import _scalars
from ppcm_gui.devices.sim.geometry import N_SECTIONS

Vec = tuple[float, float, float]
Mat = tuple[Vec, Vec, Vec]
# forward-mode derivative in K = |u|^2 by complex arithmetic: each planar value is carried
# as value + i H d/dK; a product's real part gains -H^2 (products of derivatives), ~1e-35
# of the values at these lengths (derivatives up to ~1e4 mm^4): far below rounding
_H = 2.0**-70
_I3: Mat = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def _mul(a: Mat, b: Mat) -> Mat:
    """3x3 product a b."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = a
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = b
    return (
        (a00 * b00 + a01 * b10 + a02 * b20, a00 * b01 + a01 * b11 + a02 * b21,
         a00 * b02 + a01 * b12 + a02 * b22),
        (a10 * b00 + a11 * b10 + a12 * b20, a10 * b01 + a11 * b11 + a12 * b21,
         a10 * b02 + a11 * b12 + a12 * b22),
        (a20 * b00 + a21 * b10 + a22 * b20, a20 * b01 + a21 * b11 + a22 * b21,
         a20 * b02 + a21 * b12 + a22 * b22),
    )  # fmt: skip


def _apply(r: Mat, v: Vec) -> Vec:
    """r v."""
    x, y, z = v
    return (
        r[0][0] * x + r[0][1] * y + r[0][2] * z,
        r[1][0] * x + r[1][1] * y + r[1][2] * z,
        r[2][0] * x + r[2][1] * y + r[2][2] * z,
    )


def _apply_t(r: Mat, v: Vec) -> Vec:
    """r^T v."""
    x, y, z = v
    return (
        r[0][0] * x + r[1][0] * y + r[2][0] * z,
        r[0][1] * x + r[1][1] * y + r[2][1] * z,
        r[0][2] * x + r[1][2] * y + r[2][2] * z,
    )


def _cross(a: Vec, b: Vec) -> Vec:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a: Vec, b: Vec) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _planar_jacobian(ux: float, uy: float, xi: float, dxi: float, dz: float) -> tuple[Vec, Vec]:
    """Columns d/du_x, d/du_y of the local point (xi u_x, xi u_y, Z)."""
    cx = 2.0 * dxi * ux
    cy = 2.0 * dxi * uy
    return (xi + cx * ux, cx * uy, 2.0 * dz * ux), (cy * ux, xi + cy * uy, 2.0 * dz * uy)


@dataclass(slots=True)
class SectionState:
    """One evaluation at (u, s): per section its world base frame and the planar values its
    samples need, each a complex ``value + i H d/dK`` (forward mode, see ``_H``)."""

    u: list[tuple[float, float]]  # curvature vector per section
    kk: list[complex]  # |u_k|^2 + i H
    a: list[float]  # arc length per segment
    rot: list[Mat]  # world rotation of each section's base frame, then of the tip (4)
    org: list[Vec]  # world origin of each section's base frame, then the tip (4)
    step: list[tuple[complex, complex]]  # per section: one segment's step (xi, Z), own frame
    nodes: list[list[tuple[complex, complex, complex, complex]]]  # per section, j = 0..n_k:
    # (c_j, sigma_j) of segment j's start and the prefix sums of c_i, sigma_i over i < j
    disk_sum: list[tuple[complex, complex]]  # per section: (xi, Z) summed over disks 1..n_k
    tip_jac: list[tuple[Vec, Vec]]  # per section: d tip / du_k, local (columns x, y)
    tip_rot: list[tuple[Vec, Vec]]  # per section: the tip's rotation Jacobian, local
    world_jac: list[tuple[Vec, Vec, Vec, Vec]] | None = None  # per section but the last
    # (A_x, A_y, B_x, B_y): the tip's translation and rotation Jacobians in the world


def _rotated(
    c: complex, sg: complex, kk: complex, x: complex, z: complex
) -> tuple[complex, complex]:
    """(xi, Z) turned by the angle with cosine c and sine/kappa sg."""
    return c * x + sg * z, c * z - kk * sg * x


class SectionChain:
    """Per-section transforms (scalar math) in the sample layout of a :class:`Backbone`."""

    def __init__(self, backbone: Backbone) -> None:
        self.bb = backbone
        geom = backbone.geom
        self.h2 = 0.5 * float(geom.disk_height_mm)
        self.n = [int(x) for x in geom.n_segments]
        self._geom = geom
        # every sample as (section, segment j, arc fraction; -1 for a segment start / tip)
        where: list[tuple[int, int, float]] = []
        for k in range(N_SECTIONS):
            m = backbone.m[k]
            for j in range(self.n[k]):
                where.append((k, j, -1.0))
                where.extend((k, j, f / m) for f in range(m + 1))
            where.append((k, self.n[k], -1.0))
        assert len(where) == backbone.size
        self.where = where
        self._arcs: tuple[list[float], list[float]] = ([], [])

    def state(self, u: np.ndarray, s: np.ndarray) -> SectionState:
        """The section frames at curvature u (6,) and section lengths s (3,)."""
        uu = np.asarray(u, dtype=float).tolist()
        s_key = np.asarray(s, dtype=float).tolist()
        if s_key != self._arcs[0]:  # the lengths rarely change: keep their arc lengths
            self._arcs = (s_key, self._geom.arc_lengths(np.array(s_key)).tolist())
        a_all = self._arcs[1]
        h2 = self.h2
        u3: list[tuple[float, float]] = []
        kks: list[complex] = []
        steps: list[tuple[complex, complex]] = []
        nodes_all: list[list[tuple[complex, complex, complex, complex]]] = []
        sums: list[tuple[complex, complex]] = []
        tips: list[tuple[Vec, Vec]] = []
        tip_rots: list[tuple[Vec, Vec]] = []
        rot: list[Mat] = [_I3]
        org: list[Vec] = [(0.0, 0.0, 0.0)]
        for k in range(N_SECTIONS):
            ux, uy, a, n = uu[2 * k], uu[2 * k + 1], a_all[k], self.n[k]
            kr = ux * ux + uy * uy
            kk = complex(kr, _H)
            a2 = a * a
            s1, c1, ds1, dc1, _ = _scalars(kr * a2)
            # one segment's rotation (c, sigma) and its step (xi, Z) in its start frame
            sg = complex(a * s1, _H * a2 * a * ds1)
            c = complex(1.0 - kr * a2 * c1, -_H * a2 * (c1 + kr * a2 * dc1))
            xs = complex(a2 * c1, _H * a2 * a2 * dc1) + h2 * sg
            zs = h2 + sg + h2 * c
            cj, sj = 1.0 + 0j, 0j
            cs = ss = big_c = big_s = 0j
            ksg = kk * sg
            nodes = [(cj, sj, cs, ss)]
            for _ in range(n):
                cs += cj
                ss += sj
                big_c += cs
                big_s += ss
                cj, sj = cj * c - sj * ksg, sj * c + cj * sg
                nodes.append((cj, sj, cs, ss))
            tip_x, tip_z = _rotated(cs, ss, kk, xs, zs)  # sum of the n steps, each turned
            sums.append(_rotated(big_c, big_s, kk, xs, zs))
            # the section's end rotation exp([phi]x), phi = L w, w = (-u_y, u_x, 0), L = n a
            big = n * a
            sn, cn, _, _, dn = _scalars(kr * big * big)
            sig, ver = big * sn, big * big * cn  # sin(theta)/kappa, (1 - cos theta)/kappa^2
            r_end: Mat = (
                (1.0 - ver * ux * ux, -ver * ux * uy, sig * ux),
                (-ver * ux * uy, 1.0 - ver * uy * uy, sig * uy),
                (-sig * ux, -sig * uy, 1.0 - ver * kr),
            )
            # left Jacobian J_l = I + L C [w]x + L^2 D [w]x^2; columns L J_l e_y, -L J_l e_x
            lc, ld = big * cn, big * big * dn
            tip_rots.append(
                ((-big * ld * ux * uy, big * (1.0 - ld * uy * uy), -big * lc * uy),
                 (-big * (1.0 - ld * ux * ux), big * ld * ux * uy, big * lc * ux))
            )  # fmt: skip
            xr, zr = tip_x.real, tip_z.real
            tips.append(_planar_jacobian(ux, uy, xr, tip_x.imag / _H, tip_z.imag / _H))
            tip: Vec = (xr * ux, xr * uy, zr)
            if k == 0:  # the first base frame is the port's
                org.append(tip)
                rot.append(r_end)
            else:
                r_k = rot[k]
                org.append(_add(org[k], _apply(r_k, tip)))
                rot.append(_mul(r_k, r_end))
            u3.append((ux, uy))
            kks.append(kk)
            steps.append((xs, zs))
            nodes_all.append(nodes)
        return SectionState(u3, kks, a_all, rot, org, steps, nodes_all, sums, tips, tip_rots)

    # -- gravity --------------------------------------------------------------------------------
    def gravity_potential(self, st: SectionState, mass: np.ndarray, g: np.ndarray) -> float:
        """sum_j m_j g . p_j over the disk centres (``mass`` per section (3,), ``g`` (3,))."""
        gv: Vec = tuple(g.tolist())
        out = 0.0
        for k, m in enumerate(mass.tolist()):
            ux, uy = st.u[k]
            sx, sz = st.disk_sum[k]
            x = sx.real
            gl = _apply_t(st.rot[k], gv)
            out += m * (self.n[k] * _dot(gv, st.org[k]) + (gl[0] * ux + gl[1] * uy) * x
                        + gl[2] * sz.real)  # fmt: skip
        return out

    def gravity_gradient(self, st: SectionState, mass: np.ndarray, g: np.ndarray) -> np.ndarray:
        """(6,) d/du of :meth:`gravity_potential`: section i's own disks move with dL_i/du_i;
        everything beyond its tip (weight F, moment M about the tip) with the tip's
        translation A_i and rotation B_i: ``m_i dL_i^T R_i^T g + A_i^T F + B_i^T M``."""
        gv: Vec = tuple(g.tolist())
        ms = mass.tolist()
        out = [0.0] * (2 * N_SECTIONS)
        qb: Vec = (0.0, 0.0, 0.0)  # first moment of the disks beyond the current section
        mb = 0.0  # and their mass
        for i in range(N_SECTIONS - 1, -1, -1):
            ux, uy = st.u[i]
            sx, sz = st.disk_sum[i]
            x = sx.real
            r = st.rot[i]
            gl = _apply_t(r, gv)
            ox, oy = _planar_jacobian(ux, uy, x, sx.imag / _H, sz.imag / _H)
            m = ms[i]
            gx = m * _dot(ox, gl)
            gy = m * _dot(oy, gl)
            if mb != 0.0:
                tip = st.org[i + 1]
                arm = (qb[0] - mb * tip[0], qb[1] - mb * tip[1], qb[2] - mb * tip[2])
                mom_l = _apply_t(r, _cross(arm, gv))
                (tx, ty), (wx, wy) = st.tip_jac[i], st.tip_rot[i]
                gx += mb * _dot(tx, gl) + _dot(wx, mom_l)
                gy += mb * _dot(ty, gl) + _dot(wy, mom_l)
            out[2 * i], out[2 * i + 1] = gx, gy
            n, o = self.n[i], st.org[i]
            loc = _apply(r, (x * ux, x * uy, sz.real))
            qb = (qb[0] + m * (n * o[0] + loc[0]), qb[1] + m * (n * o[1] + loc[1]),
                  qb[2] + m * (n * o[2] + loc[2]))  # fmt: skip
            mb += m * n
        return np.array(out)

    # -- samples ----------------------------------------------------------------------------
    def _local(self, st: SectionState, i: int) -> tuple[int, complex, complex]:
        """(section, xi, Z) of sample i in its section's base frame (complex: value + i H d/dK)."""
        k, j, f = self.where[i]
        cj, sj, cs, ss = st.nodes[k][j]
        kk = st.kk[k]
        xs, zs = st.step[k]
        x, z = _rotated(cs, ss, kk, xs, zs)  # the segment's start
        if f < 0.0:
            return k, x, z
        t = f * st.a[k]
        t2 = t * t
        s1, c1, ds1, dc1, _ = _scalars(kk.real * t2)
        xt = complex(t2 * c1, _H * t2 * t2 * dc1)  # the arc point in its segment's start frame
        zt = complex(self.h2 + t * s1, _H * t2 * t * ds1)
        xa, za = _rotated(cj, sj, kk, xt, zt)
        return k, x + xa, z + za

    def point(self, st: SectionState, i: int) -> Vec:
        """Sample i in the world."""
        k, xi, z = self._local(st, i)
        ux, uy = st.u[k]
        x = xi.real
        return _add(st.org[k], _apply(st.rot[k], (x * ux, x * uy, z.real)))

    def points(self, st: SectionState, idx: np.ndarray) -> np.ndarray:
        """(K, 3) the samples ``idx`` (meant for a few: scalar math per sample)."""
        return np.array([self.point(st, i) for i in idx.tolist()]).reshape(-1, 3)

    def _world_jac(self, st: SectionState) -> list[tuple[Vec, Vec, Vec, Vec]]:
        if st.world_jac is None:  # only the sections with samples beyond them: not the last
            out = []
            for i in range(N_SECTIONS - 1):
                r = st.rot[i]
                (tx, ty), (wx, wy) = st.tip_jac[i], st.tip_rot[i]
                out.append((_apply(r, tx), _apply(r, ty), _apply(r, wx), _apply(r, wy)))
            st.world_jac = out
        return st.world_jac

    def _columns(self, st: SectionState, i: int) -> tuple[Vec, list[Vec]]:
        """Sample i in the world and its six Jacobian columns."""
        k, xc, zc = self._local(st, i)
        ux, uy = st.u[k]
        r = st.rot[k]
        xi = xc.real
        p = _add(st.org[k], _apply(r, (xi * ux, xi * uy, zc.real)))
        wj = self._world_jac(st) if k > 0 else []
        zero: Vec = (0.0, 0.0, 0.0)
        cols: list[Vec] = [zero] * (2 * N_SECTIONS)
        for m in range(k):
            tip = st.org[m + 1]
            arm = (p[0] - tip[0], p[1] - tip[1], p[2] - tip[2])
            ax, ay, bx, by = wj[m]
            cols[2 * m] = _add(ax, _cross(bx, arm))
            cols[2 * m + 1] = _add(ay, _cross(by, arm))
        lx, ly = _planar_jacobian(ux, uy, xi, xc.imag / _H, zc.imag / _H)
        cols[2 * k] = _apply(r, lx)
        cols[2 * k + 1] = _apply(r, ly)
        return p, cols

    def jacobian(self, st: SectionState, idx: np.ndarray) -> np.ndarray:
        """(K, 3, 6) d point / d u of the samples ``idx``."""
        out = [self._columns(st, i)[1] for i in idx.tolist()]
        return np.array(out).reshape(-1, 2 * N_SECTIONS, 3).transpose(0, 2, 1)

    def normal_jacobian(self, st: SectionState, idx: np.ndarray, normal: np.ndarray) -> np.ndarray:
        """(K, 6) n_i^T J_i of the samples ``idx`` with unit normals ``normal`` (K, 3)."""
        rows = []
        for i, nv in zip(idx.tolist(), normal.tolist(), strict=True):
            _, cols = self._columns(st, i)
            rows.append([c[0] * nv[0] + c[1] * nv[1] + c[2] * nv[2] for c in cols])
        return np.array(rows).reshape(-1, 2 * N_SECTIONS)


def _add(a: Vec, b: Vec) -> Vec:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


__all__ = ["SectionChain", "SectionState"]
