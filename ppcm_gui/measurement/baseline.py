"""Which way to move the tip for the second view: sideways, with clearance, across the texture.

The baseline is a pure translation of the tip (the camera turns with it, so a translation
keeps the feature in view), perpendicular to the optical axis: depth precision grows with the
baseline component across the viewing ray. Candidates every 45 deg in the image plane are
checked against the engine's clearance along the whole move (the console passes the engine
model's clearance query: ``clearance(points (N, 3) base frame, radius_mm) -> gap mm``) and
scored by how much image texture lies along the direction the feature will move in the image
(the epipolar search is one-dimensional along it: chordwise machining streaks seen end-on
give no match).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

ClearanceFn = Callable[[np.ndarray, float], float]
DEFAULT_RATIO = 0.12  # baseline / distance: ~7 deg of triangulation angle
MIN_BASELINE_MM = 1.0
MAX_BASELINE_MM = 5.0


@dataclass(frozen=True)
class BaselinePlan:
    move_base: np.ndarray  # (3,) tip translation in the base frame (mm)
    clearance_mm: float  # smallest gap along the move
    texture: float  # gradient energy along the image motion (arbitrary units)
    rejected: tuple[str, ...]  # why other directions were not taken


def baseline_length(distance_mm: float, ratio: float = DEFAULT_RATIO) -> float:
    return float(np.clip(ratio * distance_mm, MIN_BASELINE_MM, MAX_BASELINE_MM))


def plan_baseline(
    camera_pose: np.ndarray,
    clearance: ClearanceFn,
    *,
    length_mm: float,
    radius_mm: float,
    margin_mm: float = 0.5,
    image: np.ndarray | None = None,
    marks: np.ndarray | None = None,
    across: np.ndarray | None = None,
) -> BaselinePlan:
    """The sideways move of ``length_mm`` with the most texture among those keeping
    ``margin_mm`` clearance for a tip of ``radius_mm``; ValueError if none is safe.

    ``across`` (a previous move, base frame): the move for a third view, about perpendicular
    to it in the image plane (multi-baseline stereo: a rival along one epipolar curve falls
    off the other). Directions within 25 deg of it (either sense) are not taken; the texture
    score is weighted by sin^2 of the angle to it, so the perpendicular wins unless blocked."""
    if not (math.isfinite(length_mm) and 0 < length_mm <= 20):
        raise ValueError(f"length_mm = {length_mm!r}: allowed (0, 20]")
    pose = np.asarray(camera_pose, dtype=float)
    r, eye = pose[:3, :3], pose[:3, 3]
    gx = gy = None
    if image is not None and marks is not None:
        g = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        g = g.astype(np.float32)
        gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)
        gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    best: BaselinePlan | None = None
    rejected = []
    steps = np.linspace(0.0, 1.0, 9)[:, None]
    prev = None
    if across is not None:
        prev = r.T @ np.asarray(across, float)
        prev[2] = 0.0
        if np.linalg.norm(prev) < 1e-9:
            raise ValueError("across: the previous move has no component in the image plane")
        prev /= np.linalg.norm(prev)
    for k in range(8):
        a = k * math.pi / 4
        d_cam = np.array([math.cos(a), math.sin(a), 0.0])
        move = length_mm * (r @ d_cam)
        sin2 = 1.0 if prev is None else 1.0 - float(d_cam @ prev) ** 2
        if sin2 < math.sin(math.radians(25.0)) ** 2:
            rejected.append(f"{math.degrees(a):.0f} deg: along the previous baseline")
            continue
        gap = float(clearance(eye + steps * move, radius_mm))
        if gap < margin_mm:
            rejected.append(f"{math.degrees(a):.0f} deg: clearance {gap:.2f} mm")
            continue
        tex = 1.0
        if gx is not None and gy is not None and marks is not None:
            # The camera moves +d, so the feature moves -d in the image (direction only).
            tex = 0.0
            for u, v in np.atleast_2d(marks):
                iu, iv = int(np.rint(u)), int(np.rint(v))
                sl = (slice(max(iv - 10, 0), iv + 11), slice(max(iu - 10, 0), iu + 11))
                proj = d_cam[0] * gx[sl] + d_cam[1] * gy[sl]
                tex += float(np.mean(proj * proj))
        tex *= sin2
        if best is None or tex > best.texture * 1.05:  # prefer earlier (x) on near-ties
            best = BaselinePlan(move, gap, tex, ())
    if best is None:
        raise ValueError("no sideways move keeps clearance: " + "; ".join(rejected))
    return BaselinePlan(best.move_base, best.clearance_mm, best.texture, tuple(rejected))
