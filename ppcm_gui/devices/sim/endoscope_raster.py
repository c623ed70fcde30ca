"""Geometry passes of the simulated endoscope: the blade-id raster and the hub/casing rays.

Blades: sub-quads projected with the lens model and filled far-to-near (painter's algorithm)
into a blade-id buffer; the exact per-pixel ray/plate intersection happens in the shading pass,
so a raster error costs at most a pixel at a blade edge. Hub and casing: exact ray/cylinder
intersections with the port hole cut out of the casing.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import cv2
import numpy as np

from ppcm_gui.devices.sim.scene import Scene

_FINE = (4, 2)  # sub-quads per blade (span, chord) when it is near enough to curve visibly
FAR = np.float32(1e4)  # mm: "no surface" depth


def rasterise(
    scene: Scene,
    r_ce: np.ndarray,
    t_ce: np.ndarray,
    project: Callable[[np.ndarray], np.ndarray],
    size: tuple[int, int],
    fov_deg: float,
) -> np.ndarray:
    """Blade-id buffer (h, w) int32, 0 = no blade; sub-quads painted far to near."""
    b = scene.blades
    w, h = size
    c = b.center @ r_ce.T + t_ce
    u = b.span_dir @ r_ce.T * b.half_span[:, None]
    v = b.chord_dir @ r_ce.T * b.half_chord[:, None]
    dist = np.linalg.norm(c, axis=1)
    size = np.linalg.norm(u, axis=1) + np.linalg.norm(v, axis=1)
    # Cull blades entirely behind the camera or far outside the field (bounding sphere).
    cos_half = math.cos(min(math.pi, math.radians(0.5 * fov_deg) + 0.2))
    ang_ok = c[:, 2] + size >= cos_half * np.maximum(dist - size, 0.0)
    keep = (c[:, 2] + size > 0.05) & ang_ok
    fine = keep & (size > 0.25 * dist)  # subtends > ~28 deg: fisheye-curved edges matter
    polys, kids = [], []
    for mask, (ns, nc) in ((keep & ~fine, (1, 1)), (fine, _FINE)):
        idx = np.flatnonzero(mask)
        if idx.size == 0:
            continue
        ga = np.linspace(-1.0, 1.0, ns + 1)
        gb = np.linspace(-1.0, 1.0, nc + 1)
        g = (
            c[idx, None, None, :]
            + ga[None, :, None, None] * u[idx, None, None, :]
            + gb[None, None, :, None] * v[idx, None, None, :]
        )  # (n, ns+1, nc+1, 3)
        q = np.stack([g[:, :-1, :-1], g[:, 1:, :-1], g[:, 1:, 1:], g[:, :-1, 1:]], axis=3)
        polys.append(q.reshape(-1, 4, 3))
        kids.append(np.repeat(idx + 1, ns * nc))
    ids = np.zeros((h, w), dtype=np.int32)
    if not polys:
        return ids
    quad = np.concatenate(polys)
    kid = np.concatenate(kids)
    eps = 0.05
    front = quad[:, :, 2].min(axis=1) > eps
    depth = np.linalg.norm(quad.mean(axis=1), axis=1)
    uv = project(quad[front])  # (Q, 4, 2)
    lo, hi = uv.min(axis=1), uv.max(axis=1)
    vis = (hi[:, 0] >= 0) & (hi[:, 1] >= 0) & (lo[:, 0] < w) & (lo[:, 1] < h)
    fidx = np.flatnonzero(front)[vis]
    pts = np.rint(uv[vis] * 4.0).astype(np.int32)
    items = list(zip((-depth[fidx]).tolist(), kid[fidx].tolist(), pts, strict=True))
    lim = 16.0 * max(w, h)
    for qi in np.flatnonzero(~front & (quad[:, :, 2].max(axis=1) > eps)):
        clipped = clip_near(quad[qi], eps)
        if clipped is None:
            continue
        puv = np.clip(project(clipped), -lim, lim)
        items.append((-float(depth[qi]), int(kid[qi]), np.rint(puv * 4.0).astype(np.int32)))
    items.sort(key=lambda it: it[0])
    fill = cv2.fillConvexPoly
    for _, k, p in items:
        fill(ids, p, k, cv2.LINE_8, 2)
    return ids


def cylinders(
    scene: Scene,
    noise: np.ndarray,
    rub_bands: list[tuple[float, float]],
    o: np.ndarray,
    d: np.ndarray,
) -> np.ndarray:
    """Nearest hub/casing hit per (planar) ray, as (n, 3) float32 rows of distance
    (FAR = none), incidence cosine and display-encoded grey albedo (0..1)."""
    sc = scene
    n = d.shape[1]
    dx, dy, dz = d
    a = np.maximum(dy * dy + dz * dz, np.float32(1e-12))
    bq = o[1] * dy + o[2] * dz
    c0 = float(o[1] ** 2 + o[2] ** 2)
    out = np.zeros((n, 3), dtype=np.float32)
    t_best = np.full(n, FAR, dtype=np.float32)
    rc = sc.casing_radius_mm
    disc = bq * bq - a * np.float32(c0 - rc * rc)
    sq = np.sqrt(np.maximum(disc, 0.0))
    pz_axis = sc.T_engine_base[:3, 2].astype(np.float32)
    p0 = sc.T_engine_base[:3, 3].astype(np.float32)
    r2_port = np.float32(0.25 * sc.port.diameter_mm**2)
    for tc in ((-bq - sq) / a, (-bq + sq) / a):
        cand = (disc >= 0) & (tc > 1e-4) & (t_best >= FAR)
        # Inside the port hole: the ray leaves the engine there (planar test).
        rx = (o[0] - p0[0]) + tc * dx
        ry = (o[1] - p0[1]) + tc * dy
        rz = (o[2] - p0[2]) + tc * dz
        along = rx * pz_axis[0] + ry * pz_axis[1] + rz * pz_axis[2]
        hole = (rx * rx + ry * ry + rz * rz - along * along < r2_port) & (
            np.abs(along) < sc.port.diameter_mm
        )
        cand &= ~hole
        t_best[cand] = tc[cand]
    is_hub = np.zeros(n, dtype=bool)
    rh = sc.hub_radius_mm
    if rh > 0 and c0 > rh * rh:
        disc = bq * bq - a * np.float32(c0 - rh * rh)
        th = (-bq - np.sqrt(np.maximum(disc, 0.0))) / a
        x = o[0] + th * dx
        h0, h1 = sc.hub_extent_mm
        is_hub = (disc >= 0) & (th > 1e-4) & (x >= h0) & (x <= h1) & (th < t_best)
        t_best[is_hub] = th[is_hub]
    hit = t_best < FAR
    tt = np.where(hit, t_best, 0.0)
    px = o[0] + tt * dx
    py = o[1] + tt * dy
    pz = o[2] + tt * dz
    rho = np.maximum(np.hypot(py, pz), 1e-6)
    # Procedural metal: circumferential turning marks, darker rub bands over the rotors.
    nv, nu = noise.shape
    fu = px * np.float32(4.0)  # 0.25 mm per texel along the axis, linear in between
    iu0 = np.floor(fu)
    frac = fu - iu0
    iu = iu0.astype(np.int32) % nu
    iv = (np.arctan2(pz, py) * (nv / (2 * math.pi))).astype(np.int32) % nv
    row = iv * nu
    flat_noise = noise.ravel()
    base = np.take(flat_noise, row + iu) * (1.0 - frac)
    base += np.take(flat_noise, row + (iu + 1) % nu) * frac
    base *= np.where(is_hub, np.float32(0.45), np.float32(0.42))
    for lo, hi in rub_bands:
        base[(px > lo) & (px < hi) & ~is_hub] *= np.float32(0.8)
    base[~hit] = 0.0
    out[:, 0] = t_best
    out[:, 1] = np.abs(dy * py + dz * pz) / rho
    out[:, 2] = base
    return out


def check_pose(tip_pose: np.ndarray) -> np.ndarray:
    pose = np.asarray(tip_pose, dtype=np.float64)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise ValueError(f"tip_pose: expected a finite 4x4 matrix, got shape {pose.shape}")
    r = pose[:3, :3]
    err = float(np.abs(r.T @ r - np.eye(3)).max())
    if err > 1e-3 or np.linalg.det(r) < 0:
        raise ValueError(
            f"tip_pose: rotation part is not a proper rotation (|RᵀR - I| = {err:.2g})"
        )
    return pose


def clip_near(poly: np.ndarray, eps: float) -> np.ndarray | None:
    """Sutherland-Hodgman clip of a 3D polygon to z >= eps."""
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        ina, inb = a[2] >= eps, b[2] >= eps
        if ina:
            out.append(a)
        if ina != inb:
            s = (eps - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.array(out) if len(out) >= 3 else None
