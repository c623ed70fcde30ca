"""Control-rate telemetry: the one CSV format, its one writer, and a curvature plot.

One format, :func:`columns`: a row per control tick. Two producers fill it:
:class:`TelemetryRecorder` here, fed every tick from the control loop (headless runs and the
in-process console; every column), and the console's recorder
(``inspection/capture.SnapshotTelemetryRecorder``), which sees the loop only through snapshots
and fills the columns their samples carry (time, tensions, measured and commanded curvature;
the others are ``nan`` or empty). :func:`read_telemetry` reads both. One writer,
:class:`TelemetryFile`: whole batches in unbuffered writes; after a failed write (a full disk)
the torn tail is cut so every complete row stays readable.

The loop calls :meth:`TelemetryRecorder.put` once per tick; it only formats nothing and enqueues
(bounded, never blocking: a stalled disk drops rows and counts them instead of stalling the
robot). A writer thread turns records into CSV lines; a failed write stops recording and sets
``failure`` instead of killing the thread. Simulator ground truth is sampled in ``put``
through a caller-supplied function, so it is time-aligned with the measurement.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import io
import os
import queue
import threading
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np

from ppcm_gui.control.publisher import TickRecord
from ppcm_gui.core.config import SECTION_NAMES
from ppcm_gui.core.snapshot import Samples

_QUEUE_ROWS = 20000  # 40 s at 500 Hz of disk stall before rows are dropped
_BATCH_ROWS = 500  # rows per write
_Item = tuple[TickRecord, np.ndarray | None, str]  # one tick, its ground truth, the phase


def columns() -> list[str]:
    """CSV header: time, phase, per-section commanded/measured/true configuration, tendons, ..."""
    cols = ["t_s", "phase"]
    for name in SECTION_NAMES:
        for kind in ("cmd", "meas", "true"):
            cols += [f"{name}_kappa_{kind}", f"{name}_phi_{kind}", f"{name}_s_{kind}"]
    cols += [f"tension_{i}_n" for i in range(1, 10)]
    cols += [f"position_{i}_mm" for i in range(1, 10)]
    cols += [f"velocity_{i}_mm_s" for i in range(1, 10)]
    cols += [f"gripper_{g}" for g in "abcd"]
    cols += ["ballscrew_mm", "station_faults", "safe_stop", "compensation", "period_ms"]
    cols += ["compute_us"]
    cols += ["clearance_mm", "guard_scale"]  # metal14: clearance guard (nan: no engine model)
    return cols


class TelemetryFile:
    """The one telemetry writer: a CSV file that only ever holds complete rows.

    ``write`` (``os.write`` by default) is injectable: tests fake a full disk with it.
    ``exclusive`` creates a new file (never overwrites), else an existing one is truncated.
    """

    def __init__(
        self,
        path: Path,
        *,
        exclusive: bool = False,
        write: Callable[[int, memoryview], int] = os.write,
    ) -> None:
        self.path = path
        self._write = write
        self.good = 0  # bytes of complete rows in the file
        self._landed = 0  # bytes of the current batch written so far
        mode = os.O_EXCL if exclusive else os.O_TRUNC
        self.fd: int | None = os.open(path, os.O_WRONLY | os.O_CREAT | mode, 0o644)

    def append(self, data: bytes) -> None:
        """Write all of ``data``; raises ``OSError`` (then see :meth:`keep_complete_rows`)."""
        assert self.fd is not None, "telemetry file already closed"
        view = memoryview(data)
        self._landed = 0
        while self._landed < len(data):
            n = self._write(self.fd, view[self._landed :])
            if n <= 0:
                raise OSError(errno.ENOSPC, "short write", str(self.path))
            self._landed += n
        self.good += len(data)

    def keep_complete_rows(self, data: bytes) -> int:
        """After ``append(data)`` failed: cut the file after the last complete row that reached
        it; returns how many rows of ``data`` were kept (needs no disk space)."""
        landed = data[: self._landed]
        whole = landed.rfind(b"\n") + 1
        self.good += whole
        if self.fd is not None:
            with contextlib.suppress(OSError):
                os.ftruncate(self.fd, self.good)
        return landed[:whole].count(b"\n")

    def close(self) -> str:
        """fsync and close (idempotent); returns why the flush failed, "" if it did not."""
        fd, self.fd = self.fd, None
        if fd is None:
            return ""
        try:
            os.fsync(fd)
        except OSError as exc:  # delayed allocation: ENOSPC can surface only here
            _cut_after_last_newline(fd)
            return f"telemetry {self.path}: flush to disk failed: {exc}"
        finally:
            os.close(fd)
        return ""


def _cut_after_last_newline(fd: int) -> None:
    """Truncate a text file after its last complete line (best effort)."""
    with contextlib.suppress(OSError):
        size = os.fstat(fd).st_size
        start = max(0, size - 65536)
        tail = os.pread(fd, size - start, start)
        os.ftruncate(fd, start + tail.rfind(b"\n") + 1 if b"\n" in tail else start)


def header_bytes() -> bytes:
    return _csv([columns()])


class TelemetryRecorder:
    """Write one CSV row per control tick from a background thread."""

    def __init__(
        self,
        path: str | Path,
        *,
        truth: Callable[[], np.ndarray] | None = None,
        write: Callable[[int, memoryview], int] = os.write,
    ) -> None:
        """``write`` (``os.write`` by default) is injectable: tests fake a full disk with it."""
        self.path = Path(path)
        self._truth = truth
        self._queue: queue.Queue[_Item | None] = queue.Queue(maxsize=_QUEUE_ROWS)  # None: stop
        self.phase = ""  # set by the script runner; read once per tick
        self.dropped = 0
        self.written = 0
        self.truth_errors = 0
        self.failure = ""  # why recording stopped early, "" while all is well
        self._file = TelemetryFile(self.path, write=write)
        try:
            self._file.append(header_bytes())
        except OSError:
            self._file.close()
            raise
        self._thread = threading.Thread(target=self._run, name="ppcm-telemetry", daemon=True)
        self._thread.start()

    def put(self, record: TickRecord) -> None:
        """Enqueue one tick (control thread; never blocks)."""
        truth = None
        if self._truth is not None:
            try:
                truth = np.array(self._truth(), dtype=float)
            except Exception:  # ground truth is optional; never let it stop the loop
                self.truth_errors += 1
        try:
            self._queue.put_nowait((record, truth, self.phase))
        except queue.Full:
            self.dropped += 1

    def _run(self) -> None:
        stop = False
        while not stop:
            batch = [self._queue.get()]
            while len(batch) < _BATCH_ROWS:
                try:
                    batch.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            stop = any(item is None for item in batch)
            rows = [item for item in batch if item is not None]
            if not rows:
                continue
            if self.failure:
                self.dropped += len(rows)
                continue
            data = _csv(_row(*item) for item in rows)
            try:
                self._file.append(data)
                self.written += len(rows)
            except OSError as exc:
                kept = self._file.keep_complete_rows(data)  # the torn row is cut off
                self.written += kept
                self.dropped += len(rows) - kept
                self.failure = (
                    f"telemetry {self.path}: write failed after {self.written} rows, recording "
                    f"stopped (complete rows kept): {exc}"
                )

    def close(self, timeout: float = 10.0) -> None:
        """Write everything queued, then fsync and close the file (idempotent, never raises
        for a full disk: see ``failure``)."""
        if self._file.fd is None:
            return
        self._queue.put(None)
        self._thread.join(timeout)
        self.failure = self.failure or self._file.close()


def _csv(rows: Iterable[Sequence[object]]) -> bytes:
    out = io.StringIO()
    csv.writer(out).writerows(rows)
    return out.getvalue().encode("utf-8")


def _row(rec: TickRecord, truth: np.ndarray | None, phase: str) -> list[object]:
    true = truth if truth is not None and truth.shape == (3, 3) else np.full((3, 3), np.nan)
    row: list[object] = [f"{rec.t:.6f}", phase]
    for k in range(3):
        for c in (rec.commanded, rec.measured, true):
            row += [f"{c[k, 0]:.7g}", f"{c[k, 1]:.6g}", f"{c[k, 2]:.6g}"]
    row += [f"{x:.4g}" for x in rec.tension_n]
    row += [f"{x:.5f}" for x in rec.position_mm]
    row += [f"{x:.5g}" for x in rec.velocity_mm_s]
    row += [g.name for g in rec.grippers]
    row += [f"{rec.ballscrew_mm:.3f}", rec.station_faults, rec.safe_stop, int(rec.compensation)]
    row += [f"{rec.period_s * 1e3:.4f}", f"{rec.compute_s * 1e6:.1f}"]
    row += [f"{rec.clearance_mm:.4g}", f"{rec.guard_scale:.3g}"]  # metal14
    return row


def samples_rows(samples: Samples, phase: str = "") -> bytes:
    """Rows of the one format from a snapshot's per-tick samples (the console's view of the
    loop): time, tensions, measured and commanded curvature; ``nan`` (numbers) or empty (text)
    for the columns a snapshot does not carry per tick."""
    t = np.asarray(samples.t, dtype=float)
    k = len(t)
    tension = np.asarray(samples.tension_n, dtype=float).reshape(k, 9)
    kappa = np.asarray(samples.kappa, dtype=float).reshape(k, 3)
    kappa_cmd = np.asarray(samples.kappa_cmd, dtype=float).reshape(k, 3)
    rows = []
    for i in range(k):
        row: list[object] = [f"{t[i]:.6f}", phase]
        for j in range(3):
            row += [f"{kappa_cmd[i, j]:.7g}", "nan", "nan", f"{kappa[i, j]:.7g}"]
            row += ["nan"] * 5  # phi, s measured; kappa, phi, s true
        row += [f"{x:.4g}" for x in tension[i]]
        row += _UNKNOWN_TAIL
        rows.append(row)
    return _csv(rows)


# after the tensions: positions, velocities, grippers, ballscrew .. guard_scale (see columns())
_UNKNOWN_TAIL = ["nan"] * 18 + [""] * 4 + ["nan", "nan", "", "nan", "nan", "nan", "nan", "nan"]


def read_telemetry(path: str | Path) -> dict[str, np.ndarray]:
    """Columns of a recording as arrays (numbers as float, text columns as str arrays)."""
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        rows = list(reader)
    out: dict[str, np.ndarray] = {}
    for i, name in enumerate(header):
        values = [r[i] for r in rows]
        try:
            out[name] = np.array([float(v) for v in values])
        except ValueError:
            out[name] = np.array(values)
    return out


# Section colours as in the paper's figures (BGR): proximal red, middle green, distal blue.
SECTION_BGR = ((40, 40, 220), (60, 170, 60), (220, 120, 40))


def curvature_plot(
    t: np.ndarray,
    kappa: np.ndarray,
    kappa_cmd: np.ndarray | None = None,
    *,
    size: tuple[int, int] = (900, 420),
    title: str = "curvature per section",
) -> np.ndarray:
    """BGR image of curvature over time (paper Fig. validation (d)); commanded dashed-thin."""
    import cv2

    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    left, right, top, bottom = 70, 20, 30, 45
    t = np.asarray(t, dtype=float)
    kappa = np.asarray(kappa, dtype=float)
    t0, t1 = float(t.min()), float(max(t.max(), t.min() + 1e-9))
    series = [kappa] if kappa_cmd is None else [kappa, np.asarray(kappa_cmd, dtype=float)]
    kmax = max(float(np.nanmax(s)) for s in series) * 1.1 or 1e-3

    def px(tt: np.ndarray, kk: np.ndarray) -> np.ndarray:
        x = left + (tt - t0) / (t1 - t0) * (w - left - right)
        y = h - bottom - kk / kmax * (h - top - bottom)
        return np.column_stack([x, y]).astype(np.int32)

    cv2.rectangle(img, (left, top), (w - right, h - bottom), (0, 0, 0), 1)
    for i in range(5):
        kk = kmax * i / 4
        y = int(h - bottom - i / 4 * (h - top - bottom))
        cv2.line(img, (left, y), (w - right, y), (225, 225, 225), 1)
        cv2.putText(img, f"{kk:.3f}", (5, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    for i in range(6):
        tt = t0 + (t1 - t0) * i / 5
        x = int(left + i / 5 * (w - left - right))
        cv2.putText(
            img,
            f"{tt - t0:.0f}",
            (x - 8, h - bottom + 16),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.4,
            (0, 0, 0),
            1,
        )
    cv2.putText(img, "t [s]", (w // 2, h - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    cv2.putText(img, "kappa [1/mm]", (5, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    cv2.putText(img, title, (left + 150, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
    for k in range(3):
        colour = SECTION_BGR[k]
        if kappa_cmd is not None:
            light = tuple(int(c + (255 - c) * 0.6) for c in colour)
            cv2.polylines(img, [px(t, series[1][:, k])], False, light, 1, cv2.LINE_AA)
        cv2.polylines(img, [px(t, kappa[:, k])], False, colour, 2, cv2.LINE_AA)
        cv2.putText(
            img,
            SECTION_NAMES[k],
            (left + 10, top + 18 + 16 * k),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.45,
            colour,
            1,
        )
    return img
