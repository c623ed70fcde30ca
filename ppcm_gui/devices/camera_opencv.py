"""OpenCV cameras: a device index, a file, a stream URL or a GStreamer pipeline."""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import cv2
import numpy as np

from ppcm_gui.devices.camera import CameraError


class OpenCVSource:
    """A ``cv2.VideoCapture`` device index, file or stream URL (RTSP/HTTP endoscopes).

    Resolution and frame rate are requested at open and the values the driver actually
    achieved are reported in :attr:`achieved` and the description. An unplugged device or a
    dropped stream is survived: after ``lost_after`` consecutive failed reads the capture is
    released (the view then shows NO SIGNAL) and reopened every ``retry_s`` until it answers.
    """

    def __init__(
        self,
        spec: int | str,
        *,
        width: int | None = None,
        height: int | None = None,
        fps: float | None = None,
        lost_after: int = 15,
        retry_s: float = 1.0,
        clock: Callable[[], float] = time.perf_counter,
        api: int = cv2.CAP_ANY,
        name: str | None = None,
    ):
        self.spec = spec
        self.api = api
        default = f"camera {spec}" if isinstance(spec, int) else f"stream {spec}"
        self._name = name or default
        self.description = self._name
        self.nominal_fps = float(fps) if fps else 30.0
        self._request = (width, height, fps)
        self._cap: cv2.VideoCapture | None = None
        self._lost_after = lost_after
        self._retry_s = retry_s
        self._clock = clock
        self._misses = 0
        self._next_retry = 0.0
        self.reconnects = 0
        self.achieved: tuple[int, int, float] | None = None  # width, height, fps
        self.connected = False

    def _connect(self) -> None:
        if self.api == cv2.CAP_ANY:
            cap = cv2.VideoCapture(self.spec)
        else:
            cap = cv2.VideoCapture(self.spec, self.api)
        if not cap.isOpened():
            cap.release()
            raise CameraError(f"camera {self.spec!r} cannot be opened (no device or stream)")
        w, h, fps = self._request
        if w and h:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, w)
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, h)
        if fps:
            cap.set(cv2.CAP_PROP_FPS, fps)
        got_fps = cap.get(cv2.CAP_PROP_FPS)
        if math.isfinite(got_fps) and 1.0 <= got_fps <= 240.0:
            self.nominal_fps = float(got_fps)
        got = (
            int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
            int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
            self.nominal_fps,
        )
        self.achieved = got
        asked = "" if not (w and h) else f" (asked {w}x{h}{f'@{fps:g}' if fps else ''})"
        self.description = f"{self._name} {got[0]}x{got[1]}@{got[2]:g}{asked}"
        self._cap, self._misses, self.connected = cap, 0, True

    def open(self) -> None:
        self._connect()

    def read(self, tip_pose: np.ndarray | None) -> np.ndarray | None:
        if self._cap is None:
            if self.achieved is None:
                raise CameraError(f"camera {self.spec!r} read before open()")
            self._retry()
            return None
        ok, bgr = self._cap.read()
        if not ok or bgr is None:
            self._misses += 1
            if self._misses >= self._lost_after:  # unplugged or stream gone: start over
                self._release()
                self._next_retry = self._clock() + self._retry_s
            return None
        self._misses = 0
        if bgr.ndim == 2:
            return cv2.cvtColor(bgr, cv2.COLOR_GRAY2RGB)
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def _retry(self) -> None:
        now = self._clock()
        if now < self._next_retry:
            return
        try:
            self._connect()
        except CameraError:
            self._next_retry = now + self._retry_s
            return
        self.reconnects += 1

    def _release(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None
        self.connected = False

    def close(self) -> None:
        self._release()


def gstreamer_source(pipeline: str, spec: str) -> OpenCVSource:
    """An :class:`OpenCVSource` on a GStreamer pipeline ending in appsink; ``spec`` as given."""
    if not cv2.videoio_registry.hasBackend(cv2.CAP_GSTREAMER):
        raise CameraError(
            f"camera {spec!r}: this OpenCV build has no GStreamer backend; install an OpenCV "
            "built with it (e.g. Debian's python3-opencv in a venv with system site packages)"
            " or give a device index or URL"
        )
    return OpenCVSource(pipeline, api=cv2.CAP_GSTREAMER, name="GStreamer pipeline")
