"""Pose-driven cameras: a renderer of the tip pose, such as the simulated endoscope."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import cv2
import numpy as np

from ppcm_gui.devices.camera import CameraError

if TYPE_CHECKING:
    from ppcm_gui.devices.sim.endoscope import EndoscopeRenderer
    from ppcm_gui.devices.sim.scene import Scene


class RenderedSource:
    """A pose-driven source: ``render(tip_pose, t) -> BGR frame`` (the simulated endoscope).

    Paced at ``fps``; before the first tip pose arrives it yields no frame, so the view shows
    "NO SIGNAL" rather than a picture from a made-up pose.
    """

    def __init__(
        self,
        render: Callable[[np.ndarray, float], np.ndarray],
        *,
        fps: float = 30.0,
        description: str = "simulated endoscope",
    ) -> None:
        if not (0.5 <= fps <= 240.0):
            raise CameraError(f"rendered source fps = {fps}: out of range, allowed [0.5, 240]")
        self._render = render
        self.nominal_fps = float(fps)
        self.description = description
        self._next = 0.0
        self._open = False

    def open(self) -> None:
        self._open = True
        self._next = time.perf_counter()

    def read(self, tip_pose: np.ndarray | None) -> np.ndarray | None:
        if not self._open:
            raise CameraError(f"{self.description} read before open()")
        now = time.perf_counter()
        if self._next > now:
            time.sleep(self._next - now)
        self._next = max(self._next + 1.0 / self.nominal_fps, time.perf_counter() - 0.5)
        if tip_pose is None:
            return None
        bgr = self._render(np.asarray(tip_pose, dtype=float), time.perf_counter())
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def close(self) -> None:
        self._open = False


class SimulatedEndoscope(RenderedSource):
    """The simulator's endoscope renderer on a named scene.

    It keeps the :attr:`scene` it renders (the simulated turning tool turns it, capture naming
    casts rays into it) and the :attr:`renderer`. ``internal_scale`` None: the renderer's own.
    """

    def __init__(
        self,
        scene: str = "compressor",
        *,
        fps: float = 30.0,
        seed: int = 0,
        internal_scale: float | None = None,
    ) -> None:
        from ppcm_gui.devices.sim.endoscope import EndoscopeRenderer
        from ppcm_gui.devices.sim.scene import Scene

        self.scene: Scene = Scene.load(scene)
        if internal_scale is None:
            self.renderer: EndoscopeRenderer = EndoscopeRenderer(self.scene, seed=seed)
        else:
            self.renderer = EndoscopeRenderer(self.scene, seed=seed, internal_scale=internal_scale)
        super().__init__(
            self.renderer.render, fps=fps, description=f"simulated endoscope ({scene})"
        )
