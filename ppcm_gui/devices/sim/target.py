"""A calibration checkerboard seen through the simulated endoscope's true lens.

Rendered directly through the lens model the renderer uses (every pixel's ray from
``FisheyeCamera.unproject``, intersected with the board plane), supersampled for anti-aliased
edges, with the LED falloff toward the field edge, a slight optical blur and seeded sensor
noise. Simulator-only truth: the measurement tests calibrate from these images and compare
with ``EndoscopeRenderer.intrinsics()``.
"""

from __future__ import annotations

import cv2
import numpy as np

from ppcm_gui.measurement.camera_model import FisheyeCamera


class BoardRenderer:
    """Renders views of a ``cols`` x ``rows`` inner-corner checkerboard (corner (0, 0) at the
    board origin, x along cols, y along rows, z = 0; one square of white margin all round)."""

    def __init__(
        self,
        camera: FisheyeCamera,
        cols: int,
        rows: int,
        square_mm: float,
        *,
        supersample: int = 2,
        blur_sigma_px: float = 0.7,
        noise_sigma: float = 2.0,
    ) -> None:
        if not 1 <= supersample <= 4:
            raise ValueError(f"supersample = {supersample!r}: allowed [1, 4]")
        self.camera = camera
        self.cols, self.rows, self.square_mm = cols, rows, float(square_mm)
        self.supersample = supersample
        self.blur_sigma_px = float(blur_sigma_px)
        self.noise_sigma = float(noise_sigma)
        big = camera.scaled(camera.width * supersample, camera.height * supersample)
        u, v = np.meshgrid(np.arange(big.width, dtype=float), np.arange(big.height, dtype=float))
        self._rays = big.unproject(np.stack([u, v], -1)).reshape(-1, 3).T.copy()  # (3, n)
        self._falloff = (0.55 + 0.45 * self._rays[2]).astype(np.float32)

    def render(self, T_cam_board: np.ndarray, *, seed: int = 0) -> np.ndarray:
        """(h, w) uint8 grey image of the board at ``T_cam_board`` (board frame in camera)."""
        t = np.asarray(T_cam_board, dtype=float)
        r, p0 = t[:3, :3], t[:3, 3]
        n = r[:, 2]
        den = n @ self._rays
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (n @ p0) / den
        pts = self._rays * s  # camera frame
        local = r.T @ (pts - p0[:, None])  # board frame
        x, y = local[0], local[1]
        sq = self.square_mm
        ix, iy = np.floor(x / sq), np.floor(y / sq)
        on_board = (s > 0) & np.isfinite(s)
        checker = on_board & (ix >= -1) & (ix < self.cols) & (iy >= -1) & (iy < self.rows)
        margin = on_board & (ix >= -2) & (ix <= self.cols) & (iy >= -2) & (iy <= self.rows)
        val = np.full(x.shape, 35.0, dtype=np.float32)  # the dark engine behind the board
        val[margin] = 215.0
        dark = checker & ((ix + iy) % 2 == 0)
        val[dark] = 25.0
        val *= self._falloff
        big = val.reshape(self.camera.height * self.supersample, -1)
        img = cv2.resize(big, self.camera.size, interpolation=cv2.INTER_AREA)
        if self.blur_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), self.blur_sigma_px)
        if self.noise_sigma > 0:
            rng = np.random.default_rng(seed)
            img = img + rng.normal(0.0, self.noise_sigma, img.shape).astype(np.float32)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)

    def corners_truth(self, T_cam_board: np.ndarray) -> np.ndarray:
        """Exact pixel positions (N, 2) of the inner corners (OpenCV's row-major order)."""
        gx, gy = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        obj = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], 1) * self.square_mm
        t = np.asarray(T_cam_board, dtype=float)
        return self.camera.project(obj @ t[:3, :3].T + t[:3, 3])
