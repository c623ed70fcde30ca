"""``clearance.contact_arrays`` for a handful of points, in scalar Python.

The simulator's contact broad phase queries only the few backbone samples that could touch
(usually 1-20); the vectorised query costs ~25 numpy calls per row and surface however few the
points, so for a handful of points plain float arithmetic is several times faster. The same
formulas as ``surfaces.surface_distances`` / ``clearance.blade_pairs`` and the normals, in the
same pair order. ``tests/test_contact_small.py`` checks it against the
vectorised query.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ppcm_gui.engine.model import EngineModel

SMALL_MAX = 32  # at most this many points take the scalar path (faster up to ~32 measured)

Vec = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class _Row:
    axial: float
    half: float
    r_lo: float
    r_hi: float
    thickness: float
    n: int
    start: int
    sweep: float
    hub_r: float
    clocking: float


@dataclass(frozen=True, slots=True)
class _Tables:
    R: tuple[Vec, Vec, Vec]  # rows of the engine-from-base rotation
    t: Vec
    t_port: Vec
    z: Vec  # port axis (engine frame)
    rc: float
    half_d: float
    port_d: float
    rh: float
    h0: float
    h1: float
    rows: tuple[_Row, ...]
    # per blade: centre, span and chord directions, half span / chord / thickness
    blades: tuple[tuple[Vec, Vec, Vec, float, float, float], ...]


def _vec(a: np.ndarray) -> Vec:
    return (float(a[0]), float(a[1]), float(a[2]))


def tables(model: EngineModel) -> _Tables:
    """The model's geometry as Python floats (built once per model, kept on it)."""
    cached: _Tables | None = model.__dict__.get("_contact_small_tables")
    if cached is not None:
        return cached
    R = model._R
    rows = []
    for si, st in enumerate(model.stages):
        ax, half, r_lo, r_hi = (float(x) for x in model.stage_bounds[si])
        rows.append(
            _Row(
                ax,
                half,
                r_lo,
                r_hi,
                float(st.thickness_mm),
                int(st.blade_count),
                int(model.stage_slice(si).start),
                0.5 * st.chord_mm * abs(math.sin(math.radians(st.stagger_deg))),
                float(st.hub_radius_mm),
                math.radians(st.clocking_deg),
            )
        )
    b = model.blades
    blades = tuple(
        (
            _vec(b.center[k]),
            _vec(b.span_dir[k]),
            _vec(b.chord_dir[k]),
            float(b.half_span[k]),
            float(b.half_chord[k]),
            float(b.half_thickness[k]),
        )
        for k in range(len(b.center))
    )
    h0, h1 = model.hub_extent_mm
    out = _Tables(
        (_vec(R[0]), _vec(R[1]), _vec(R[2])),
        _vec(model._t),
        _vec(model._t_port),
        _vec(R[:, 2]),
        float(model.casing_radius_mm),
        0.5 * float(model.port.diameter_mm),
        float(model.port.diameter_mm),
        float(model.hub_radius_mm),
        float(h0),
        float(h1),
        tuple(rows),
        blades,
    )
    model.__dict__["_contact_small_tables"] = out
    return out


def _dot(a: Vec, b: Vec) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _in_hole(tb: _Tables, q: Vec) -> bool:
    rel = (q[0] - tb.t_port[0], q[1] - tb.t_port[1], q[2] - tb.t_port[2])
    along = _dot(rel, tb.z)
    r2 = _dot(rel, rel) - along * along
    return r2 < 0.25 * tb.port_d * tb.port_d and abs(along) < tb.port_d


def _axis_offset(tb: _Tables, p: Vec) -> Vec:
    """p minus the port axis' nearest point: the radial offset from the port axis."""
    rel = (p[0] - tb.t[0], p[1] - tb.t[1], p[2] - tb.t[2])
    along = _dot(rel, tb.z)
    z = tb.z
    return (rel[0] - along * z[0], rel[1] - along * z[1], rel[2] - along * z[2])


def _casing(tb: _Tables, p: Vec, rho: float) -> tuple[float, bool]:
    """(casing distance, whether the point is just below the port hole: the rim piece)."""
    rc, half_d = tb.rc, tb.half_d
    if rho > rc:
        off = _axis_offset(tb, p)
        r_axis = math.sqrt(_dot(off, off))
        if r_axis < half_d:
            return half_d - r_axis, False
        return -min(rho - rc, r_axis - half_d), False
    scale = rc / rho if rho > 1e-9 else 1.0
    q = (p[0], p[1] * scale, p[2] * scale)
    if _in_hole(tb, q):
        off = _axis_offset(tb, q)
        return math.hypot(rc - rho, half_d - math.sqrt(_dot(off, off))), True
    return rc - rho, False


def _hub(tb: _Tables, p: Vec, rho: float) -> float:
    if tb.rh <= 0:
        return math.inf
    radial = rho - tb.rh
    axial = max(tb.h0 - p[0], p[0] - tb.h1)
    if axial <= 0:
        return radial
    if radial <= 0:
        return axial
    return math.hypot(max(radial, 0.0), axial)


def _casing_normal(tb: _Tables, p: Vec, rho: float) -> Vec:
    safe = rho if rho > 1e-9 else 1.0
    if rho > tb.rc:
        off = _axis_offset(tb, p)
        r_axis = math.sqrt(_dot(off, off))
        if r_axis < tb.half_d or rho - tb.rc > r_axis - tb.half_d:
            if r_axis > 1e-12:
                return (-off[0] / r_axis, -off[1] / r_axis, -off[2] / r_axis)
            return (1.0, 0.0, 0.0)
    return (0.0, -p[1] / safe, -p[2] / safe)


def _rim_normal(tb: _Tables, p: Vec, rho: float) -> Vec:
    """``surfaces.rim_normals`` of one point (just below the port hole)."""
    rc = tb.rc
    safe = rho if rho > 1e-9 else 1.0
    e_y, e_z = p[1] / safe, p[2] / safe
    scale = rc / safe
    off = _axis_offset(tb, (p[0], p[1] * scale, p[2] * scale))
    r = math.sqrt(_dot(off, off))
    if r <= 1e-12:
        return (0.0, -e_y, -e_z)
    o = (off[0] / r, off[1] / r, off[2] / r)
    along_e = o[1] * e_y + o[2] * e_z
    a = rc - rho
    b = tb.half_d - r
    n = (
        -b * o[0],
        -b * scale * (o[1] - along_e * e_y) - a * e_y,
        -b * scale * (o[2] - along_e * e_z) - a * e_z,
    )
    norm = math.sqrt(_dot(n, n))
    if norm <= 1e-12:
        return (0.0, -e_y, -e_z)
    return (n[0] / norm, n[1] / norm, n[2] / norm)


def _hub_normal(tb: _Tables, p: Vec, rho: float) -> Vec:
    safe = rho if rho > 1e-9 else 1.0
    e = (0.0, p[1] / safe, p[2] / safe)
    axial = max(tb.h0 - p[0], p[0] - tb.h1)
    if axial <= 0:
        return e
    radial = max(rho - tb.rh, 0.0)
    sx = 1.0 if p[0] > tb.h1 else -1.0
    c = (axial * sx, radial * e[1], radial * e[2])
    norm = math.sqrt(_dot(c, c))
    if norm <= 0:
        return e
    return (c[0] / norm, c[1] / norm, c[2] / norm)


def _blade_pairs(
    tb: _Tables, pe: list[Vec], rho: list[float], cutoff: float
) -> list[tuple[int, int, float, Vec]]:
    """(point, flat blade, surface distance, mid-plane point) like ``blade_pairs``."""
    out = []
    for row in tb.rows:
        m = cutoff + row.thickness
        reach = cutoff + 0.5 * row.thickness
        pitch = 2.0 * math.pi / row.n
        for i, (p, rp) in enumerate(zip(pe, rho, strict=True)):
            if abs(p[0] - row.axial) > row.half + m or rp < row.r_lo - m or rp > row.r_hi + m:
                continue
            alpha = math.atan2(row.sweep, max(row.hub_r, rp - reach))
            ratio = reach / (rp if rp > 0 else 1.0) if rp > reach else 2.0
            width = alpha + math.asin(min(ratio, 1.0)) if ratio < 1.0 else math.pi
            theta = math.atan2(p[2], p[1]) - row.clocking
            lo = math.ceil((theta - width) / pitch - 1e-9)
            hi = math.floor((theta + width) / pitch + 1e-9)
            for j in range(min(max(hi - lo + 1, 0), row.n)):
                k = row.start + (lo + j) % row.n
                c, sd, cd, hs, hc, ht = tb.blades[k]
                rel = (p[0] - c[0], p[1] - c[1], p[2] - c[2])
                a = min(max(_dot(rel, sd), -hs), hs)
                b = min(max(_dot(rel, cd), -hc), hc)
                off = (
                    rel[0] - a * sd[0] - b * cd[0],
                    rel[1] - a * sd[1] - b * cd[1],
                    rel[2] - a * sd[2] - b * cd[2],
                )
                dist = math.sqrt(_dot(off, off)) - ht
                out.append((i, k, dist, (p[0] - off[0], p[1] - off[1], p[2] - off[2])))
    return out


def small_contact_arrays(
    model: EngineModel, p: np.ndarray, radius_mm: float, with_normals: bool
) -> tuple[list[int], list[int], list[int], list[float], list[Vec], list[Vec] | None]:
    """Scalar ``contact_arrays`` of checked base-frame points ``p`` (few): per pair the point,
    kind (0 blade, 1 casing, 2 hub), flat blade index (-1), gap, surface point and normal
    (engine frame)."""
    pts, kind, blade, gap, surf, normals = small_pairs(
        model, p.tolist(), radius_mm, math.inf if with_normals else -math.inf
    )
    if not with_normals:
        return pts, kind, blade, gap, surf, None
    return pts, kind, blade, gap, surf, [n for n in normals if n is not None]


def small_pairs(
    model: EngineModel, p: list[list[float]] | list[Vec], radius_mm: float, normals_below: float
) -> tuple[list[int], list[int], list[int], list[float], list[Vec], list[Vec | None]]:
    """:func:`small_contact_arrays` of base-frame points given as a list, with the normal of
    only those pairs whose surface distance is below ``normals_below`` (None for the others:
    the simulator needs the normals of the penetrating pairs only)."""
    tb = tables(model)
    R, t = tb.R, tb.t
    pe: list[Vec] = []
    for x, y, z in p:
        pe.append(
            (
                R[0][0] * x + R[0][1] * y + R[0][2] * z + t[0],
                R[1][0] * x + R[1][1] * y + R[1][2] * z + t[1],
                R[2][0] * x + R[2][1] * y + R[2][2] * z + t[2],
            )
        )
    rho = [math.hypot(q[1], q[2]) for q in pe]
    pts: list[int] = []
    kind: list[int] = []
    blade: list[int] = []
    gap: list[float] = []
    surf: list[Vec] = []
    normals: list[Vec | None] = []
    hubs = []
    for i, (q, r) in enumerate(zip(pe, rho, strict=True)):
        d, below = _casing(tb, q, r)
        if d < radius_mm:
            scale = tb.rc / r if r > 1e-9 else 1.0
            pts.append(i)
            kind.append(1)
            blade.append(-1)
            gap.append(d - radius_mm)
            surf.append((q[0], q[1] * scale, q[2] * scale))
            if d < normals_below:
                normals.append(_rim_normal(tb, q, r) if below else _casing_normal(tb, q, r))
            else:
                normals.append(None)
        d = _hub(tb, q, r)
        if d < radius_mm:
            hubs.append((i, d))
    for i, d in hubs:
        q, r = pe[i], rho[i]
        x = min(max(q[0], tb.h0), tb.h1)
        rq = math.hypot(q[1], q[2])
        scale = tb.rh / rq if rq > 1e-9 else 1.0
        pts.append(i)
        kind.append(2)
        blade.append(-1)
        gap.append(d - radius_mm)
        surf.append((x, q[1] * scale, q[2] * scale))
        normals.append(_hub_normal(tb, q, r) if d < normals_below else None)
    for i, k, d, mid in _blade_pairs(tb, pe, rho, radius_mm):
        if d >= radius_mm:
            continue
        pts.append(i)
        kind.append(0)
        blade.append(k)
        gap.append(d - radius_mm)
        surf.append(mid)
        if d < normals_below:
            q = pe[i]
            off = (q[0] - mid[0], q[1] - mid[1], q[2] - mid[2])
            norm = math.sqrt(_dot(off, off))
            if norm > 1e-12:
                normals.append((off[0] / norm, off[1] / norm, off[2] / norm))
            else:
                normals.append(_vec(model.blades.normal[k]))
        else:
            normals.append(None)
    return pts, kind, blade, gap, surf, normals
