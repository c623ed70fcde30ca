"""The test pattern camera: the console runs end to end with no endoscope attached."""

from __future__ import annotations

import time

import cv2
import numpy as np

from ppcm_gui.devices.camera import CameraError


class TestPatternSource:
    """A paced synthetic chart: lets the console run end to end with no endoscope attached.

    The chart is rendered once; each frame copies it and draws a moving sweep and the frame
    counter, so a frozen or stalled video is obvious to the eye.
    """

    __test__ = False  # not a pytest class

    def __init__(self, width: int = 1280, height: int = 720, fps: float = 30.0) -> None:
        if not (16 <= width <= 7680 and 16 <= height <= 4320):
            raise CameraError(
                f"test pattern size {width}x{height}: out of range, allowed 16x16 to 7680x4320"
            )
        if not (0.5 <= fps <= 240.0):
            raise CameraError(f"test pattern fps = {fps}: out of range, allowed [0.5, 240]")
        self.width, self.height, self.nominal_fps = int(width), int(height), float(fps)
        self.description = f"test pattern {self.width}x{self.height}@{self.nominal_fps:g}"
        self._base: np.ndarray | None = None
        self._count = 0
        self._next = 0.0

    def open(self) -> None:
        self._base = _render_chart(self.width, self.height)
        self._next = time.perf_counter()

    def read(self, tip_pose: np.ndarray | None) -> np.ndarray | None:
        if self._base is None:
            raise CameraError("test pattern read before open()")
        now = time.perf_counter()
        if self._next > now:
            time.sleep(self._next - now)
        self._next = max(self._next + 1.0 / self.nominal_fps, time.perf_counter() - 0.5)
        self._count += 1
        img = self._base.copy()
        w, h = self.width, self.height
        x = int((self._count * 6) % w)
        cv2.line(img, (x, h // 8), (x, h - h // 8), (240, 200, 60), max(2, w // 400))
        scale = h / 720.0
        cv2.putText(
            img,
            f"TEST PATTERN  frame {self._count}",
            (int(24 * scale), int(h - 28 * scale)),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.9 * scale,
            (230, 230, 230),
            max(1, int(2 * scale)),
            cv2.LINE_AA,
        )
        return img

    def close(self) -> None:
        self._base = None


def _render_chart(width: int, height: int) -> np.ndarray:
    """Grey gradient, grid, grey-step wedge and a centre target (RGB)."""
    gx = np.linspace(40, 90, width, dtype=np.float32)
    gy = np.linspace(0, 30, height, dtype=np.float32)[:, None]
    grey = (gx[None, :] + gy).astype(np.uint8)
    img = np.repeat(grey[:, :, None], 3, axis=2)
    step = max(8, min(width, height) // 12)
    for x in range(0, width, step):
        cv2.line(img, (x, 0), (x, height - 1), (70, 70, 78), 1)
    for y in range(0, height, step):
        cv2.line(img, (0, y), (width - 1, y), (70, 70, 78), 1)
    cx, cy, r = width // 2, height // 2, min(width, height) // 3
    for k in range(1, 4):
        cv2.circle(img, (cx, cy), r * k // 3, (150, 150, 160), 2, cv2.LINE_AA)
    cv2.line(img, (cx - r, cy), (cx + r, cy), (150, 150, 160), 1, cv2.LINE_AA)
    cv2.line(img, (cx, cy - r), (cx, cy + r), (150, 150, 160), 1, cv2.LINE_AA)
    wedge_w = width // 16
    for i in range(11):
        v = round(i * 25.5)
        cv2.rectangle(img, (i * wedge_w, 0), ((i + 1) * wedge_w - 1, height // 16), (v, v, v), -1)
    cv2.putText(img, "UP", (cx - 18, cy - r - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (200,) * 3, 2)
    return img
