"""The simulated endoscope as a 30 frames/s source in its own thread, and ``look_at`` poses."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from ppcm_gui.devices.sim.endoscope import EndoscopeRenderer


class SimulatedCamera:
    """A 30 frames/s frame source in its own thread: renders the pose the provider returns.

    ``latest()`` returns the newest ``(frame, t, index)`` (frame read-only, ``t`` the
    ``time.perf_counter()`` when the pose was sampled, ``index`` the frame counter) or None
    before the first frame. A provider returning None (no pose yet) skips that frame. The last
    exception raised by the provider or renderer is kept in :attr:`error`; the thread goes on.
    """

    def __init__(
        self,
        renderer: EndoscopeRenderer,
        pose_provider: Callable[[], np.ndarray | None],
        *,
        fps: float = 30.0,
    ) -> None:
        if not 0.1 <= fps <= 240.0:
            raise ValueError(f"fps = {fps!r}: out of range, allowed [0.1, 240]")
        self.renderer = renderer
        self.pose_provider = pose_provider
        self.fps = float(fps)
        self.error: BaseException | None = None
        self.frames_rendered = 0
        self._lock = threading.Lock()
        self._latest: tuple[np.ndarray, float, int] | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        """Start the thread; a no-op if it already runs."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="SimulatedCamera", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        """Stop and join the thread; idempotent."""
        self._stop.set()
        th = self._thread
        if th is not None:
            th.join(timeout)
            if th.is_alive():
                raise RuntimeError(f"SimulatedCamera thread did not stop within {timeout} s")
        self._thread = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def latest(self) -> tuple[np.ndarray, float, int] | None:
        with self._lock:
            return self._latest

    def _run(self) -> None:
        period = 1.0 / self.fps
        next_t = time.perf_counter()
        index = 0
        while not self._stop.is_set():
            try:
                pose = self.pose_provider()
                t = time.perf_counter()
                if pose is not None:
                    frame = self.renderer.render(pose, t, index=index)
                    frame.setflags(write=False)
                    with self._lock:
                        self._latest = (frame, t, index)
                    self.frames_rendered += 1
                index += 1
            except Exception as exc:  # keep running: a bad pose must not kill the video
                self.error = exc
            next_t += period
            delay = next_t - time.perf_counter()
            if delay < -period:  # fell behind (slow machine): do not try to catch up
                next_t = time.perf_counter()
                delay = 0.0
            self._stop.wait(max(0.0, delay))


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """Camera pose (4x4, base frame) at ``eye`` looking at ``target``; image up toward ``up``."""
    eye = np.asarray(eye, dtype=float)
    z = np.asarray(target, dtype=float) - eye
    nz = np.linalg.norm(z)
    if nz == 0:
        raise ValueError("look_at: eye and target coincide")
    z /= nz
    up_v = np.array([0.0, 0.0, -1.0]) if up is None else np.asarray(up, dtype=float)
    x = np.cross(-up_v, z)  # image down (+y) is -up
    if np.linalg.norm(x) < 1e-9:
        x = np.cross([1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = x, y, z, eye
    return pose
