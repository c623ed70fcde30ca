"""Camera sources, their registry and the frame thread (no Qt).

A :class:`CameraSource` produces RGB frames; :class:`CameraThread` pulls them on its own thread
and keeps only the newest, so the GUI never waits on a camera and a slow consumer never builds a
backlog. ``read`` receives the newest tip pose: a physical endoscope ignores it, a simulated
endoscope renderer (tip pose -> rendered frame) uses it, and plugs in without changing the thread
or the GUI.

The kinds of source are named in :data:`CAMERAS` and imported only when a spec asks for one (as
python-can does for interfaces), so importing this module loads neither OpenCV nor the
simulator: the test pattern (``camera_pattern.py``), OpenCV devices, files, streams and
GStreamer pipelines (``camera_opencv.py``), the simulated endoscope (``camera_rendered.py``).
"""

from __future__ import annotations

import math
import os
import re
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, cast, runtime_checkable

import numpy as np

from ppcm_gui.core.registry import LazyRegistry


class CameraError(RuntimeError):
    """A camera cannot be opened or its specification is invalid."""


@dataclass(frozen=True, slots=True)
class Frame:
    """One camera frame: full resolution, read-only, safe to share between threads."""

    image: np.ndarray  # (h, w, 3) uint8 RGB, row-major
    seq: int  # frame counter of the thread, from 1
    t: float  # time.perf_counter() when the frame was received


@dataclass(frozen=True, slots=True)
class CameraStats:
    fps: float  # frames received over the last second
    frames: int
    failures: int  # reads that returned no frame
    age_s: float  # since the newest frame (inf before the first)
    error: str  # last error, "" when healthy


@runtime_checkable
class CameraSource(Protocol):
    """Anything that yields frames: a device, a stream, a test pattern, a renderer."""

    description: str
    nominal_fps: float

    def open(self) -> None:
        """Acquire the device; raises :class:`CameraError` with the reason."""

    def read(self, tip_pose: np.ndarray | None) -> np.ndarray | None:
        """Block for at most about one frame period; an RGB uint8 frame or None (no frame)."""

    def close(self) -> None:
        """Release the device; idempotent."""


#: Camera kind -> its source class or factory, imported when first chosen.
CAMERAS = LazyRegistry(
    "camera kind",
    {
        "test": "ppcm_gui.devices.camera_pattern:TestPatternSource",
        "opencv": "ppcm_gui.devices.camera_opencv:OpenCVSource",
        "gstreamer": "ppcm_gui.devices.camera_opencv:gstreamer_source",
        "sim": "ppcm_gui.devices.camera_rendered:SimulatedEndoscope",
    },
)


def camera_kind(name: str) -> Callable[..., CameraSource]:
    """The source class (or factory) of a camera kind; :class:`CameraError` names the allowed."""
    try:
        return cast("Callable[..., CameraSource]", CAMERAS.load(name))
    except KeyError:
        allowed = ", ".join(CAMERAS.names())
        raise CameraError(f"camera kind {name!r}: unknown, allowed: {allowed}") from None


_PATTERN = re.compile(r"^test(?::(\d+)x(\d+)(?:@(\d+(?:\.\d+)?))?)?$")
GST_PREFIX = "gst:"
SPEC_HELP = (
    "'test[:WxH[@fps]]', 'sim[:scene]', a device index (0, 1, …) or /dev/videoN, "
    "a URL (rtsp://, http://), a video file, or 'gst:<GStreamer pipeline ending in appsink>'"
)


def scene_names() -> tuple[str, ...]:
    """The simulated endoscope's scenes (``resources/scenes/*.toml``)."""
    from ppcm_gui.core.resources import resources_dir

    return tuple(sorted(p.stem for p in (resources_dir() / "scenes").glob("*.toml")))


def check_scene(name: str, spec: str) -> None:
    """Refuse an unknown scene with the list of real ones (a typo must not look like a camera)."""
    names = scene_names()
    if name not in names:
        choices = ", ".join(f"sim:{n}" for n in names)
        raise CameraError(f"camera {spec!r}: no simulated scene {name!r}; try one of: {choices}")


def open_camera(
    spec: str | None, *, seed: int = 0, internal_scale: float | None = None
) -> CameraSource:
    """Source for a ``--camera`` value: None/"test[:WxH[@fps]]", "sim[:scene]" (simulated
    endoscope, rendered at ``internal_scale``, None: the renderer's default), a device index or
    ``/dev/videoN``, a URL/path, or "gst:<pipeline>". Nothing is opened before ``open()``."""
    text = "test" if spec is None else str(spec).strip()
    if text == "sim" or text.startswith("sim:"):
        scene = text[4:] or "compressor"
        check_scene(scene, text)
        try:
            return camera_kind("sim")(scene, seed=seed, internal_scale=internal_scale)
        except Exception as exc:
            raise CameraError(f"camera {text!r}: simulated endoscope unavailable: {exc}") from exc
    m = _PATTERN.match(text)
    if m:
        if m.group(1):
            fps = float(m.group(3)) if m.group(3) else 30.0
            return camera_kind("test")(int(m.group(1)), int(m.group(2)), fps)
        return camera_kind("test")()
    if text.isdigit():
        index = int(text)
        if index > 63:
            raise CameraError(f"camera index {index}: out of range, allowed 0..63")
        return camera_kind("opencv")(index)
    if not text:
        raise CameraError(f"camera '': expected {SPEC_HELP}")
    if text.startswith(GST_PREFIX) or "appsink" in text:
        pipeline = text[len(GST_PREFIX) :].strip() if text.startswith(GST_PREFIX) else text
        if not pipeline:
            raise CameraError("camera 'gst:': the GStreamer pipeline is empty")
        return camera_kind("gstreamer")(pipeline, text)
    if "://" not in text and not os.path.exists(text) and "%" not in text:
        raise CameraError(f"camera {text!r}: no such device, file or URL; expected {SPEC_HELP}")
    return camera_kind("opencv")(text)


class CameraThread:
    """Reads a source on a daemon thread and keeps the newest :class:`Frame` (lock-free read).

    Stale video is never shown as live: :meth:`stats` reports the frame age and the last error.
    """

    def __init__(self, source: CameraSource, *, name: str = "camera") -> None:
        self.source = source
        self._name = name
        self._latest: Frame | None = None
        self._pose: np.ndarray | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._times: deque[float] = deque(maxlen=512)
        self._frames = 0
        self._failures = 0
        self._error = ""

    def start(self) -> None:
        """Open the source and start reading; raises :class:`CameraError` if it cannot open."""
        if self._thread is not None:
            raise RuntimeError("camera thread already started")
        self.source.open()
        self._thread = threading.Thread(target=self._run, name=self._name, daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        """Stop and release the source; idempotent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():  # pragma: no cover - a hung driver
                self._error = "camera thread did not stop"
                return
            self._thread = None
        self.source.close()

    def is_alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def set_tip_pose(self, pose: np.ndarray | None) -> None:
        """Newest measured tip pose for a pose-driven source (atomic reference swap)."""
        self._pose = pose

    def latest(self) -> Frame | None:
        return self._latest

    def stats(self) -> CameraStats:
        now = time.perf_counter()
        times = list(self._times)
        fps = sum(1 for t in times if now - t <= 1.0)
        frame = self._latest
        age = now - frame.t if frame is not None else math.inf
        return CameraStats(float(fps), self._frames, self._failures, age, self._error)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                img = self.source.read(self._pose)
            except Exception as exc:  # a driver error must not kill the thread silently
                self._error = f"{type(exc).__name__}: {exc}"
                self._failures += 1
                self._stop.wait(0.2)
                continue
            if img is None:
                self._failures += 1
                self._stop.wait(0.02)
                continue
            img.setflags(write=False)
            self._frames += 1
            t = time.perf_counter()
            self._latest = Frame(img, self._frames, t)
            self._times.append(t)
            self._error = ""
