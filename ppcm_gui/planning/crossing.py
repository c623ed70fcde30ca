"""Goal candidates for a view behind a row: planar shapes whose distal passes the gap centre.

A random search almost never threads a blade gap (a few tenths of a millimetre to spare off the
gap's mid-plane), so the planner builds candidates instead, backward from the gap. All sections
bend in one plane, the one through the port axis and the gap centre: when the port axis lies in
(or near) the gap's mid-plane, a distal curving in that plane keeps its half gap to both blades,
and the shape is one planar curve: proximal straight along the port axis, middle arc, distal arc.

For a distal (signed curvature, length) and where its point ``ell`` back from the tip should sit
(the gap centre, moved along the radial) with which heading (the channel, turned in the plane),
the distal's base pose follows; the middle must end there: its turn fixes its curvature for each
length, its lateral reach picks the length (a root on a grid), the proximal's
length is what is left along the port axis (vectorised over all candidates, secant-polished on
the closed form). Candidates outside the limits are dropped; the
clearance check and the view test judge the rest (planner.py).
"""

from __future__ import annotations

import itertools
import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from ppcm_gui.control.kinematics import ManipulatorModel
    from ppcm_gui.planning.views import Crossing

HEADING_TURNS_DEG = tuple(range(-16, 17, 4))  # the crossing heading turned in the plane (deg)
RADIAL_SHIFTS_MM = (0.0, -2.0)  # the crossing point moved toward the hub
TIP_BEYOND_MM = (12.0,)  # distal arc length from the gap centre to the tip
DISTAL_CURVATURES = 13  # signed, over [-k, k] of half the usable curvature
DISTAL_LENGTHS = 8
MIDDLE_LENGTHS = 24


def _planar(model: ManipulatorModel, section: int, kappa: float, s: float) -> np.ndarray:
    """(n, 2) backbone of one section in its own bending plane (lateral, along), signed kappa."""
    c = np.column_stack([np.zeros(3), np.zeros(3), np.asarray(model.s_min, dtype=float)])
    c[section] = [abs(kappa), 0.0 if kappa >= 0 else math.pi, s]
    n = max(8, math.ceil(s / 1.0) + 1)
    pts = np.asarray(model.backbone_points(c, n))[section]
    frames = model.section_frames(c)
    base = frames[section]
    local = (pts - base[:3, 3]) @ base[:3, :3]
    return np.column_stack([local[:, 0], local[:, 2]])


def section_tip_planar(
    n: int, h: float, nh: float, kappa: np.ndarray, s: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(lateral, along) of a section's tip disk from its base, signed curvature, vectorised.

    n segments of disk height h: the disk centres lie on a circle, each segment a chord
    ``h cos(b/2) + a sinc(b/2)`` at its mid-angle (a = (s - n h) / n, b = kappa a): the closed
    form of ``ManipulatorModel`` (docs/kinematics.md), checked against it in the tests."""
    a = (s - nh) / n
    beta = kappa * a
    theta = n * beta
    c_seg = h * np.cos(0.5 * beta) + a * np.sinc(0.5 * beta / math.pi)
    rho = n * c_seg * np.sinc(0.5 * theta / math.pi) / np.sinc(0.5 * beta / math.pi)
    return rho * np.sin(0.5 * theta), rho * np.cos(0.5 * theta)


def _rot(a: float) -> np.ndarray:
    """2-D rotation by ``a`` from +along toward +lateral, acting on (lateral, along)."""
    return np.array([[math.cos(a), math.sin(a)], [-math.sin(a), math.cos(a)]])


def crossing_candidates(
    model: ManipulatorModel,
    cr: Crossing,
    *,
    kmax: np.ndarray,
    bmax: np.ndarray,
    bore_mm: float,
) -> np.ndarray:
    """(N, 3, 3) planar configurations whose distal passes the crossing (module docstring)."""
    s_min = np.asarray(model.s_min, dtype=float)
    s_max = np.asarray(model.s_max, dtype=float)
    nh = np.array([sec.disk_length for sec in model.sections])
    # The distal's shapes, once for every crossing point.
    k2s = np.linspace(-1.0, 1.0, DISTAL_CURVATURES) * 0.5 * kmax[2]
    s2s = np.linspace(s_min[2], min(s_max[2], s_min[2] + 60.0), DISTAL_LENGTHS)
    shapes = {}
    for k2, s2 in itertools.product(k2s, s2s):
        if abs(k2) * (s2 - nh[2]) > bmax[2]:
            continue
        shapes[(k2, s2)] = _planar(model, 2, float(k2), float(s2))
    qs, betas, phis, dist = [], [], [], []
    for dr in RADIAL_SHIFTS_MM:
        g = cr.point + dr * cr.radial
        lateral = math.hypot(g[0], g[1])
        if lateral < 1e-6:
            continue
        phi = math.atan2(g[1], g[0])
        u = np.array([math.cos(phi), math.sin(phi), 0.0])
        g2 = np.array([lateral, g[2]])
        d2 = np.array([cr.direction @ u, cr.direction[2]])
        if np.linalg.norm(d2) < 0.5:  # the channel is far out of this plane
            continue
        head0 = math.atan2(d2[0], d2[1])
        for turn, ell, ((k2, s2), pts) in itertools.product(
            HEADING_TURNS_DEG, TIP_BEYOND_MM, shapes.items()
        ):
            j = round((s2 - ell) / s2 * (len(pts) - 1))
            j = min(max(j, 1), len(pts) - 2)
            t = pts[j + 1] - pts[j - 1]
            beta = head0 + math.radians(turn) - math.atan2(t[0], t[1])
            qs.append(g2 - _rot(beta) @ pts[j])  # the distal's base, heading beta
            betas.append(beta)
            phis.append(phi)
            dist.append((k2, s2))
    if not qs:
        return np.zeros((0, 3, 3))
    k1, s1, s0, ok = _middles(model, np.array(qs), np.array(betas), kmax[1], bmax[1])
    ok &= (s0 >= s_min[0]) & (s0 <= s_max[0]) & (s0 >= bore_mm - 4.0)
    out = np.zeros((int(ok.sum()), 3, 3))
    phi_a = np.array(phis)[ok]
    d = np.array(dist)[ok]
    out[:, 0, 2] = s0[ok]
    out[:, 1, 0] = np.abs(k1[ok])
    out[:, 1, 1] = np.where(k1[ok] >= 0, phi_a, phi_a + math.pi)
    out[:, 1, 2] = s1[ok]
    out[:, 2, 0] = np.abs(d[:, 0])
    out[:, 2, 1] = np.where(d[:, 0] >= 0, phi_a, phi_a + math.pi)
    out[:, 2, 2] = d[:, 1]
    return out


def _middles(
    model: ManipulatorModel, q: np.ndarray, beta: np.ndarray, kmax: float, bmax: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Middles ending at ``q`` (N, 2) heading ``beta`` (N,) from a straight proximal along the
    port axis: (signed kappa, length, proximal length, found) each (N,). The turn fixes the
    curvature for each length; the lateral reach grows with the length: its root on a grid,
    refined by two secant steps on the closed form."""
    sec = model.sections[1]
    nh = sec.disk_length
    s_lo, s_hi = float(model.s_min[1]), float(model.s_max[1])
    big = np.abs(beta) > 1e-9
    lo = np.maximum(s_lo, nh + np.abs(beta) / kmax)
    ok = big & (np.abs(beta) <= bmax) & (lo < s_hi)
    frac = np.linspace(0.0, 1.0, MIDDLE_LENGTHS)
    grid = lo[:, None] + (s_hi - lo)[:, None] * frac[None, :]  # (N, G)
    safe_b = np.where(big, beta, 1e-9)[:, None]
    lat, _ = section_tip_planar(sec.n, sec.h, nh, safe_b / (grid - nh), grid)
    err = lat - q[:, :1]
    change = np.sign(err[:, :-1]) != np.sign(err[:, 1:])
    ok &= change.any(axis=1)
    i = np.argmax(change, axis=1)
    rows = np.arange(len(q))
    e0, e1 = err[rows, i], err[rows, i + 1]
    g0, g1 = grid[rows, i], grid[rows, i + 1]
    s = g0 - e0 * (g1 - g0) / np.where(e1 != e0, e1 - e0, 1.0)
    b = safe_b[:, 0]
    for _ in range(2):  # secant polish on the exact closed form
        a, _ = section_tip_planar(sec.n, sec.h, nh, b / (s - nh), s)
        a2, _ = section_tip_planar(sec.n, sec.h, nh, b / (s + 0.05 - nh), s + 0.05)
        slope = (a2 - a) / 0.05
        step = np.where(np.abs(slope) > 1e-9, (a - q[:, 0]) / np.where(slope == 0, 1.0, slope), 0.0)
        s = np.clip(s - step, lo, s_hi)
    k = b / (s - nh)
    _, w = section_tip_planar(sec.n, sec.h, nh, k, s)
    return k, s, q[:, 1] - w, ok
