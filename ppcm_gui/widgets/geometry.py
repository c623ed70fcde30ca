"""View geometry without Qt: horizon in the endoscope image, bending angles.

Conventions (the simulated endoscope's, OpenCV's): the tip frame's Z is the viewing direction,
its X points to the image's right and its Y to the image's bottom. Gravity acts along -Y of the
port frame unless configured, so "up" is +Y of the port frame.
"""

from __future__ import annotations

import math

import numpy as np

DEFAULT_UP = (0.0, 1.0, 0.0)
# Below this in-image component of "up" (sine of the angle between up and the view axis) the
# horizon is undefined: the camera looks straight up or down.
HORIZON_MIN_PROJECTION = math.sin(math.radians(5.0))


def up_in_image(tip_pose: np.ndarray, up: tuple[float, float, float] = DEFAULT_UP) -> float | None:
    """Angle (rad, counter-clockwise from the image's right) of world "up" seen in the image.

    None when the view axis is within 5 deg of vertical: no honest horizon exists there.
    """
    pose = np.asarray(tip_pose, dtype=float)
    if pose.shape != (4, 4):
        raise ValueError(f"tip pose shape {pose.shape}: expected (4, 4)")
    u = np.asarray(up, dtype=float)
    norm = float(np.linalg.norm(u))
    if not math.isfinite(norm) or norm == 0.0:
        raise ValueError(f"up vector {tuple(up)}: must be finite and non-zero")
    local = pose[:3, :3].T @ (u / norm)  # up in tip coordinates
    if math.hypot(local[0], local[1]) < HORIZON_MIN_PROJECTION:
        return None
    return math.atan2(-local[1], local[0])  # image y points down


def displayed_angle(image_angle: float, rotation_cw_deg: int) -> float:
    """An image direction after the view turns the picture clockwise by ``rotation_cw_deg``."""
    return image_angle - math.radians(rotation_cw_deg)


def bend_angles_deg(
    configuration: np.ndarray, disk_lengths_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
) -> np.ndarray:
    """Bending angle of each section, kappa (s - n h), in degrees: the disks (n h) stay straight,
    only the arcs between them bend (``ManipulatorModel.bend_angles``, signed)."""
    c = np.asarray(configuration, dtype=float)
    return np.degrees(c[:, 0] * (c[:, 2] - np.asarray(disk_lengths_mm, dtype=float)))


def tip_bend_deg(tip_pose: np.ndarray) -> float:
    """Angle between the tip's view axis and the port axis (Z of the base frame), degrees."""
    z = np.asarray(tip_pose, dtype=float)[:3, 2]
    return math.degrees(math.acos(max(-1.0, min(1.0, float(z[2]) / float(np.linalg.norm(z))))))
