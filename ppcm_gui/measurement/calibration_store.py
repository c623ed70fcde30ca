"""Endoscope calibrations on disk: one JSON file per camera name + serial, versioned, atomic.

A file is written to a temporary file in the same directory, flushed and renamed over the old
one, so a crash leaves the old calibration or the new one, never half of either. Loading checks
the schema version and every field and refuses a bad file with the reason (a wrong calibration
silently used would turn every measurement wrong by the same unknown factor).
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from ppcm_gui.core.atomic import write_atomic
from ppcm_gui.core.camera_model import FisheyeCamera
from ppcm_gui.measurement.calibration import Board, CalibrationResult

SCHEMA_VERSION = 1
KIND = "ppcm-endoscope-fisheye-calibration"
MAX_BYTES = 1_000_000


class CalibrationFileError(ValueError):
    """A calibration file that cannot be used; the message names the file and the reason."""


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("._") or "unnamed"


def calibration_path(directory: str | os.PathLike[str], camera_name: str, serial: str) -> Path:
    return Path(directory) / f"{_safe(camera_name)}__{_safe(serial or 'no-serial')}.json"


def to_json(result: CalibrationResult) -> dict[str, Any]:
    b = result.board
    return {
        "kind": KIND,
        "schema_version": SCHEMA_VERSION,
        "camera_name": result.camera_name,
        "serial": result.serial,
        "created": result.created or _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "lens": result.camera.to_dict(),
        "rms_px": result.rms_px,
        "view_rms_px": list(result.view_rms_px),
        "views": result.views,
        "board": {"cols": b.cols, "rows": b.rows, "square_mm": b.square_mm},
    }


def save(directory: str | os.PathLike[str], result: CalibrationResult) -> Path:
    """Write atomically (temp + fsync + rename); returns the file's path."""
    path = calibration_path(directory, result.camera_name, result.serial)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = json.dumps(to_json(result), indent=2, allow_nan=False)
    write_atomic(path, data.encode("utf-8"))
    return path


def _need(cond: bool, path: Path, reason: str) -> None:
    if not cond:
        raise CalibrationFileError(f"{path}: {reason}")


def _finite(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def load(path: str | os.PathLike[str]) -> CalibrationResult:
    """Read and validate one file; :class:`CalibrationFileError` says what is wrong."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise CalibrationFileError(f"{p}: cannot read: {exc.strerror or exc}") from exc
    _need(len(raw) <= MAX_BYTES, p, f"{len(raw)} bytes, more than a calibration ({MAX_BYTES})")
    try:
        d = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CalibrationFileError(f"{p}: not JSON: {exc}") from exc
    _need(isinstance(d, dict), p, "top level is not an object")
    _need(d.get("kind") == KIND, p, f"kind = {d.get('kind')!r}, expected {KIND!r}")
    ver = d.get("schema_version")
    _need(
        ver == SCHEMA_VERSION, p, f"schema_version = {ver!r}, this console reads {SCHEMA_VERSION}"
    )
    lens = d.get("lens")
    _need(isinstance(lens, dict), p, "lens: missing or not an object")
    k = lens.get("K")
    _need(
        isinstance(k, list)
        and len(k) == 3
        and all(isinstance(r, list) and len(r) == 3 and all(_finite(x) for x in r) for r in k),
        p,
        "lens.K: expected a 3x3 array of finite numbers",
    )
    dd = lens.get("D")
    _need(
        isinstance(dd, list) and len(dd) == 4 and all(_finite(x) and abs(x) < 10 for x in dd),
        p,
        "lens.D: expected 4 finite numbers k1..k4 (|k| < 10)",
    )
    w, h = lens.get("width"), lens.get("height")
    _need(
        all(isinstance(v, int) and not isinstance(v, bool) and 16 <= v <= 16384 for v in (w, h)),
        p,
        f"lens size {w!r}x{h!r}: expected integers in [16, 16384]",
    )
    km = np.array(k, dtype=float)
    _need(
        km[0, 0] > 0 and km[1, 1] > 0 and 0 <= km[0, 2] < w and 0 <= km[1, 2] < h,
        p,
        f"lens.K: focal {km[0, 0]:g}, {km[1, 1]:g} must be > 0 and the principal point "
        f"({km[0, 2]:g}, {km[1, 2]:g}) inside the {w}x{h} image",
    )
    _need(
        km[0, 1] == 0 and list(km[2]) == [0, 0, 1] and km[1, 0] == 0,
        p,
        "lens.K: not an intrinsic matrix",
    )
    rms = d.get("rms_px")
    _need(_finite(rms) and 0 <= rms < 100, p, f"rms_px = {rms!r}: expected [0, 100)")
    views = d.get("views")
    _need(isinstance(views, int) and views >= 1, p, f"views = {views!r}: expected >= 1")
    vr = d.get("view_rms_px", [])
    _need(isinstance(vr, list) and all(_finite(x) for x in vr), p, "view_rms_px: not numbers")
    bd = d.get("board")
    _need(isinstance(bd, dict), p, "board: missing or not an object")
    try:
        board = Board(int(bd["cols"]), int(bd["rows"]), float(bd["square_mm"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise CalibrationFileError(f"{p}: board: {exc}") from exc
    name, serial = d.get("camera_name"), d.get("serial")
    _need(isinstance(name, str) and isinstance(serial, str), p, "camera_name/serial: not text")
    return CalibrationResult(
        FisheyeCamera(km, np.array(dd, dtype=float), w, h),
        float(rms),
        tuple(float(x) for x in vr),
        views,
        board,
        name,
        serial,
        str(d.get("created", "")),
    )


def load_for(directory: str | os.PathLike[str], camera_name: str, serial: str) -> CalibrationResult:
    """The stored calibration of one camera (FileNotFoundError if there is none)."""
    path = calibration_path(directory, camera_name, serial)
    if not path.exists():
        raise FileNotFoundError(f"no calibration for {camera_name!r} serial {serial!r}: {path}")
    res = load(path)
    if (res.camera_name, res.serial) != (camera_name, serial):
        raise CalibrationFileError(
            f"{path}: holds {res.camera_name!r} serial {res.serial!r}, "
            f"not {camera_name!r} serial {serial!r}"
        )
    return res
