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

from ppcm_gui.core.camera_model import FisheyeCamera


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
        self._big = camera.scaled(camera.width * supersample, camera.height * supersample)
        # LED falloff toward the field edge, from the normal-size lens (smooth).
        u, v = np.meshgrid(np.arange(camera.width, dtype=float), np.arange(camera.height))
        cos_t = camera.unproject(np.stack([u, v], -1))[..., 2].astype(np.float32)
        self._falloff = 0.55 + 0.45 * cos_t

    def _bbox(self, t: np.ndarray) -> tuple[int, int, int, int] | None:
        """Supersampled-pixel box holding the board and its margin (edges sampled densely:
        fisheye-curved straight edges bulge outward)."""
        sq = self.square_mm
        x0, x1, y0, y1 = -2 * sq, (self.cols + 1) * sq, -2 * sq, (self.rows + 1) * sq
        s = np.linspace(0.0, 1.0, 41)
        edge = np.concatenate(
            [
                np.stack([x0 + (x1 - x0) * s, np.full_like(s, y0)], 1),
                np.stack([x0 + (x1 - x0) * s, np.full_like(s, y1)], 1),
                np.stack([np.full_like(s, x0), y0 + (y1 - y0) * s], 1),
                np.stack([np.full_like(s, x1), y0 + (y1 - y0) * s], 1),
            ]
        )
        pts = np.concatenate([edge, np.zeros((len(edge), 1))], 1) @ t[:3, :3].T + t[:3, 3]
        if np.any(pts[:, 2] <= 0.5):
            return None  # near or behind the lens: no bounding box, render everything
        uv = self._big.project(pts)
        bw, bh = self._big.size
        lo = np.floor(uv.min(0)).astype(int) - 4
        hi = np.ceil(uv.max(0)).astype(int) + 5
        return max(lo[0], 0), max(lo[1], 0), min(hi[0], bw), min(hi[1], bh)

    def render(self, T_cam_board: np.ndarray, *, seed: int = 0) -> np.ndarray:
        """(h, w) uint8 grey image of the board at ``T_cam_board`` (board frame in camera)."""
        t = np.asarray(T_cam_board, dtype=float)
        bw, bh = self._big.size
        big = np.full((bh, bw), 35.0, dtype=np.float32)  # the dark engine behind the board
        box = self._bbox(t) or (0, 0, bw, bh)
        if box[2] > box[0] and box[3] > box[1]:
            x0, y0, x1, y1 = box
            u, v = np.meshgrid(np.arange(x0, x1, dtype=float), np.arange(y0, y1, dtype=float))
            rays = self._big.unproject(np.stack([u, v], -1)).reshape(-1, 3)
            big[y0:y1, x0:x1] = self._board(t, rays).reshape(y1 - y0, x1 - x0)
        img: np.ndarray = (
            cv2.resize(big, self.camera.size, interpolation=cv2.INTER_AREA) * self._falloff
        )
        if self.blur_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), self.blur_sigma_px)
        if self.noise_sigma > 0:
            rng = np.random.default_rng(seed)
            img = img + rng.normal(0.0, self.noise_sigma, img.shape).astype(np.float32)
        grey: np.ndarray = np.clip(np.rint(img), 0, 255).astype(np.uint8)
        return grey

    def _board(self, t: np.ndarray, rays: np.ndarray) -> np.ndarray:
        r, p0 = t[:3, :3], t[:3, 3]
        n = r[:, 2]
        den = rays @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (n @ p0) / den
        local = (rays * s[:, None] - p0) @ r  # board frame
        sq = self.square_mm
        ix, iy = np.floor(local[:, 0] / sq), np.floor(local[:, 1] / sq)
        on = (s > 0) & np.isfinite(s)
        checker = on & (ix >= -1) & (ix < self.cols) & (iy >= -1) & (iy < self.rows)
        margin = on & (ix >= -2) & (ix <= self.cols) & (iy >= -2) & (iy <= self.rows)
        val = np.full(len(rays), 35.0, dtype=np.float32)
        val[margin] = 215.0
        val[checker & ((ix + iy) % 2 == 0)] = 25.0
        return val

    def corners_truth(self, T_cam_board: np.ndarray) -> np.ndarray:
        """Exact pixel positions (N, 2) of the inner corners (OpenCV's row-major order)."""
        gx, gy = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        obj = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], 1) * self.square_mm
        t = np.asarray(T_cam_board, dtype=float)
        return self.camera.project(obj @ t[:3, :3].T + t[:3, 3])


def board_views(
    renderer: BoardRenderer, *, tilt_rad: float = 0.6, seed: int = 0, margin_px: float = 8.0
) -> list[np.ndarray]:
    """Board poses (``T_cam_board``) a careful operator would collect: the board centre over a
    5 x 4 grid of the image at 25-40 mm, each turned ``tilt_rad`` in a random direction (and
    rolled), keeping only views whose corners are all inside the image."""
    cam = renderer.camera
    rng = np.random.default_rng(seed)
    w, h = cam.size
    sq = renderer.square_mm
    centre = np.array([(renderer.cols - 1) * sq / 2, (renderer.rows - 1) * sq / 2, 0.0])
    out = []
    for fu in (0.12, 0.31, 0.5, 0.69, 0.88):
        for fv in (0.15, 0.38, 0.62, 0.85):
            a = rng.uniform(0, 2 * np.pi)
            rv = np.array([tilt_rad * np.cos(a), tilt_rad * np.sin(a), rng.uniform(-0.5, 0.5)])
            r = cv2.Rodrigues(rv)[0]
            uv = np.array([fu * w + rng.uniform(-20, 20), fv * h + rng.uniform(-15, 15)])
            t = np.eye(4)
            t[:3, :3] = r
            t[:3, 3] = rng.uniform(25.0, 40.0) * cam.unproject(uv) - r @ centre
            c = renderer.corners_truth(t)
            if (c.min(0) >= margin_px).all() and (c.max(0) <= [w - margin_px, h - margin_px]).all():
                out.append(t)
    return out
