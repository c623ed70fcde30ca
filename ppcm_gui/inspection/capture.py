"""Inspection captures (full-resolution PNG + JSON sidecar) and telemetry recording (no Qt).

Every file is written atomically: a temporary file in the same directory, fsync, then
``os.replace`` onto a name reserved with an exclusive create, so a crash never leaves a torn
capture and an existing capture is never overwritten (a clash takes the next number).
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import enum
import functools
import json
import math
import os
import re
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from ppcm_gui.control import telemetry
from ppcm_gui.core.atomic import fsync_dir, write_atomic
from ppcm_gui.core.config import SECTION_NAMES
from ppcm_gui.core.snapshot import Samples

if TYPE_CHECKING:
    from ppcm_gui.control.kinematics import ManipulatorModel
    from ppcm_gui.core.snapshot import Samples, Snapshot

SIDECAR_VERSION = 1


class CaptureError(OSError):
    """A capture cannot be written (bad image, unwritable directory)."""


@dataclass(frozen=True, slots=True)
class Capture:
    number: int
    image_path: Path
    sidecar_path: Path


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of an RGB (h, w, 3) or grey (h, w) uint8/uint16 image, losslessly."""
    if not isinstance(image, np.ndarray):
        raise CaptureError(f"image must be a numpy array, got {type(image).__name__}")
    if image.dtype not in (np.uint8, np.uint16):
        raise CaptureError(f"image dtype {image.dtype}: allowed uint8 or uint16")
    if image.ndim in (2, 3) and min(image.shape[:2]) < 1:
        raise CaptureError(f"image shape {image.shape}: empty image")
    if image.ndim == 3 and image.shape[2] == 3:
        data = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2BGR)
    elif image.ndim == 2:
        data = np.ascontiguousarray(image)
    else:
        raise CaptureError(f"image shape {image.shape}: allowed (h, w, 3) RGB or (h, w) grey")
    ok, buf = cv2.imencode(".png", data)
    if not ok:  # pragma: no cover - cv2 failure
        raise CaptureError(f"PNG encoding failed for an image of shape {image.shape}")
    return buf.tobytes()


class CaptureWriter:
    """Numbered captures ``<prefix>_NNNN.png`` + ``.json`` in one directory."""

    def __init__(self, directory: Path | str, prefix: str = "capture") -> None:
        if not re.fullmatch(r"[A-Za-z0-9_-]{1,64}", prefix):
            raise CaptureError(f"capture prefix {prefix!r}: allowed 1-64 of A-Z a-z 0-9 _ -")
        self.directory = Path(directory)
        self.prefix = prefix
        self._pattern = re.compile(rf"^{re.escape(prefix)}_(\d+)\.(png|json)$")

    def _next_number(self) -> int:
        highest = 0
        if self.directory.is_dir():
            for entry in os.scandir(self.directory):
                m = self._pattern.match(entry.name)
                if m:
                    highest = max(highest, int(m.group(1)))
        return highest + 1

    def _reserve(self) -> tuple[int, Path, Path]:
        """Claim a number whose PNG and JSON names are both free (exclusive creates)."""
        number = self._next_number()
        for _ in range(10000):
            png = self.directory / f"{self.prefix}_{number:04d}.png"
            side = self.directory / f"{self.prefix}_{number:04d}.json"
            try:
                os.close(os.open(png, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644))
            except FileExistsError:
                number += 1
                continue
            try:
                os.close(os.open(side, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644))
            except FileExistsError:
                os.unlink(png)
                number += 1
                continue
            return number, png, side
        raise CaptureError(f"no free capture number in {self.directory}")  # pragma: no cover

    def save(self, image: np.ndarray, sidecar: dict[str, Any]) -> Capture:
        """Write the image and its sidecar; returns the paths. Raises CaptureError on failure."""
        data = encode_png(image)  # validate before claiming a number
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise CaptureError(f"capture directory {self.directory}: {exc}") from exc
        number, png, side = self._reserve()
        meta = dict(sidecar)
        meta.setdefault("version", SIDECAR_VERSION)
        meta["image"] = {
            "file": png.name,
            "width": int(image.shape[1]),
            "height": int(image.shape[0]),
            "channels": 1 if image.ndim == 2 else int(image.shape[2]),
        }
        text = json.dumps(to_jsonable(meta), indent=2, sort_keys=True, allow_nan=False)
        try:
            write_atomic(png, data)
            write_atomic(side, text.encode())
        except OSError as exc:
            for p in (png, side):
                if p.exists() and p.stat().st_size == 0:
                    p.unlink()
            raise CaptureError(f"capture {png}: {exc}") from exc
        return Capture(number, png, side)


def to_jsonable(value: Any) -> Any:
    """Numpy arrays/scalars, enums, paths, non-finite floats -> plain JSON (non-finite -> None)."""
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, enum.Flag):
        return [m.name for m in type(value) if m.value and m in value]
    if isinstance(value, enum.Enum):
        return value.name if not isinstance(value.value, str) else value.value
    if isinstance(value, np.generic):
        return to_jsonable(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Path):
        return str(value)
    return value


@functools.cache
def _model() -> ManipulatorModel:
    from ppcm_gui.control.kinematics import ManipulatorModel

    return ManipulatorModel()


def sidecar_from_snapshot(snapshot: Snapshot, **extra: Any) -> dict[str, Any]:
    """What an inspection report needs next to the image: where the robot was and how it was."""
    c = np.asarray(snapshot.configuration, dtype=float)
    bends = _model().bend_angles(c)  # kappa (s - n h): only the arcs between the disks bend
    sections = []
    for i, name in enumerate(SECTION_NAMES):
        kappa, phi, s = (float(v) for v in c[i])
        sections.append(
            {
                "name": name,
                "kappa_per_mm": kappa,
                "phi_deg": math.degrees(phi),
                "s_mm": s,
                "bend_deg": math.degrees(float(bends[i])),
            }
        )
    g = snapshot.grippers
    meta: dict[str, Any] = {
        "version": SIDECAR_VERSION,
        "time_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds"),
        "time_unix": time.time(),
        "worker_time_s": float(snapshot.t),
        "snapshot_seq": int(snapshot.seq),
        "backend": snapshot.backend,
        "sections": sections,
        "commanded_configuration": np.asarray(snapshot.commanded, dtype=float),
        "tip_pose": np.asarray(snapshot.tip_pose, dtype=float),
        "tendon_tension_n": np.asarray(snapshot.tendon_tension_n, dtype=float),
        "tendon_position_mm": np.asarray(snapshot.tendon_position_mm, dtype=float),
        "grippers": {
            "a": g.states[0],
            "b": g.states[1],
            "c": g.states[2],
            "d": g.states[3],
            "d_area": int(g.d_area),
            "ballscrew_mm": float(g.ballscrew_mm),
            "pressure_mpa": float(g.pressure_mpa),
            "tubes": list(g.tubes),
            "sequence": g.sequence,
        },
        "calibration": snapshot.calibration.state,
        "compensation": bool(snapshot.compensation),
        "station_faults": snapshot.station_faults,
        "safe_stop": None
        if snapshot.safe_stop is None
        else {"cause": snapshot.safe_stop.cause, "detail": snapshot.safe_stop.detail},
    }
    clearance = getattr(snapshot, "clearance", None)  # metal14: nearest metal at the capture
    if clearance is not None:
        meta["clearance"] = {
            "gap_mm": float(clearance.gap_mm),
            "object": clearance.object,
            "point": list(clearance.point),
            "surface_point": list(clearance.surface_point),
            # None: the section is still in the port's guide (control/clearance_guard.py)
            "section_gap_mm": [
                float(g) if math.isfinite(g) else None for g in clearance.section_gap_mm
            ],
            "guard_scale": float(clearance.scale),
            "override": bool(clearance.override),
        }
    meta.update(extra)
    return meta


class SnapshotTelemetryRecorder:
    """The console's telemetry: the snapshots' per-tick samples, in the one format.

    Same columns and writer as the control loop's recorder (``control/telemetry.py``); it
    fills those the snapshots carry (time, tensions, measured and commanded curvature). The
    ``.part`` file becomes ``.csv`` only on a clean stop. When a write fails (a full disk), the
    torn tail is cut off, the file with every complete row is published, recording stops and
    ``failure`` says why: ``write_samples`` returns False instead of raising into the caller's
    (GUI) tick. ``write`` is injectable so tests can fake a full disk.
    """

    HEADER = telemetry.columns()

    def __init__(
        self,
        directory: Path | str,
        prefix: str = "telemetry",
        *,
        write: Callable[[int, memoryview], int] = os.write,
    ) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
        base = self.directory / f"{prefix}_{stamp}"
        n = 0
        while True:
            self.path = base.with_name(base.name + (f"_{n}" if n else "") + ".csv")
            self._part = self.path.with_suffix(".csv.part")
            if not self.path.exists() and not self._part.exists():
                break
            n += 1
        self._file: telemetry.TelemetryFile | None = telemetry.TelemetryFile(
            self._part, exclusive=True, write=write
        )
        self.rows = 0
        self.failure = ""  # why recording stopped early (or the file is not what it should be)
        try:
            self._file.append(telemetry.header_bytes())
        except OSError as exc:
            self._file.close()
            self._file = None
            with contextlib.suppress(OSError):
                self._part.unlink()
            raise CaptureError(f"telemetry {self._part}: cannot be written: {exc}") from exc

    def write_samples(self, samples: Samples) -> bool:
        """Append one batch of rows; False once recording has stopped (see ``failure``)."""
        if self._file is None:
            return False
        if len(samples.t) == 0:
            return True
        data = telemetry.samples_rows(samples)
        try:
            self._file.append(data)
        except OSError as exc:
            self.rows += self._file.keep_complete_rows(data)
            self.failure = (
                f"telemetry recording stopped: write failed after {self.rows} rows: {exc}"
            )
            self._finish()
            return False
        self.rows += len(samples.t)
        return True

    @property
    def recording(self) -> bool:
        return self._file is not None

    def _finish(self) -> None:
        """fsync, close and publish; failures are reported in ``failure``, never raised."""
        file, self._file = self._file, None
        assert file is not None
        self.failure = self.failure or file.close()
        if self.path.exists():  # pragma: no cover - someone raced us
            raise CaptureError(f"telemetry {self.path} appeared while recording")
        try:
            os.replace(self._part, self.path)
        except OSError as exc:  # pragma: no cover - rename needs no space on common filesystems
            self.failure = self.failure or f"telemetry kept as {self._part}: {exc}"
            self.path = self._part
            return
        fsync_dir(self.directory)

    def stop(self) -> Path:
        """Flush, fsync and publish the CSV (idempotent); never raises for a full disk."""
        if self._file is not None:
            self._finish()
        return self.path
