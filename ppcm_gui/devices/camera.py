"""Camera sources and the frame thread (no Qt).

A :class:`CameraSource` produces RGB frames; :class:`CameraThread` pulls them on its own thread
and keeps only the newest, so the GUI never waits on a camera and a slow consumer never builds a
backlog. ``read`` receives the newest tip pose: a physical endoscope ignores it, a simulated
endoscope renderer (tip pose -> rendered frame) uses it, and plugs in without changing the thread
or the GUI.
"""

from __future__ import annotations

import math
import os
import re
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import cv2
import numpy as np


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
            return self._retry()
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
            return None
        try:
            self._connect()
        except CameraError:
            self._next_retry = now + self._retry_s
            return None
        self.reconnects += 1
        return None

    def _release(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None
        self.connected = False

    def close(self) -> None:
        self._release()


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


def simulated_endoscope(scene: str = "compressor", *, fps: float = 30.0, seed: int = 0):
    """The simulator's endoscope renderer on a named scene as a :class:`RenderedSource`."""
    from ppcm_gui.devices.sim.endoscope import EndoscopeRenderer
    from ppcm_gui.devices.sim.scene import Scene

    renderer = EndoscopeRenderer(Scene.load(scene), seed=seed)

    def render(pose: np.ndarray, t: float) -> np.ndarray:
        return renderer.render(pose, t)

    source = RenderedSource(render, fps=fps, description=f"simulated endoscope ({scene})")
    source.renderer = renderer  # type: ignore[attr-defined]  # a sim turning tool turns its scene
    return source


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


@dataclass(frozen=True, slots=True)
class CameraDevice:
    """A camera the OS reports: ``spec`` for ``--camera`` / the settings, ``label`` to show."""

    spec: str
    label: str


def list_cameras(
    sysfs: Path = Path("/sys/class/video4linux"), probe: int = 4
) -> list[CameraDevice]:
    """Video capture devices with their names where the OS gives them.

    Linux: V4L2's sysfs (name, and only the first node of each device: the others carry
    metadata). Elsewhere OpenCV gives no names, so indices 0..probe-1 are tried briefly.
    """
    if sys.platform.startswith("linux"):
        return _v4l2_devices(sysfs)
    found = []
    for index in range(probe):  # pragma: no cover - platform branch
        cap = cv2.VideoCapture(index)
        try:
            if cap.isOpened():
                found.append(CameraDevice(str(index), f"Camera {index}"))
        finally:
            cap.release()
    return found


def _v4l2_devices(sysfs: Path) -> list[CameraDevice]:
    out = []
    if not sysfs.is_dir():
        return out
    for node in sorted(sysfs.glob("video*"), key=lambda p: _natural(p.name)):
        try:
            name = (node / "name").read_text(encoding="utf-8", errors="replace").strip()
            index = (node / "index").read_text().strip() if (node / "index").exists() else "0"
        except OSError:
            continue
        if index != "0":
            continue
        number = node.name[len("video") :]
        if not number.isdigit():
            continue
        out.append(CameraDevice(number, f"{name or 'camera'} (/dev/{node.name})"))
    return out


def _natural(name: str) -> tuple[str, int]:
    digits = name.lstrip("abcdefghijklmnopqrstuvwxyz")
    return (name[: len(name) - len(digits)], int(digits) if digits.isdigit() else -1)


def open_camera(spec: str | None, *, seed: int = 0) -> CameraSource:
    """Source for a ``--camera`` value: None/"test[:WxH[@fps]]", "sim[:scene]" (simulated
    endoscope), a device index or ``/dev/videoN``, a URL/path, or "gst:<pipeline>"."""
    text = "test" if spec is None else str(spec).strip()
    if text == "sim" or text.startswith("sim:"):
        scene = text[4:] or "compressor"
        check_scene(scene, text)
        try:
            return simulated_endoscope(scene, seed=seed)
        except Exception as exc:
            raise CameraError(f"camera {text!r}: simulated endoscope unavailable: {exc}") from exc
    m = _PATTERN.match(text)
    if m:
        if m.group(1):
            fps = float(m.group(3)) if m.group(3) else 30.0
            return TestPatternSource(int(m.group(1)), int(m.group(2)), fps)
        return TestPatternSource()
    if text.isdigit():
        index = int(text)
        if index > 63:
            raise CameraError(f"camera index {index}: out of range, allowed 0..63")
        return OpenCVSource(index)
    if not text:
        raise CameraError(f"camera '': expected {SPEC_HELP}")
    if text.startswith(GST_PREFIX) or "appsink" in text:
        pipeline = text[len(GST_PREFIX) :].strip() if text.startswith(GST_PREFIX) else text
        if not pipeline:
            raise CameraError("camera 'gst:': the GStreamer pipeline is empty")
        if not cv2.videoio_registry.hasBackend(cv2.CAP_GSTREAMER):
            raise CameraError(
                f"camera {text!r}: this OpenCV build has no GStreamer backend; install an OpenCV "
                "built with it (e.g. Debian's python3-opencv in a venv with system site packages)"
                " or give a device index or URL"
            )
        return OpenCVSource(pipeline, api=cv2.CAP_GSTREAMER, name="GStreamer pipeline")
    if "://" not in text and not os.path.exists(text) and "%" not in text:
        raise CameraError(f"camera {text!r}: no such device, file or URL; expected {SPEC_HELP}")
    return OpenCVSource(text)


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
