"""Hand-eye check: where the camera sits on the tip, from target views at several robot poses.

The robot's kinematics gives the tip pose ``T_base_tip`` of every view, the calibrated lens and
the board's corners give ``T_cam_board``; with the board fixed, ``cv2.calibrateHandEye`` solves
``T_tip_camera`` (AX = XB). The board's pose in the base, reconstructed from every view with the
result, must agree between views: its spread is the check reported with the result.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ppcm_gui.core.camera_model import pose_inverse

MIN_POSES = 3


@dataclass(frozen=True)
class HandEyeResult:
    T_tip_camera: np.ndarray
    spread_mm: float  # RMS spread of the board origin in the base frame over the views
    spread_deg: float  # RMS spread of the board orientation
    poses: int


def _rot_deg(r: np.ndarray) -> float:
    return math.degrees(math.acos(float(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0))))


def hand_eye(
    tip_poses: list[np.ndarray],
    board_in_camera: list[np.ndarray],
    method: int = cv2.CALIB_HAND_EYE_PARK,
) -> HandEyeResult:
    """``T_tip_camera`` from matched (``T_base_tip``, ``T_cam_board``) pairs of a fixed board."""
    if len(tip_poses) != len(board_in_camera):
        raise ValueError(f"{len(tip_poses)} tip poses but {len(board_in_camera)} board poses")
    if len(tip_poses) < MIN_POSES:
        raise ValueError(f"{len(tip_poses)} poses: need at least {MIN_POSES} (with rotation)")
    rots = [np.asarray(p, dtype=float)[:3, :3] for p in tip_poses]
    spread = max(_rot_deg(rots[0].T @ r) for r in rots[1:])
    if spread < 5.0:
        raise ValueError(f"tip poses turn by only {spread:.1f} deg: need >= 5 deg between some")
    r_c, t_c = cv2.calibrateHandEye(
        rots,
        [np.asarray(p, dtype=float)[:3, 3] for p in tip_poses],
        [np.asarray(b, dtype=float)[:3, :3] for b in board_in_camera],
        [np.asarray(b, dtype=float)[:3, 3] for b in board_in_camera],
        method=method,
    )
    x = np.eye(4)
    x[:3, :3], x[:3, 3] = r_c, np.ravel(t_c)
    boards = [
        np.asarray(p) @ x @ np.asarray(b) for p, b in zip(tip_poses, board_in_camera, strict=True)
    ]
    mean_t = np.mean([b[:3, 3] for b in boards], axis=0)
    s_mm = math.sqrt(float(np.mean([np.sum((b[:3, 3] - mean_t) ** 2) for b in boards])))
    s_deg = math.sqrt(
        float(np.mean([_rot_deg(boards[0][:3, :3].T @ b[:3, :3]) ** 2 for b in boards]))
    )
    return HandEyeResult(x, s_mm, s_deg, len(tip_poses))


def transform_error(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(translation mm, rotation deg) between two rigid transforms."""
    d = pose_inverse(a) @ b
    return float(np.linalg.norm(d[:3, 3])), _rot_deg(d[:3, :3])
