"""Backbone samples and their analytic Jacobians from the segment chain (the plant's hot path).

``backbone.Backbone`` gives the same samples by a padded, complex-step evaluation (exact to
rounding, but ~1 ms per Jacobian); this module computes them from the frames of the 28 segments
and differentiates them in closed form, so one evaluation costs a few dozen small numpy calls.

Every segment is half a disk, an arc, half a disk. The arc of section ``k`` (length ``a``,
curvature vector ``u``) ends at ``P = (a^2 C u_x, a^2 C u_y, a S)`` of its start frame, rotated
by ``exp([phi]x)``, ``phi = a (-u_y, u_x, 0)`` (``S``, ``C`` of ``q = a^2 |u|^2``, see
``backbone.py``). Changing ``u`` moves the arc end by ``dP/du`` and turns it by the SO(3) left
Jacobian ``J_l(phi) dphi/du``; everything beyond the arc moves rigidly with it, so a point ``p``
beyond arc ``m`` moves by ``(V_m + [e_m]x W_m - [p]x W_m) du`` (``V_m``, ``W_m`` the arc end's
translation and rotation Jacobians in the world, ``e_m`` the arc end). Summing over the arcs
proximal of a point (prefix sums) gives its Jacobian; a point inside an arc adds that arc's own
``dP(t)/du`` at its arc position ``t``. Tests compare both with the complex-step reference and
with finite differences.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ppcm_gui.devices.sim.backbone import Backbone
from ppcm_gui.devices.sim.geometry import N_SECTIONS

_Q_SERIES = 1e-2
_EYE = np.eye(3)


def _s_c(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """S(q) = sin(r)/r and C(q) = (1 - cos r)/q = S(q/4)^2 / 2, r = sqrt(q), elementwise
    (q >= 0; the half-angle form has no cancellation; below r = 1e-8, S = 1 to rounding)."""
    r = np.maximum(np.sqrt(q), 1e-8)
    half = np.sin(0.5 * r) / (0.5 * r)
    return np.sin(r) / r, 0.5 * half * half


def _scalars(q: float) -> tuple[float, float, float, float, float]:
    """S, C, dS/dq, dC/dq and D = (1 - S)/q at one q (series below ``_Q_SERIES``)."""
    if q < _Q_SERIES:
        return (
            1.0 - q / 6.0 + q * q / 120.0 - q**3 / 5040.0 + q**4 / 362880.0,
            0.5 - q / 24.0 + q * q / 720.0 - q**3 / 40320.0 + q**4 / 3628800.0,
            -1.0 / 6.0 + q / 60.0 - q * q / 1680.0 + q**3 / 90720.0,
            -1.0 / 24.0 + q / 360.0 - q * q / 13440.0 + q**3 / 907200.0,
            1.0 / 6.0 - q / 120.0 + q * q / 5040.0 - q**3 / 362880.0,
        )
    r = math.sqrt(q)
    s = math.sin(r) / r
    c = 0.5 * (math.sin(0.5 * r) / (0.5 * r)) ** 2
    return s, c, (math.cos(r) - s) / (2.0 * q), (0.5 * s - c) / q, (1.0 - s) / q


def _derivatives(
    q: np.ndarray, s: np.ndarray, c: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """dS/dq, dC/dq and D(q) = (r - sin r)/r^3 = (1 - S)/q, elementwise."""
    small = q < _Q_SERIES
    qs = np.where(small, q, 0.0)
    qb = np.where(small, 1.0, q)
    ds = np.where(
        small,
        -1.0 / 6.0 + qs / 60.0 - qs * qs / 1680.0 + qs**3 / 90720.0,
        (np.cos(np.sqrt(qb)) - s) / (2.0 * qb),
    )
    dc = np.where(
        small,
        -1.0 / 24.0 + qs / 360.0 - qs * qs / 13440.0 + qs**3 / 907200.0,
        (0.5 * s - c) / qb,
    )
    d = np.where(
        small,
        1.0 / 6.0 - qs / 120.0 + qs * qs / 5040.0 - qs**3 / 362880.0,
        (1.0 - s) / qb,
    )
    return ds, dc, d


def _cross_cols(e: np.ndarray, m: np.ndarray) -> np.ndarray:
    """e (G, 3) x every column of m (G, 3, c) -> (G, 3, c)."""
    ex, ey, ez = e[:, 0, None], e[:, 1, None], e[:, 2, None]
    out = np.empty_like(m)
    out[:, 0] = ey * m[:, 2] - ez * m[:, 1]
    out[:, 1] = ez * m[:, 0] - ex * m[:, 2]
    out[:, 2] = ex * m[:, 1] - ey * m[:, 0]
    return out


def _cross_rows(p: np.ndarray, w: np.ndarray) -> np.ndarray:
    """p (K, 3) x every row of w (K, c, 3) -> (K, c, 3)."""
    px, py, pz = p[:, None, 0], p[:, None, 1], p[:, None, 2]
    out = np.empty_like(w)
    out[..., 0] = py * w[..., 2] - pz * w[..., 1]
    out[..., 1] = pz * w[..., 0] - px * w[..., 2]
    out[..., 2] = px * w[..., 1] - py * w[..., 0]
    return out


@dataclass
class ChainState:
    """One evaluation of the chain at (u, s): segment frames, and the Jacobian prefix sums."""

    u3: np.ndarray  # (3, 2) curvature vectors
    a: np.ndarray  # (3,) arc length per segment of each section
    rot: np.ndarray  # (G, 3, 3) world rotation of every arc's start frame
    start: np.ndarray  # (G, 3) arc starts (world)
    nodes: np.ndarray  # (G + 3, 3) segment starts, then the three section tips (world)
    t_cum: np.ndarray | None = None  # (G + 1, 6, 3) prefix sums of V_m + [e_m]x W_m
    w_cum: np.ndarray | None = None  # (G + 1, 6, 3) prefix sums of W_m
    # what ``add_jacobian`` reuses from the frames: per-section S, C, S', C', D of q = a^2 |u|^2,
    # [w]x, [w]x^2 and the arc end in its start frame
    sc: list[tuple[float, float, float, float, float]] | None = None
    tr: np.ndarray | None = None  # (G, 3, 2) per arc: V_m + [e_m]x W_m (own section's columns)
    om: np.ndarray | None = None  # (G, 3, 2) per arc: W_m
    wx: np.ndarray | None = None
    wx2: np.ndarray | None = None
    p_end: np.ndarray | None = None


def _arc_local(
    u3: np.ndarray, t: np.ndarray, k: np.ndarray, *, derivative: bool = False
) -> tuple[np.ndarray, np.ndarray | None]:
    """P(t) = (t^2 C u_x, t^2 C u_y, t S) of sections k at arc lengths t, and dP/du (K, 3, 2):
    rows x, y = t^2 C e + 2 t^4 C' u u^T, z = 2 t^3 S' u^T."""
    ux, uy = u3[k, 0], u3[k, 1]
    q = (ux * ux + uy * uy) * t * t
    s, c = _s_c(q)
    t2c = t * t * c
    p = np.stack([t2c * ux, t2c * uy, t * s], axis=-1)
    if not derivative:
        return p, None
    ds, dc, _ = _derivatives(q, s, c)
    dp = np.empty((len(t), 3, 2))
    cross = 2.0 * t**4 * dc
    dp[:, 0, 0] = t2c + cross * ux * ux
    dp[:, 1, 1] = t2c + cross * uy * uy
    dp[:, 0, 1] = dp[:, 1, 0] = cross * ux * uy
    tz = 2.0 * t**3 * ds
    dp[:, 2, 0] = tz * ux
    dp[:, 2, 1] = tz * uy
    return p, dp


_FEW = 8  # up to this many arc points go through the scalar _arc_local_few


def _arc_local_few(
    u3: np.ndarray, t: np.ndarray, k: np.ndarray, *, derivative: bool = False
) -> tuple[np.ndarray, np.ndarray | None]:
    """``_arc_local`` for a few points in scalar math (a dozen numpy calls saved)."""
    u = u3.tolist()
    rows: list[tuple[float, float, float]] = []
    drows: list[tuple[tuple[float, float], ...]] = []
    for tt, kk in zip(t.tolist(), k.tolist(), strict=True):
        ux, uy = u[kk]
        sc = _scalars((ux * ux + uy * uy) * tt * tt)
        _arc_point(ux, uy, tt, sc, rows, drows if derivative else None)
    return np.array(rows).reshape(-1, 3), (
        np.array(drows).reshape(-1, 3, 2) if derivative else None
    )


def _arc_point(
    ux: float,
    uy: float,
    t: float,
    sc: tuple[float, float, float, float, float],
    rows: list[tuple[float, float, float]],
    drows: list[tuple[tuple[float, float], ...]] | None,
) -> None:
    """Append P(t) and, when ``drows`` is given, dP/du of one arc point (scalar math)."""
    s, c, ds, dc, _ = sc
    t2c = t * t * c
    rows.append((t2c * ux, t2c * uy, t * s))
    if drows is not None:
        cross = 2.0 * t**4 * dc
        tz = 2.0 * t**3 * ds
        drows.append(
            (
                (t2c + cross * ux * ux, cross * ux * uy),
                (cross * ux * uy, t2c + cross * uy * uy),
                (tz * ux, tz * uy),
            )
        )


def _arc_end(
    u3: np.ndarray,
    a: np.ndarray,
    sc: list[tuple[float, float, float, float, float]],
    *,
    derivative: bool,
) -> tuple[np.ndarray, np.ndarray | None]:
    """P(a) (3, 3) and dP/du (3, 3, 2) at the end of every section's arc (scalar math)."""
    rows: list[tuple[float, float, float]] = []
    drows: list[tuple[tuple[float, float], ...]] = []
    for (ux, uy), ak, sck in zip(u3.tolist(), a.tolist(), sc, strict=True):
        _arc_point(ux, uy, ak, sck, rows, drows if derivative else None)
    return np.array(rows), (np.array(drows) if derivative else None)


class SegmentChain:
    """Analytic samples and Jacobians in the layout of a :class:`backbone.Backbone`."""

    def __init__(self, backbone: Backbone) -> None:
        self.bb = backbone
        geom = backbone.geom
        self.h = float(geom.disk_height_mm)
        self.n = [int(x) for x in geom.n_segments]
        self.nmax = max(self.n)
        self.m = list(backbone.m)
        self.seg_sec = np.concatenate([np.full(n, k) for k, n in enumerate(self.n)])
        self.seg_j = np.concatenate([np.arange(n) for n in self.n])
        self.g = len(self.seg_sec)
        self.jj = np.arange(self.nmax + 1, dtype=float)
        # every sample: a node (segment start / tip) or a point at a fraction of an arc
        node, arc_seg, arc_frac, prefix = [], [], [], []
        first = 0
        for k in range(N_SECTIONS):
            for j in range(self.n[k]):
                gseg = first + j
                node.append(gseg)
                arc_seg.append(-1)
                arc_frac.append(0.0)
                prefix.append(gseg)
                for f in range(self.m[k] + 1):
                    node.append(-1)
                    arc_seg.append(gseg)
                    arc_frac.append(f / self.m[k])
                    prefix.append(gseg)
            first += self.n[k]
            node.append(self.g + k)
            arc_seg.append(-1)
            arc_frac.append(0.0)
            prefix.append(first)
        self.node = np.array(node)
        assert len(self.node) == backbone.size
        # path length from the base to every sample (see path_lengths): section, whole
        # segments before it, and the part of its own segment
        sec = backbone.section_of_point
        whole = np.array(prefix) - np.concatenate([[0], np.cumsum(self.n)[:-1]])[sec]
        self._path_sec = sec
        self._path_whole = whole.astype(float)
        self._path_arc = np.where(np.array(arc_seg) >= 0, np.array(arc_frac), 0.0)
        self._path_half = (np.array(arc_seg) >= 0).astype(float)
        self.arc_seg = np.array(arc_seg)
        self.arc_frac = np.array(arc_frac)
        self.prefix = np.array(prefix)
        self.disk_nodes = self.node[backbone.disk_index]
        assert np.all(self.disk_nodes >= 0)  # disk centres are segment ends: nodes
        self._cols = 2 * self.seg_sec[:, None] + np.arange(2)[None, :]  # (G, 2)
        self._rows = np.arange(self.g)[:, None]
        self._sec = np.arange(N_SECTIONS)
        self._n_idx = np.array(self.n)
        # statics of the disk loads: which disks lie beyond each arc, and per-section sums
        self._disk_beyond = (
            self.prefix[backbone.disk_index][None, :] > np.arange(self.g)[:, None]
        ).astype(float)
        self._arc_sum = (self.seg_sec[None, :] == np.arange(N_SECTIONS)[:, None]).astype(float)

    def path_lengths(self, s: np.ndarray) -> np.ndarray:
        """(N,) length of the backbone path from the base to every sample at lengths s (3,),
        or at per-sample lengths s (N, 3)."""
        s = np.asarray(s, dtype=float)
        k = self._path_sec
        if s.ndim == 1:
            s = np.broadcast_to(s, (len(k), N_SECTIONS))
        rows = np.arange(len(k))
        a = self.bb.geom.arc_lengths(s)[rows, k]
        before = (np.cumsum(s, axis=1) - s)[rows, k]
        out: np.ndarray = (
            before
            + self._path_whole * (self.h + a)
            + self._path_half * 0.5 * self.h
            + self._path_arc * a
        )
        return out

    def state(self, u: np.ndarray, s: np.ndarray, *, jacobian: bool = True) -> ChainState:
        """Segment frames at curvature u (6,) and section lengths s (3,); with ``jacobian``
        also the prefix sums :meth:`jacobian` needs."""
        u3 = np.asarray(u, dtype=float).reshape(N_SECTIONS, 2)
        a = self.bb.geom.arc_lengths(np.asarray(s, dtype=float))  # (3,)
        h2 = 0.5 * self.h
        ux, uy = u3[:, 0], u3[:, 1]
        kk = ux * ux + uy * uy
        # [w]x and [w]x^2 = w w^T - |w|^2 I for w = (-u_y, u_x, 0), per section
        wx = np.zeros((N_SECTIONS, 3, 3))
        wx[:, 0, 2], wx[:, 1, 2] = ux, uy
        wx[:, 2, 0], wx[:, 2, 1] = -ux, -uy
        wx2 = np.zeros((N_SECTIONS, 3, 3))
        wx2[:, 0, 0], wx2[:, 1, 1], wx2[:, 2, 2] = -ux * ux, -uy * uy, -kk
        wx2[:, 0, 1] = wx2[:, 1, 0] = -ux * uy
        # rotations of the segment starts j = 0..nmax within each section
        t = a[:, None] * self.jj  # (3, nmax+1)
        s_j, c_j = _s_c(kk[:, None] * t * t)
        rot_loc = (
            _EYE
            + (t * s_j)[..., None, None] * wx[:, None]
            + (t * t * c_j)[..., None, None] * wx2[:, None]
        )
        # one segment: half disk, arc, half disk; its starts in the section's base frame
        sc = [_scalars(q) for q in (kk * a * a).tolist()]
        p_end, _ = _arc_end(u3, a, sc, derivative=False)
        step = p_end + rot_loc[:, 1, :, 2] * h2
        step[:, 2] += h2
        steps = (rot_loc[:, : self.nmax] @ step[:, None, :, None])[..., 0]
        org_loc = np.zeros((N_SECTIONS, self.nmax + 1, 3))
        np.cumsum(steps, axis=1, out=org_loc[:, 1:])
        # section base frames in the world
        rot_end = rot_loc[self._sec, self._n_idx]
        org_end = org_loc[self._sec, self._n_idx]
        rb = np.empty((N_SECTIONS, 3, 3))
        pb = np.empty((N_SECTIONS, 3))
        rb[0], pb[0] = _EYE, 0.0
        for k in range(1, N_SECTIONS):
            rb[k] = rb[k - 1] @ rot_end[k - 1]
            pb[k] = pb[k - 1] + rb[k - 1] @ org_end[k - 1]
        ks, js = self.seg_sec, self.seg_j
        rbk = rb[ks]
        rw = rbk @ rot_loc[ks, js]  # (G, 3, 3)
        nodes = np.empty((self.g + N_SECTIONS, 3))
        nodes[: self.g] = pb[ks] + (rbk @ org_loc[ks, js][:, :, None])[..., 0]
        nodes[self.g :] = pb + (rb @ org_end[:, :, None])[..., 0]
        start = nodes[: self.g] + rw[:, :, 2] * h2  # arc starts
        st = ChainState(u3, a, rw, start, nodes, sc=sc, wx=wx, wx2=wx2, p_end=p_end)
        if jacobian:
            self.add_jacobian(st)
        return st

    def add_jacobian(self, st: ChainState, *, prefix: bool = True) -> None:
        """Fill in the per-arc Jacobians (and with ``prefix`` their prefix sums, which
        :meth:`jacobian` needs) of a state made with ``jacobian=False``: the contact model
        evaluates the energy at a trial shape first, and the gradient there only if the line
        search accepts it; gravity needs only the per-arc part (:meth:`gravity_gradient`)."""
        if st.tr is None:
            self._arc_jacobians(st)
        if prefix and st.t_cum is None:
            assert st.tr is not None and st.om is not None
            contrib = np.zeros((2, self.g, 2 * N_SECTIONS, 3))
            contrib[0, self._rows, self._cols] = np.swapaxes(st.tr, 1, 2)
            contrib[1, self._rows, self._cols] = np.swapaxes(st.om, 1, 2)
            cum = np.zeros((2, self.g + 1, 2 * N_SECTIONS, 3))
            np.cumsum(contrib, axis=1, out=cum[:, 1:])
            st.t_cum, st.w_cum = cum[0], cum[1]

    def _arc_jacobians(self, st: ChainState) -> None:
        sc, wx, wx2, p_end = st.sc, st.wx, st.wx2, st.p_end
        assert sc is not None and wx is not None and wx2 is not None and p_end is not None
        a, rw, start = st.a, st.rot, st.start
        ks = self.seg_sec
        _, dp_end = _arc_end(st.u3, a, sc, derivative=True)
        assert dp_end is not None
        # the arc's rotation Jacobian J_l(phi) dphi/du, phi = a w: columns a J_l e_y, -a J_l e_x
        c_a = np.array([x[1] for x in sc])
        d_a = np.array([x[4] for x in sc])
        j_l = _EYE + (a * c_a)[:, None, None] * wx + (a * a * d_a)[:, None, None] * wx2
        w_loc = np.empty((N_SECTIONS, 3, 2))
        w_loc[:, :, 0] = a[:, None] * j_l[:, :, 1]
        w_loc[:, :, 1] = -a[:, None] * j_l[:, :, 0]
        # per-arc translation and rotation Jacobians in the world
        end = start + (rw @ p_end[ks][:, :, None])[..., 0]  # arc ends
        v = rw @ dp_end[ks]  # (G, 3, 2)
        st.om = rw @ w_loc[ks]  # (G, 3, 2)
        st.tr = v + _cross_cols(end, st.om)

    def gravity_gradient(self, st: ChainState, mass: np.ndarray, g: np.ndarray) -> np.ndarray:
        """(6,) d/du of sum_j m_j g . p_j over the disk centres, by statics: arc m carries the
        force F_m = (sum of m_j beyond it) g and the moment M_m = (sum of m_j p_j beyond it) x g
        about the origin, so the derivative along its columns is tr_m^T F_m + W_m^T M_m
        (``tr_m = V_m + [e_m]x W_m``; the same as summing the disks' Jacobians, tested)."""
        self.add_jacobian(st, prefix=False)
        assert st.tr is not None and st.om is not None
        beyond = self._disk_beyond  # (G, D): disk j lies beyond arc m
        f = (beyond @ mass)[:, None] * g[None, :]  # (G, 3)
        mp = beyond @ (mass[:, None] * self.disk_points(st))  # (G, 3)
        mom = np.empty_like(mp)
        mom[:, 0] = mp[:, 1] * g[2] - mp[:, 2] * g[1]
        mom[:, 1] = mp[:, 2] * g[0] - mp[:, 0] * g[2]
        mom[:, 2] = mp[:, 0] * g[1] - mp[:, 1] * g[0]
        per_arc = np.einsum("gic,gi->gc", st.tr, f) + np.einsum("gic,gi->gc", st.om, mom)
        out: np.ndarray = (self._arc_sum @ per_arc).reshape(2 * N_SECTIONS)
        return out

    def disk_points(self, st: ChainState) -> np.ndarray:
        """(D, 3) the disk centres (``backbone.disk_index`` order)."""
        out: np.ndarray = st.nodes[self.disk_nodes]
        return out

    def points(self, st: ChainState, idx: np.ndarray | None = None) -> np.ndarray:
        """(K, 3) the samples ``idx`` (all when None)."""
        idx = np.arange(len(self.node)) if idx is None else np.asarray(idx, dtype=np.int64)
        out = np.empty((len(idx), 3))
        node = self.node[idx]
        is_node = node >= 0
        out[is_node] = st.nodes[node[is_node]]
        on_arc = np.flatnonzero(~is_node)
        if on_arc.size:
            g = self.arc_seg[idx[on_arc]]
            k = self.seg_sec[g]
            local = _arc_local_few if on_arc.size <= _FEW else _arc_local
            p, _ = local(st.u3, st.a[k] * self.arc_frac[idx[on_arc]], k)
            out[on_arc] = st.start[g] + (st.rot[g] @ p[:, :, None])[..., 0]
        return out

    def jacobian(self, st: ChainState, idx: np.ndarray) -> np.ndarray:
        """(K, 3, 6) d point / d u of the samples ``idx``."""
        self.add_jacobian(st)
        assert st.t_cum is not None and st.w_cum is not None
        idx = np.asarray(idx, dtype=np.int64)
        c = self.prefix[idx]
        p = self.points(st, idx)
        jt = st.t_cum[c] - _cross_rows(p, st.w_cum[c])  # (K, 6, 3)
        inside = np.flatnonzero(self.arc_seg[idx] >= 0)
        if inside.size:  # a point on an arc also moves with that arc's own shape
            g = self.arc_seg[idx[inside]]
            k = self.seg_sec[g]
            local = _arc_local_few if inside.size <= _FEW else _arc_local
            _, loc = local(st.u3, st.a[k] * self.arc_frac[idx[inside]], k, derivative=True)
            assert loc is not None
            d = st.rot[g] @ loc  # (M, 3, 2)
            jt[inside[:, None], self._cols[g]] += np.swapaxes(d, 1, 2)
        return np.swapaxes(jt, 1, 2)
