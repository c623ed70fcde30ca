"""Video recording of the endoscope feed (cv2.VideoWriter, MJPG in AVI; no Qt).

Recordings use the capture naming (``ESN_HPC_stg3_B017_LE_0001.avi``). Frames go to a hidden
``.<name>.part.avi`` in the same folder; only ``stop()`` publishes it under the final name, with a
hard link that fails instead of replacing an existing file, so a crash never leaves a truncated
file under a real name and no recording is ever overwritten. MJPG is the codec that
opencv-python-headless can both write and read back without system codecs. Encoding a 720p
frame costs a few milliseconds, so ``threaded=True`` moves it off the caller's (GUI) thread; a
full queue drops the frame and counts it rather than stalling the console.

A full disk: OpenCV's writer fails silently, so the recorder watches for it. About once a
second of video it checks the free space (recording stops, with the reason, while the file is
still good) and that the file grows; ``stop()`` then counts the decodable frames and publishes
only a file that holds every frame it was given. A file that does not is kept as
``<name>.incomplete.avi`` and ``stop()`` raises :class:`VideoError` saying so.
"""

from __future__ import annotations

import contextlib
import math
import os
import queue
import re
import shutil
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ppcm_gui.core.atomic import fsync_dir
from ppcm_gui.inspection.capture import CaptureError
from ppcm_gui.inspection.naming import AutoLocation
from ppcm_gui.inspection.session import Session

FOURCC = "MJPG"
EXTENSION = ".avi"
_STEM = re.compile(r"[A-Za-z0-9_-]{1,64}")
INCOMPLETE = ".incomplete"
RESERVE_BYTES = 64 * 1024 * 1024  # free space below this stops a recording (the disk is full)
# No growth of the file over this many frames means its writes are failing: even a tiny MJPG
# frame is some 300 bytes, so 2000 of them fill any writer buffer (256 kB) twice.
STALL_FRAMES = 2000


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
    stopped: str = ""  # why recording stopped before stop() (disk nearly full), "" if it did not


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
        reserve_bytes: int = RESERVE_BYTES,
        writer_factory: Callable[..., Any] = cv2.VideoWriter,
        disk_free: Callable[[Path], int] | None = None,
    ) -> None:
        """``writer_factory`` and ``disk_free`` (bytes free) are injectable: tests fake a full
        disk with them."""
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
        self._pattern = re.compile(
            rf"^\.?{re.escape(stem)}_(\d+)(\.part|{re.escape(INCOMPLETE)})?{EXTENSION}$"
        )
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise VideoError(f"video directory {self.directory}: {exc}") from exc
        self.number = self._next_number()
        self._part = self.directory / f".{stem}_{self.number:04d}.part{EXTENSION}"
        self._writer = writer_factory(
            str(self._part), cv2.VideoWriter.fourcc(*FOURCC), self.fps, self.size
        )
        if not self._writer.isOpened():
            with contextlib.suppress(FileNotFoundError):
                self._part.unlink()
            raise VideoError(f"cannot open a {FOURCC} writer for {self._part}")
        self.frames = 0
        self.dropped = 0
        self.reserve_bytes = int(reserve_bytes)
        self._disk_free = disk_free or (lambda d: shutil.disk_usage(d).free)
        self._check_every = max(1, round(self.fps))  # about once a second of video
        self._grown = (0, 0)  # (file size, frames) when the file last grew
        self._halt = ""  # why recording stopped early; frames are refused from then on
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
        if self._halt:
            raise VideoError(f"recording stopped: {self._halt}")
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
            raise VideoError(f"frame {type(image).__name__}: expected a uint8 numpy array")
        if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
            raise VideoError(f"frame shape {image.shape}: allowed (h, w, 3) RGB or (h, w) grey")
        if self._queue is None:
            self._encode(image)
            if self._halt:
                raise VideoError(f"recording stopped: {self._halt}")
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
        if self._halt:
            return
        if self.frames % self._check_every == 0:
            self._check_disk()
            if self._halt:
                return
        if image.ndim == 2:
            bgr = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
        else:
            bgr = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2BGR)
        if (bgr.shape[1], bgr.shape[0]) != self.size:
            bgr = cv2.resize(bgr, self.size, interpolation=cv2.INTER_AREA)
        self._writer.write(bgr)
        self.frames += 1

    @property
    def stopped_reason(self) -> str:
        """Why recording stopped before ``stop()`` (disk nearly full), "" while it records."""
        return self._halt

    def _check_disk(self) -> None:
        """Stop recording while the file is still good when the disk is (nearly) full."""
        try:
            free = int(self._disk_free(self.directory))
        except OSError:
            free = None  # unknown: the growth check and stop()'s verification still hold
        if free is not None and free < self.reserve_bytes:
            self._halt = (
                f"disk nearly full: {free / 1e6:.1f} MB free in {self.directory}, recording "
                f"needs {self.reserve_bytes / 1e6:.0f} MB; {self.frames} frames kept"
            )
            return
        try:
            size = os.stat(self._part).st_size
        except OSError:
            size = 0
        if size > self._grown[0]:
            self._grown = (size, self.frames)
        elif self.frames - self._grown[1] >= STALL_FRAMES:
            self._halt = (
                f"{self._part} stopped growing ({size} bytes after {self.frames} frames): "
                "its writes are failing (disk full?)"
            )

    def stop(self) -> Recording:
        """Finish the file and publish it under the next free final name; idempotent."""
        if self._result is not None:
            return self._result
        self._drain()
        self._writer.release()
        if self._error is not None:
            raise VideoError(f"video encoder failed: {self._error}") from self._error
        duration = time.monotonic() - self._t0
        problem = ""
        try:
            with open(self._part, "rb") as f:
                os.fsync(f.fileno())
        except OSError as exc:  # ENOSPC surfaces here on delayed-allocation filesystems
            problem = f"the file could not be flushed to disk: {exc}"
        if not problem and self.frames:
            decodable = _count_frames(self._part)
            if decodable != self.frames:
                problem = f"only {decodable} of {self.frames} frames can be read back"
        if problem:
            kept = self._publish(INCOMPLETE)
            self._result = Recording(
                kept, self.frames, duration, self.fps, self.size, self.dropped, self._halt
            )
            raise VideoError(
                f"recording {self.stem} is broken ({problem}; disk full?): kept as {kept}, "
                "not published as a recording"
            )
        final = self._publish("")
        self._result = Recording(
            final, self.frames, duration, self.fps, self.size, self.dropped, self._halt
        )
        return self._result

    def _publish(self, suffix: str) -> Path:
        """Give the part file the next free ``<stem>_NNNN<suffix>.avi`` name, never replacing."""
        number = self.number
        for _ in range(10000):
            final = self.directory / f"{self.stem}_{number:04d}{suffix}{EXTENSION}"
            try:
                os.link(self._part, final)  # atomic, and refuses to replace
            except FileExistsError:
                number += 1
                continue
            except OSError as exc:  # pragma: no cover - filesystems without hard links
                final = self._publish_without_link(number, suffix, exc)
            break
        else:  # pragma: no cover
            raise VideoError(f"no free video name for {self.stem} in {self.directory}")
        with contextlib.suppress(FileNotFoundError):
            self._part.unlink()
        fsync_dir(self.directory)
        return final

    def _drain(self) -> None:
        """Let the encoder thread finish every queued frame."""
        if self._thread is not None and self._queue is not None:
            self._queue.put(None)
            self._thread.join()
            self._thread = None

    def _publish_without_link(
        self, number: int, suffix: str, cause: OSError
    ) -> Path:  # pragma: no cover
        """Reserve a name with an exclusive create, then replace the empty placeholder."""
        for n in range(number, number + 10000):
            final = self.directory / f"{self.stem}_{n:04d}{suffix}{EXTENSION}"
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


def _count_frames(path: Path) -> int:
    """Frames that can be read back, 0 when the file does not open (a truncated AVI)."""
    try:
        return read_frame_count(path)
    except VideoError:
        return 0


def read_frame_count(path: Path | str) -> int:
    """Frames decodable from a video file (reads them all: the header count can lie).

    ``grab`` only demuxes (no JPEG decoding), so this costs about one read of the file.
    """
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
