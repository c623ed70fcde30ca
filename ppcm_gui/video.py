"""Video recording of the endoscope feed (cv2.VideoWriter, MJPG in AVI; no Qt).

Recordings use the capture naming (``ESN_HPC_stg3_B017_LE_0001.avi``). Frames go to a hidden
``.<name>.part.avi`` in the same folder; only ``stop()`` publishes it under the final name, with a
hard link that fails instead of replacing an existing file, so a crash never leaves a truncated
file under a real name and no recording is ever overwritten. MJPG is the codec that
opencv-python-headless can both write and read back without system codecs. Encoding a 720p
frame costs a few milliseconds, so ``threaded=True`` moves it off the caller's (GUI) thread; a
full queue drops the frame and counts it rather than stalling the console.
"""

from __future__ import annotations

import contextlib
import math
import os
import queue
import re
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ppcm_gui.capture import CaptureError, fsync_dir
from ppcm_gui.inspection import AutoLocation, Session

FOURCC = "MJPG"
EXTENSION = ".avi"
_STEM = re.compile(r"[A-Za-z0-9_-]{1,64}")


class VideoError(CaptureError):
    """A recording cannot be started, written or published."""


@dataclass(frozen=True, slots=True)
class Recording:
    path: Path
    frames: int
    duration_s: float
    fps: float
    size: tuple[int, int]  # (width, height)
    dropped: int = 0  # frames refused because the encoder queue was full (threaded only)


class VideoRecorder:
    """One recording in ``directory`` named ``<stem>_NNNN.avi``; call ``write`` per frame."""

    def __init__(
        self,
        directory: Path | str,
        stem: str,
        *,
        fps: float,
        size: tuple[int, int],
        threaded: bool = False,
        queue_frames: int = 8,
    ) -> None:
        if not _STEM.fullmatch(stem):
            raise VideoError(f"video stem {stem!r}: allowed 1-64 of A-Z a-z 0-9 _ -")
        if not (isinstance(fps, int | float) and math.isfinite(fps) and 1.0 <= fps <= 240.0):
            raise VideoError(f"fps = {fps!r}: out of range, allowed [1, 240]")
        w, h = size
        if not (isinstance(w, int) and isinstance(h, int) and 16 <= w <= 8192 and 16 <= h <= 8192):
            raise VideoError(f"size = {size!r}: allowed integer width, height in [16, 8192]")
        self.directory = Path(directory)
        self.stem = stem
        self.fps = float(fps)
        self.size = (w, h)
        self._pattern = re.compile(rf"^\.?{re.escape(stem)}_(\d+)(\.part)?{EXTENSION}$")
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise VideoError(f"video directory {self.directory}: {exc}") from exc
        self.number = self._next_number()
        self._part = self.directory / f".{stem}_{self.number:04d}.part{EXTENSION}"
        self._writer = cv2.VideoWriter(
            str(self._part), cv2.VideoWriter_fourcc(*FOURCC), self.fps, self.size
        )
        if not self._writer.isOpened():
            with contextlib.suppress(FileNotFoundError):
                self._part.unlink()
            raise VideoError(f"cannot open a {FOURCC} writer for {self._part}")
        self.frames = 0
        self.dropped = 0
        self._t0 = time.monotonic()
        self._result: Recording | None = None
        self._error: Exception | None = None
        self._queue: queue.Queue[np.ndarray | None] | None = None
        self._thread: threading.Thread | None = None
        if threaded:
            self._queue = queue.Queue(maxsize=max(1, int(queue_frames)))
            self._thread = threading.Thread(target=self._run, name="video-writer", daemon=True)
            self._thread.start()

    def _next_number(self) -> int:
        highest = 0
        for entry in os.scandir(self.directory):
            m = self._pattern.match(entry.name)
            if m:
                highest = max(highest, int(m.group(1)))
        return highest + 1

    @property
    def recording(self) -> bool:
        return self._result is None

    @property
    def part_path(self) -> Path:
        """The hidden file being written (for tests and diagnostics)."""
        return self._part

    def write(self, image: np.ndarray) -> None:
        """Append one RGB (h, w, 3) or grey uint8 frame; other sizes are scaled to the video's.

        Threaded, the frame is queued as is, without a copy: pass frames nobody modifies
        afterwards (camera ``Frame.image`` arrays are read-only).
        """
        if self._result is not None:
            raise VideoError(f"recording {self._result.path} is already stopped")
        if self._error is not None:
            raise VideoError(f"video encoder failed: {self._error}") from self._error
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
            raise VideoError(f"frame {type(image).__name__}: expected a uint8 numpy array")
        if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
            raise VideoError(f"frame shape {image.shape}: allowed (h, w, 3) RGB or (h, w) grey")
        if self._queue is None:
            self._encode(image)
            return
        try:
            self._queue.put_nowait(image)
        except queue.Full:
            self.dropped += 1

    def _run(self) -> None:
        assert self._queue is not None
        while (image := self._queue.get()) is not None:
            if self._error is None:
                try:
                    self._encode(image)
                except Exception as exc:  # reported by the next write() / stop()
                    self._error = exc

    def _encode(self, image: np.ndarray) -> None:
        if image.ndim == 2:
            bgr = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
        else:
            bgr = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2BGR)
        if (bgr.shape[1], bgr.shape[0]) != self.size:
            bgr = cv2.resize(bgr, self.size, interpolation=cv2.INTER_AREA)
        self._writer.write(bgr)
        self.frames += 1

    def stop(self) -> Recording:
        """Finish the file and publish it under the next free final name; idempotent."""
        if self._result is not None:
            return self._result
        self._drain()
        self._writer.release()
        if self._error is not None:
            raise VideoError(f"video encoder failed: {self._error}") from self._error
        duration = time.monotonic() - self._t0
        with open(self._part, "rb") as f:
            os.fsync(f.fileno())
        number = self.number
        for _ in range(10000):
            final = self.directory / f"{self.stem}_{number:04d}{EXTENSION}"
            try:
                os.link(self._part, final)  # atomic, and refuses to replace
            except FileExistsError:
                number += 1
                continue
            except OSError as exc:  # pragma: no cover - filesystems without hard links
                final = self._publish_without_link(number, exc)
            break
        else:  # pragma: no cover
            raise VideoError(f"no free video name for {self.stem} in {self.directory}")
        with contextlib.suppress(FileNotFoundError):
            self._part.unlink()
        fsync_dir(self.directory)
        self._result = Recording(final, self.frames, duration, self.fps, self.size, self.dropped)
        return self._result

    def _drain(self) -> None:
        """Let the encoder thread finish every queued frame."""
        if self._thread is not None and self._queue is not None:
            self._queue.put(None)
            self._thread.join()
            self._thread = None

    def _publish_without_link(self, number: int, cause: OSError) -> Path:  # pragma: no cover
        """Reserve a name with an exclusive create, then replace the empty placeholder."""
        for n in range(number, number + 10000):
            final = self.directory / f"{self.stem}_{n:04d}{EXTENSION}"
            try:
                os.close(os.open(final, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644))
            except FileExistsError:
                continue
            os.replace(self._part, final)
            return final
        raise VideoError(f"cannot publish {self._part}: {cause}")

    def abort(self) -> None:
        """Drop the recording (nothing is published)."""
        if self._result is None:
            self._drain()
            self._writer.release()
            with contextlib.suppress(FileNotFoundError):
                self._part.unlink()
            self._result = Recording(self._part, self.frames, 0.0, self.fps, self.size)


def read_frame_count(path: Path | str) -> int:
    """Frames decodable from a video file (reads them all: the header count can lie)."""
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise VideoError(f"video {path}: cannot be opened")
    n = 0
    try:
        while cap.grab():
            n += 1
    finally:
        cap.release()
    return n


def session_recorder(
    session: Session,
    *,
    fps: float,
    size: tuple[int, int],
    auto: AutoLocation | None = None,
    threaded: bool = True,
) -> VideoRecorder:
    """A recorder named like the session's next capture; list it with ``session.add_video``."""
    if session.closed:
        raise VideoError(f"session {session.folder.name} is closed: reopen it to record")
    return VideoRecorder(session.folder, session.stem(auto), fps=fps, size=size, threaded=threaded)
