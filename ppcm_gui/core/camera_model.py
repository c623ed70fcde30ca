"""The endoscope's lens model: OpenCV's fisheye (Kannala-Brandt, equidistant base) camera.

One model for everything that maps camera-frame rays to pixels: the simulator renders with it,
calibration estimates it, stereo measurement triangulates with it. The convention is exactly
``cv2.fisheye``: for a camera-frame point ``(x, y, z)``, ``θ`` its angle off the optical axis,

    θd = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸),   (u, v) = (fx θd x/ρ + cx, fy θd y/ρ + cy)

with ``ρ = hypot(x, y)``. Pixel coordinates are OpenCV's: the centre of pixel (0, 0) is at
(0, 0). ``θ`` comes from ``atan2(ρ, z)`` so points beyond 90 deg still map continuously (the
renderer projects polygon corners outside the field); inside the field it equals OpenCV's
``atan(ρ / z)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: Borescope-like distortion of the simulated lens: a fisheye slightly compressed toward the
#: edge of its 120 deg diagonal field (θd(60 deg) is ~3 % below the equidistant θ) [assumption,
#: in the range published calibrations of small wide-angle endoscopes report].
BORESCOPE_D = (-0.042, 0.0065, -0.0012, 0.0002)


@dataclass(frozen=True)
class FisheyeCamera:
    """Intrinsics ``K`` (3x3, no skew), distortion ``D`` = (k1..k4) and image size (w, h)."""

    K: np.ndarray
    D: np.ndarray
    width: int
    height: int

    def __post_init__(self) -> None:
        k = np.array(self.K, dtype=np.float64).reshape(3, 3)
        d = np.array(self.D, dtype=np.float64).reshape(4)
        if not (np.all(np.isfinite(k)) and np.all(np.isfinite(d))):
            raise ValueError("FisheyeCamera: K and D must be finite")
        if not (k[0, 0] > 0 and k[1, 1] > 0):
            raise ValueError(f"FisheyeCamera: fx, fy = {k[0, 0]}, {k[1, 1]}: must be > 0")
        if not (isinstance(self.width, int) and isinstance(self.height, int)):
            raise ValueError("FisheyeCamera: width and height must be integers")
        if not (1 <= self.width <= 16384 and 1 <= self.height <= 16384):
            raise ValueError(f"size {self.width}x{self.height}: allowed 1..16384 each")
        k.setflags(write=False)
        d.setflags(write=False)
        object.__setattr__(self, "K", k)
        object.__setattr__(self, "D", d)

    # ------------------------------------------------------------------ construction

    @classmethod
    def borescope(
        cls,
        width: int,
        height: int,
        fov_deg: float = 120.0,
        D: tuple[float, float, float, float] = BORESCOPE_D,
        principal_offset: tuple[float, float] = (0.004, -0.003),
        aspect: float = 1.0,
    ) -> FisheyeCamera:
        """A lens whose **diagonal** field is ``fov_deg``: the image corners (from the nominal
        centre) are ``fov_deg / 2`` off axis. ``principal_offset``: the principal point's offset
        from the image centre as fractions of (w, h) (a real lens is never centred)."""
        theta = math.radians(0.5 * fov_deg)
        probe = cls(np.eye(3), np.asarray(D, dtype=float), width, height)
        f = 0.5 * math.hypot(width, height) / float(probe.distort(np.array([theta]))[0])
        cx = 0.5 * (width - 1) + principal_offset[0] * width
        cy = 0.5 * (height - 1) + principal_offset[1] * height
        k = np.array([[f, 0.0, cx], [0.0, f * aspect, cy], [0.0, 0.0, 1.0]])
        return cls(k, np.asarray(D, dtype=float), width, height)

    def scaled(self, width: int, height: int) -> FisheyeCamera:
        """The same lens sampled on a resized (w, h) image (``cv2.resize`` pixel convention:
        pixel centres map as ``x' = (x + 0.5) s - 0.5``)."""
        sx, sy = width / self.width, height / self.height
        k = self.K.copy()
        k[0, 0] *= sx
        k[1, 1] *= sy
        k[0, 2] = (k[0, 2] + 0.5) * sx - 0.5
        k[1, 2] = (k[1, 2] + 0.5) * sy - 0.5
        return FisheyeCamera(k, self.D.copy(), width, height)

    # ------------------------------------------------------------------ model

    @property
    def size(self) -> tuple[int, int]:
        return self.width, self.height

    @property
    def focal_px(self) -> float:
        """Mean focal length (px per radian of θd)."""
        return 0.5 * float(self.K[0, 0] + self.K[1, 1])

    def distort(self, theta: np.ndarray) -> np.ndarray:
        """θd(θ) of the Kannala-Brandt polynomial."""
        t2 = theta * theta
        k1, k2, k3, k4 = self.D
        out: np.ndarray = theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
        return out

    def distort_derivative(self, theta: np.ndarray) -> np.ndarray:
        """dθd/dθ."""
        t2 = theta * theta
        k1, k2, k3, k4 = self.D
        out: np.ndarray = 1.0 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
        return out

    def undistort_theta(self, theta_d: np.ndarray, iterations: int = 12) -> np.ndarray:
        """θ from θd by Newton's method (the polynomial is monotonic over the field)."""
        theta = np.array(theta_d, dtype=np.float64, copy=True)
        for _ in range(iterations):
            step = (self.distort(theta) - theta_d) / self.distort_derivative(theta)
            theta -= step
            if step.size == 0 or float(np.abs(step).max()) < 1e-13:
                break
        return theta

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Pixel coordinates (..., 2) of camera-frame points (..., 3)."""
        p = np.asarray(points_cam, dtype=np.float64)
        rho = np.hypot(p[..., 0], p[..., 1])
        theta_d = self.distort(np.arctan2(rho, p[..., 2]))
        with np.errstate(invalid="ignore", divide="ignore"):
            # On the axis θd/ρ -> 1/z (the limit of atan2(ρ, z)/ρ).
            s = np.where(rho > 1e-12, theta_d / np.maximum(rho, 1e-300), 1.0 / p[..., 2])
        k = self.K
        return np.stack([k[0, 0] * p[..., 0] * s + k[0, 2], k[1, 1] * p[..., 1] * s + k[1, 2]], -1)

    def unproject(self, uv: np.ndarray) -> np.ndarray:
        """Unit camera-frame rays (..., 3) through pixel coordinates (..., 2)."""
        q = np.asarray(uv, dtype=np.float64)
        k = self.K
        xd = (q[..., 0] - k[0, 2]) / k[0, 0]
        yd = (q[..., 1] - k[1, 2]) / k[1, 1]
        theta_d = np.hypot(xd, yd)
        theta = self.undistort_theta(theta_d)
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.where(theta_d > 1e-12, np.sin(theta) / np.maximum(theta_d, 1e-300), 1.0)
        return np.stack([xd * s, yd * s, np.cos(theta)], axis=-1)

    def project_jacobian(self, points_cam: np.ndarray, eps: float = 1e-6) -> np.ndarray:
        """d(u, v)/d(x, y, z) (N, 2, 3) by central differences (scaled to each point)."""
        p = np.atleast_2d(np.asarray(points_cam, dtype=np.float64))
        h = eps * np.maximum(np.linalg.norm(p, axis=1), 1.0)
        out = np.empty((len(p), 2, 3))
        for j in range(3):
            dp = np.zeros_like(p)
            dp[:, j] = h
            out[:, :, j] = (self.project(p + dp) - self.project(p - dp)) / (2 * h[:, None])
        return out

    def field_angle_max(self) -> float:
        """θ (rad) of the image corner farthest from the principal point."""
        w, h = self.width, self.height
        corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]])
        rays = self.unproject(corners)
        return float(np.arccos(np.clip(rays[:, 2], -1.0, 1.0)).max())

    # ------------------------------------------------------------------ (de)serialise

    def to_dict(self) -> dict[str, Any]:
        return {
            "K": self.K.tolist(),
            "D": self.D.tolist(),
            "width": self.width,
            "height": self.height,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FisheyeCamera:
        return cls(
            np.asarray(data["K"], dtype=float),
            np.asarray(data["D"], dtype=float),
            int(data["width"]),
            int(data["height"]),
        )


@dataclass(frozen=True)
class MountedCamera:
    """A lens and where it sits: ``T_tip_camera`` is the camera frame in the tip frame (4x4),
    so a camera pose is ``T_base_tip @ T_tip_camera``."""

    camera: FisheyeCamera
    T_tip_camera: np.ndarray = field(default_factory=lambda: np.eye(4))

    def __post_init__(self) -> None:
        t = np.array(self.T_tip_camera, dtype=np.float64).reshape(4, 4)
        t.setflags(write=False)
        object.__setattr__(self, "T_tip_camera", t)

    @property
    def K(self) -> np.ndarray:
        return self.camera.K

    @property
    def D(self) -> np.ndarray:
        return self.camera.D

    @property
    def size(self) -> tuple[int, int]:
        return self.camera.size

    def camera_pose(self, tip_pose: np.ndarray) -> np.ndarray:
        out: np.ndarray = np.asarray(tip_pose, dtype=float) @ self.T_tip_camera
        return out


def pose_inverse(t: np.ndarray) -> np.ndarray:
    """Inverse of a 4x4 rigid transform."""
    out = np.eye(4)
    r = t[:3, :3]
    out[:3, :3] = r.T
    out[:3, 3] = -r.T @ t[:3, 3]
    return out


def rotation_vector_matrix(rv: np.ndarray) -> np.ndarray:
    """Rodrigues rotation matrix of a rotation vector (rad), without OpenCV."""
    rv = np.asarray(rv, dtype=float)
    a = float(np.linalg.norm(rv))
    if a < 1e-12:
        kx = np.array([[0, -rv[2], rv[1]], [rv[2], 0, -rv[0]], [-rv[1], rv[0], 0]])
        small: np.ndarray = np.eye(3) + kx
        return small
    k = rv / a
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    out: np.ndarray = np.eye(3) + math.sin(a) * kx + (1 - math.cos(a)) * (kx @ kx)
    return out
