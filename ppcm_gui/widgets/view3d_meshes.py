"""Geometry for the 3-D view without GL: clearance colours, the disk mesh, frustum, frames.

Pure numpy, so the colours and shapes the view draws are testable without a display.
"""

from __future__ import annotations

import math

import numpy as np

#: RGBA of a point with ample clearance (cyan: distinct from blades, casing and section hues).
SAFE_RGBA = (0.30, 0.85, 0.95, 1.0)
WARN_RGBA = (0.95, 0.65, 0.15, 1.0)
DANGER_RGBA = (1.0, 0.18, 0.15, 1.0)
UNKNOWN_RGBA = (0.85, 0.85, 0.88, 1.0)  # no engine model: no clearance to colour by


def clearance_colours(gaps: np.ndarray | None, margin_mm: float, count: int) -> np.ndarray:
    """(count, 4) RGBA: red at contact (gap <= 0), orange at the margin, cyan from 3 margins.

    Linear in between, so the colour says how near the metal is, not only on which side of a
    threshold. ``gaps`` None (no engine model) gives a neutral grey.
    """
    if gaps is None:
        return np.tile(np.array(UNKNOWN_RGBA), (count, 1))
    g = np.asarray(gaps, dtype=float).reshape(-1)
    if g.size != count:
        raise ValueError(f"gaps: expected {count} values, got {g.size}")
    m = max(float(margin_mm), 1e-6)
    danger, warn, safe = (np.array(c) for c in (DANGER_RGBA, WARN_RGBA, SAFE_RGBA))
    a = np.clip(g / m, 0.0, 1.0)[:, None]  # 0 at contact .. 1 at the margin
    b = np.clip((g - m) / (2.0 * m), 0.0, 1.0)[:, None]  # 0 at the margin .. 1 at 3 margins
    out = np.where(g[:, None] <= m, danger + a * (warn - danger), warn + b * (safe - warn))
    out[g <= 0.0] = danger
    return out


class DiskTemplate:
    """A guide disk as a closed cylinder (radius, height) of ``sides`` facets, local frame.

    :meth:`place` puts one copy at every disk frame with one einsum; the faces never change,
    so the view only re-uploads vertices.
    """

    def __init__(self, radius_mm: float, height_mm: float, sides: int = 14) -> None:
        a = np.linspace(0.0, 2.0 * math.pi, sides, endpoint=False)
        ring = np.stack([radius_mm * np.cos(a), radius_mm * np.sin(a), np.zeros(sides)], 1)
        lo, hi = ring.copy(), ring.copy()
        lo[:, 2], hi[:, 2] = -0.5 * height_mm, 0.5 * height_mm
        centres = np.array([[0.0, 0.0, -0.5 * height_mm], [0.0, 0.0, 0.5 * height_mm]])
        self.local = np.concatenate([lo, hi, centres])  # (2 sides + 2, 3)
        radial = ring / max(radius_mm, 1e-9)
        self.normals = np.concatenate([radial, radial, [[0, 0, -1.0], [0, 0, 1.0]]])
        i = np.arange(sides)
        j = (i + 1) % sides
        c0, c1 = 2 * sides, 2 * sides + 1
        self.faces = np.concatenate(
            [
                np.stack([i, j, sides + j], 1),
                np.stack([i, sides + j, sides + i], 1),
                np.stack([np.full(sides, c0), j, i], 1),
                np.stack([np.full(sides, c1), sides + i, sides + j], 1),
            ]
        ).astype(np.int32)
        self.n_vertices = len(self.local)

    def faces_for(self, count: int) -> np.ndarray:
        return (self.faces[None] + self.n_vertices * np.arange(count)[:, None, None]).reshape(-1, 3)

    def place(self, frames: np.ndarray) -> np.ndarray:
        """(count * n_vertices, 3) vertices of disks at ``frames`` (count, 4, 4)."""
        rot, pos = frames[:, :3, :3], frames[:, :3, 3]
        return (np.einsum("kij,vj->kvi", rot, self.local) + pos[:, None, :]).reshape(-1, 3)

    def shade(self, frames: np.ndarray, rgba: np.ndarray, light: np.ndarray) -> np.ndarray:
        """Per-vertex colours (count * n_vertices, 4): ``rgba`` per disk, two-sided Lambert.

        Lit here rather than by a GL shader so the hue (the clearance colour) is kept exactly
        and the disks stay bright from every side.
        """
        n = np.einsum("kij,vj->kvi", frames[:, :3, :3], self.normals)
        lum = 0.6 + 0.4 * np.abs(n @ (light / np.linalg.norm(light)))  # (count, V)
        out = np.repeat(rgba[:, None, :], self.n_vertices, axis=1).copy()
        out[..., :3] *= lum[..., None]
        return out.reshape(-1, 4)


def frustum_lines(tip_pose: np.ndarray, fov_deg: float, depth_mm: float) -> np.ndarray:
    """(16, 3) segment end points: apex to 4 corners and the far rectangle (4:3 image).

    The lens is a fisheye with a diagonal ``fov_deg``; the drawn pyramid has the same diagonal
    half-angle (capped below 80 deg so it stays a pyramid).
    """
    half = math.radians(min(0.5 * fov_deg, 80.0))
    diag = math.tan(half) * depth_mm
    hx, hy = 0.8 * diag, 0.6 * diag
    rot, o = tip_pose[:3, :3], tip_pose[:3, 3]
    corners = [o + rot @ np.array([sx * hx, sy * hy, depth_mm]) for sx, sy in _CORNERS]
    seg = []
    for k in range(4):
        seg += [o, corners[k], corners[k], corners[(k + 1) % 4]]
    return np.array(seg)


_CORNERS = ((-1, -1), (1, -1), (1, 1), (-1, 1))


def frame_lines(tip_pose: np.ndarray, length_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Tip frame as 3 segments (6, 3) and their colours (6, 4): x red, y green, z yellow."""
    o, rot = tip_pose[:3, 3], tip_pose[:3, :3]
    pts = np.array([o, o + rot[:, 0] * length_mm, o, o + rot[:, 1] * length_mm, o])
    pts = np.vstack([pts, o + rot[:, 2] * length_mm])
    colours = np.array(
        [[1, 0.3, 0.3, 1]] * 2 + [[0.3, 1, 0.3, 1]] * 2 + [[0.95, 0.8, 0.3, 1]] * 2, dtype=float
    )
    return pts, colours
