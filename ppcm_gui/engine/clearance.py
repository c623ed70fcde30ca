"""Exact distance, clearance and contact queries between spheres and the engine model.

The manipulator is represented by points on its backbone with the tube radius around each
(spheres); every query is exact for that representation: casing (with the port bore), hub drum
and flat-plate blades. Blades are pruned per row by an axial slab / radial band widened by the
cut-off, which never changes the answer (tests compare with every blade). Points are in the
base (port) frame, as everything public in ``ppcm_gui.engine``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ppcm_gui.engine.contact_small import SMALL_MAX, small_contact_arrays
from ppcm_gui.engine.model import EngineModel
from ppcm_gui.engine.surfaces import (
    _casing_normals,
    _casing_point,
    _casing_points,
    _hub_normals,
    _hub_point,
    _hub_points,
)
from ppcm_gui.engine.surfaces import surface_distances as surface_distances

KINDS = ("blade", "casing", "hub")


@dataclass(frozen=True, slots=True)
class Contact:
    """One point closer than ``radius`` to one object. ``gap_mm`` < 0 means interpenetration."""

    point_index: int
    kind: str  # "blade", "casing" or "hub"
    stage: int | None
    blade: int | None
    gap_mm: float  # surface distance minus the backbone radius
    surface_point: np.ndarray  # (3,) nearest point of the object (blade: its mid-plane), base frame
    normal: np.ndarray | None = None  # (3,) unit, base frame: the direction the gap grows


@dataclass(frozen=True, slots=True)
class Nearest:
    """The minimum clearance of a set of spheres, and where it is."""

    gap_mm: float  # < 0: interpenetration depth
    point_index: int
    point: np.ndarray  # (3,) the sphere centre, base frame
    surface_point: np.ndarray  # (3,) nearest point of the object, base frame
    kind: str
    stage: int | None
    blade: int | None

    def describe(self, model: EngineModel) -> str:
        """Short name of the object: "R1 blade 3", "casing", "hub"."""
        if self.kind == "blade" and self.stage is not None:
            return f"{model.stages[self.stage].name} blade {self.blade}"
        return self.kind


def check_points(points: np.ndarray, radius_mm: float) -> np.ndarray:
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] == 0:
        raise ValueError(f"points: expected an (N, 3) array with N >= 1, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("points: contains non-finite values")
    if not (math.isfinite(radius_mm) and 0 <= radius_mm <= 100):
        raise ValueError(f"radius_mm = {radius_mm!r}: out of range, allowed [0, 100]")
    return p


def blade_pairs(
    model: EngineModel, pe: np.ndarray, rho: np.ndarray, cutoff: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Candidate (point, blade) pairs whose bounding test passes, with exact distances.

    A stage is tested only for points in its axial slab / radial band widened by ``cutoff``
    (distances above it cannot matter to the caller), and each such point only against the
    blades in its angular window: a plate point at radius r lies within ``atan(c |sin g| / r)``
    of its blade's angle about the engine axis (c the half chord, g the stagger), a point at
    radius ``rho`` within ``D`` of it only reaches plate points at r >= rho - D, and it lies
    within ``asin(D / rho)`` of their angle, so blades outside ``atan(c |sin g| / max(r_hub,
    rho - D)) + asin(D / rho)`` are farther than the cut-off. Returns point indices, flat
    blade indices, surface distances and the nearest mid-plane points (engine frame).
    """
    b = model.blades
    out_p, out_k, out_d, out_q = [], [], [], []
    bounds = model.stage_bounds
    x = pe[:, 0]
    for si, st in enumerate(model.stages):
        ax, half, r_lo, r_hi = bounds[si]
        m = cutoff + st.thickness_mm
        sel = (np.abs(x - ax) <= half + m) & (rho >= r_lo - m) & (rho <= r_hi + m)
        idx = np.flatnonzero(sel)
        if idx.size == 0:
            continue
        n = st.blade_count
        start = model.stage_slice(si).start
        reach = cutoff + 0.5 * st.thickness_mm  # distance to the mid-plane that can matter
        rp = rho[idx]
        sweep = 0.5 * st.chord_mm * abs(math.sin(math.radians(st.stagger_deg)))
        # plate points that can be within reach sit at radius >= max(r_hub, rho - reach)
        alpha = np.arctan2(sweep, np.maximum(st.hub_radius_mm, rp - reach))
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(rp > reach, reach / np.where(rp > 0, rp, 1.0), 2.0)
        width = np.where(ratio < 1.0, alpha + np.arcsin(np.minimum(ratio, 1.0)), math.pi)
        pitch = 2.0 * math.pi / n
        theta = np.arctan2(pe[idx, 2], pe[idx, 1]) - math.radians(st.clocking_deg)
        lo = np.ceil((theta - width) / pitch - 1e-9).astype(np.int64)
        hi = np.floor((theta + width) / pitch + 1e-9).astype(np.int64)
        count = np.clip(hi - lo + 1, 0, n)
        total = int(count.sum())
        if total == 0:
            continue
        first = np.cumsum(count) - count
        pts = np.repeat(idx, count)
        k = start + (np.repeat(lo - first, count) + np.arange(total)) % n
        rel = pe[pts] - b.center[k]
        sd, cd = b.span_dir[k], b.chord_dir[k]
        a = np.clip(np.einsum("kj,kj->k", rel, sd), -b.half_span[k], b.half_span[k])
        c = np.clip(np.einsum("kj,kj->k", rel, cd), -b.half_chord[k], b.half_chord[k])
        off = rel - a[:, None] * sd - c[:, None] * cd
        dist = np.sqrt(np.einsum("kj,kj->k", off, off)) - b.half_thickness[k]
        out_p.append(pts)
        out_k.append(k)
        out_d.append(dist)
        out_q.append(pe[pts] - off)
    if not out_p:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, np.zeros(0), np.zeros((0, 3))
    return (
        np.concatenate(out_p),
        np.concatenate(out_k),
        np.concatenate(out_d),
        np.concatenate(out_q),
    )


def nearest_blade_pairs(
    model: EngineModel, pe: np.ndarray, rho: np.ndarray, bound: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Pairs that include the nearest blade of the whole set whenever it is within ``bound``:
    growing cut-offs (1, 4, 16, ... mm) so the angular windows stay small; stops at the first
    cut-off that the nearest pair found lies within."""
    cut = 1.0
    while True:
        cut = min(cut, bound)
        found = blade_pairs(model, pe, rho, max(cut, 0.0))
        if cut >= bound or (found[2].size and float(found[2].min()) <= cut):
            return found
        cut *= 4.0


def clearance(model: EngineModel, points: np.ndarray, radius_mm: float) -> float:
    """Minimum gap (mm) between spheres of ``radius_mm`` at ``points`` (base frame) and the
    blades, casing and hub; negative = contact (interpenetration depth)."""
    pe = model.to_engine(check_points(points, radius_mm))
    d_cas, d_hub, rho = surface_distances(model, pe)
    best = float(min(d_cas.min(), d_hub.min()))
    _, _, d, _ = nearest_blade_pairs(model, pe, rho, max(best, 0.0))
    if d.size:
        best = min(best, float(d.min()))
    return best - radius_mm


def nearest(model: EngineModel, points: np.ndarray, radius_mm: float) -> Nearest:
    """The minimum clearance with the sphere and the object where it occurs."""
    p = check_points(points, radius_mm)
    pe = model.to_engine(p)
    d_cas, d_hub, rho = surface_distances(model, pe)
    i_c, i_h = int(np.argmin(d_cas)), int(np.argmin(d_hub))
    if d_cas[i_c] <= d_hub[i_h]:
        best, i, kind = float(d_cas[i_c]), i_c, "casing"
    else:
        best, i, kind = float(d_hub[i_h]), i_h, "hub"
    ip, ik, d, q = nearest_blade_pairs(model, pe, rho, max(best, 0.0))
    if d.size and float(d.min()) < best:
        j = int(np.argmin(d))
        k = int(ik[j])
        b = model.blades
        return Nearest(
            float(d[j]) - radius_mm,
            int(ip[j]),
            p[int(ip[j])].copy(),
            model.to_base(q[j]),
            "blade",
            int(b.stage[k]),
            int(b.index[k]),
        )
    q_e = _casing_point(model, pe[i], rho[i]) if kind == "casing" else _hub_point(model, pe[i])
    return Nearest(best - radius_mm, i, p[i].copy(), model.to_base(q_e), kind, None, None)


class ContactArrays(NamedTuple):
    """Every (point, object) pair closer than the radius, as arrays (the simulator's hot path)."""

    point_index: np.ndarray  # (K,) int
    kind: np.ndarray  # (K,) int, index into KINDS
    stage: np.ndarray  # (K,) int, -1 for casing and hub
    blade: np.ndarray  # (K,) int, -1 for casing and hub
    gap_mm: np.ndarray  # (K,) surface distance minus the radius (< 0: penetration)
    surface_point: np.ndarray  # (K, 3) nearest object point, base frame
    normal: np.ndarray | None  # (K, 3) unit gradient of the distance, base frame


def contact_arrays(
    model: EngineModel, points: np.ndarray, radius_mm: float, *, with_normals: bool = False
) -> ContactArrays:
    """Every (point, object) pair closer than ``radius_mm`` (unsorted), as arrays.

    ``with_normals`` adds the unit gradient of each distance (base frame): the direction in
    which the gap grows, used by the simulator's contact penalty.
    """
    p = check_points(points, radius_mm)
    if len(p) <= SMALL_MAX:
        return _small(model, p, radius_mm, with_normals)
    return vector_contact_arrays(model, p, radius_mm, with_normals)


def vector_contact_arrays(
    model: EngineModel, p: np.ndarray, radius_mm: float, with_normals: bool
) -> ContactArrays:
    """``contact_arrays`` of checked points, vectorised (any number of points)."""
    pe = model.to_engine(p)
    d_cas, d_hub, rho = surface_distances(model, pe)
    cas = np.flatnonzero(d_cas < radius_mm)
    hub = np.flatnonzero(d_hub < radius_mm)
    ip, ik, d, q = blade_pairs(model, pe, rho, radius_mm)
    hit = np.flatnonzero(d < radius_mm)
    ip, ik, d, q = ip[hit], ik[hit], d[hit], q[hit]
    q_cas = _casing_points(model, pe[cas], rho[cas])
    q_hub = _hub_points(model, pe[hub])
    normal = None
    if with_normals:
        off = pe[ip] - q
        norm = np.linalg.norm(off, axis=1, keepdims=True)
        n_bl = np.where(
            norm > 1e-12, off / np.where(norm > 1e-12, norm, 1.0), model.blades.normal[ik]
        )
        n_e = np.concatenate(
            [
                _casing_normals(model, pe[cas], rho[cas]),
                _hub_normals(model, pe[hub], rho[hub]),
                n_bl,
            ]
        )
        normal = model.direction_to_base(n_e)
    b = model.blades
    minus = np.full(cas.size + hub.size, -1, dtype=np.int64)
    return ContactArrays(
        point_index=np.concatenate([cas, hub, ip]).astype(np.int64),
        kind=np.concatenate(
            [np.full(cas.size, 1), np.full(hub.size, 2), np.zeros(ip.size, dtype=np.int64)]
        ).astype(np.int64),
        stage=np.concatenate([minus, b.stage[ik]]),
        blade=np.concatenate([minus, b.index[ik]]),
        gap_mm=np.concatenate([d_cas[cas], d_hub[hub], d]) - radius_mm,
        surface_point=model.to_base(np.concatenate([q_cas, q_hub, q])),
        normal=normal,
    )


def _small(
    model: EngineModel, p: np.ndarray, radius_mm: float, with_normals: bool
) -> ContactArrays:
    """``contact_arrays`` of a handful of points by the scalar path (``contact_small``)."""
    pts, kind, blade, gap, surf, normals = small_contact_arrays(model, p, radius_mm, with_normals)
    k = len(pts)
    if k == 0:
        empty = np.zeros(0, dtype=np.int64)
        return ContactArrays(
            empty,
            empty,
            empty,
            empty,
            np.zeros(0),
            np.zeros((0, 3)),
            np.zeros((0, 3)) if with_normals else None,
        )
    b = model.blades
    ik = np.array(blade, dtype=np.int64)
    on_blade = ik >= 0
    stage = np.full(k, -1, dtype=np.int64)
    index = np.full(k, -1, dtype=np.int64)
    stage[on_blade] = b.stage[ik[on_blade]]
    index[on_blade] = b.index[ik[on_blade]]
    normal = None
    if normals is not None:
        normal = model.direction_to_base(np.array(normals))
    return ContactArrays(
        point_index=np.array(pts, dtype=np.int64),
        kind=np.array(kind, dtype=np.int64),
        stage=stage,
        blade=index,
        gap_mm=np.array(gap),
        surface_point=model.to_base(np.array(surf)),
        normal=normal,
    )


def contacts(
    model: EngineModel, points: np.ndarray, radius_mm: float, *, with_normals: bool = False
) -> list[Contact]:
    """Every (point, object) pair closer than ``radius_mm``, most penetrating first."""
    ca = contact_arrays(model, points, radius_mm, with_normals=with_normals)
    out = [
        Contact(
            int(ca.point_index[j]),
            KINDS[int(ca.kind[j])],
            None if ca.stage[j] < 0 else int(ca.stage[j]),
            None if ca.blade[j] < 0 else int(ca.blade[j]),
            float(ca.gap_mm[j]),
            ca.surface_point[j],
            None if ca.normal is None else ca.normal[j],
        )
        for j in range(len(ca.gap_mm))
    ]
    out.sort(key=lambda c: c.gap_mm)
    return out


class PointGaps(NamedTuple):
    """Per-point clearance (the guard's and the 3-D view's view of the engine)."""

    gap_mm: np.ndarray  # (N,) gap of each sphere to its nearest object, capped at the cut-off
    normal: np.ndarray  # (N, 3) unit direction in which that gap grows, base frame
    nearest: Nearest  # the overall minimum, with its object


def point_gaps(
    model: EngineModel, points: np.ndarray, radius_mm: float, cutoff_mm: float = 50.0
) -> PointGaps:
    """Gap and gap direction of every sphere (exact up to ``cutoff_mm``; farther points report
    the cut-off and a zero normal), plus the overall nearest object."""
    p = check_points(points, radius_mm)
    pe = model.to_engine(p)
    d_cas, d_hub, rho = surface_distances(model, pe)
    n = len(p)
    gap = np.full(n, cutoff_mm + radius_mm)
    normal_e = np.zeros((n, 3))
    kind = np.full(n, -1)
    cas = d_cas < gap
    gap[cas] = d_cas[cas]
    kind[cas] = 1
    if cas.any():
        normal_e[cas] = _casing_normals(model, pe[cas], rho[cas])
    hub = d_hub < gap
    if hub.any():
        gap[hub] = d_hub[hub]
        kind[hub] = 2
        normal_e[hub] = _hub_normals(model, pe[hub], rho[hub])
    ip, ik, d, q = blade_pairs(model, pe, rho, cutoff_mm + radius_mm)
    best_q = np.full((n, 3), np.nan)
    best_k = np.full(n, -1)
    if d.size:
        order = np.lexsort((d, ip))  # per point, nearest blade first
        ip_s, d_s = ip[order], d[order]
        first = np.ones(len(ip_s), dtype=bool)
        first[1:] = ip_s[1:] != ip_s[:-1]
        sel = order[first]
        pts = ip[sel]
        closer = d[sel] < gap[pts]
        pts, sel = pts[closer], sel[closer]
        gap[pts] = d[sel]
        kind[pts] = 0
        best_q[pts] = q[sel]
        best_k[pts] = ik[sel]
        off = pe[pts] - q[sel]
        norm = np.linalg.norm(off, axis=1, keepdims=True)
        normal_e[pts] = np.where(
            norm > 1e-12, off / np.where(norm > 1e-12, norm, 1.0), model.blades.normal[ik[sel]]
        )
        del d_s
    i = int(np.argmin(gap))
    b = model.blades
    if kind[i] == 0:
        k = int(best_k[i])
        near = Nearest(
            float(gap[i]) - radius_mm,
            i,
            p[i].copy(),
            model.to_base(best_q[i]),
            "blade",
            int(b.stage[k]),
            int(b.index[k]),
        )
    elif kind[i] == 1:
        near = Nearest(
            float(gap[i]) - radius_mm,
            i,
            p[i].copy(),
            model.to_base(_casing_point(model, pe[i], rho[i])),
            "casing",
            None,
            None,
        )
    elif kind[i] == 2:
        near = Nearest(
            float(gap[i]) - radius_mm,
            i,
            p[i].copy(),
            model.to_base(_hub_point(model, pe[i])),
            "hub",
            None,
            None,
        )
    else:
        near = Nearest(cutoff_mm, i, p[i].copy(), p[i].copy(), "none", None, None)
    return PointGaps(
        np.minimum(gap - radius_mm, cutoff_mm), model.direction_to_base(normal_e), near
    )
