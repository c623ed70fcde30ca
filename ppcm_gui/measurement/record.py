"""A measurement on disk: the stereo pair (two PNGs + JSON) and the sidecar entry of its results.

The pair file holds everything a re-measurement needs (poses, lens, motion covariance, noise),
so marks can be moved or added later and the lengths recomputed with the same uncertainty
model. Files are written to a temporary name and renamed; loading refuses a bad file with the
reason.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ppcm_gui.core.atomic import write_atomic
from ppcm_gui.core.camera_model import FisheyeCamera
from ppcm_gui.measurement.measure import PointSet
from ppcm_gui.measurement.stereo import StereoPair
from ppcm_gui.measurement.uncertainty import MeasuredValue

PAIR_SCHEMA = 1
PAIR_KIND = "ppcm-stereo-pair"


class PairFileError(ValueError):
    """A stereo-pair file that cannot be used; the message names the file and the reason."""


def save_pair(directory: str | os.PathLike[str], stem: str, pair: StereoPair) -> Path:
    """``<stem>_A.png``, ``<stem>_B.png`` and ``<stem>.pair.json``; returns the JSON path."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    names = {}
    for tag, img in (("A", pair.image_a), ("B", pair.image_b)):
        ok, buf = cv2.imencode(".png", img)
        if not ok:
            raise OSError(f"could not encode view {tag} as PNG")
        names[tag] = f"{stem}_{tag}.png"
        write_atomic(d / names[tag], buf.tobytes())
    meta = {
        "kind": PAIR_KIND,
        "schema_version": PAIR_SCHEMA,
        "image_a": names["A"],
        "image_b": names["B"],
        "pose_a": np.asarray(pair.pose_a, float).tolist(),
        "pose_b": np.asarray(pair.pose_b, float).tolist(),
        "lens": pair.camera.to_dict(),
        "motion_cov": np.asarray(pair.motion_cov, float).tolist(),
        "noise_dn": pair.noise_dn,
    }
    path = d / f"{stem}.pair.json"
    write_atomic(path, json.dumps(meta, indent=1, allow_nan=False).encode())
    return path


def _matrix(d: dict[str, Any], key: str, shape: tuple[int, int], path: Path) -> np.ndarray:
    try:
        m = np.array(d[key], dtype=float)
    except (KeyError, TypeError, ValueError) as exc:
        raise PairFileError(f"{path}: {key}: missing or not numbers") from exc
    if m.shape != shape or not np.all(np.isfinite(m)):
        raise PairFileError(f"{path}: {key}: expected a finite {shape[0]}x{shape[1]} array")
    return m


def load_pair(path: str | os.PathLike[str]) -> StereoPair:
    p = Path(path)
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PairFileError(f"{p}: cannot read: {exc}") from exc
    if not isinstance(d, dict) or d.get("kind") != PAIR_KIND:
        raise PairFileError(f"{p}: not a stereo-pair file (kind {PAIR_KIND!r})")
    if d.get("schema_version") != PAIR_SCHEMA:
        raise PairFileError(
            f"{p}: schema_version = {d.get('schema_version')!r}, this console reads {PAIR_SCHEMA}"
        )
    imgs = []
    for key in ("image_a", "image_b"):
        name = d.get(key)
        if not isinstance(name, str) or "/" in name or "\\" in name or name.startswith("."):
            raise PairFileError(f"{p}: {key} = {name!r}: expected a file name beside the pair")
        img = cv2.imread(str(p.parent / name), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise PairFileError(f"{p}: {key}: cannot read {name}")
        imgs.append(img)
    try:
        lens = FisheyeCamera.from_dict(d["lens"])
    except (KeyError, TypeError, ValueError) as exc:
        raise PairFileError(f"{p}: lens: {exc}") from exc
    for img in imgs:
        if img.shape[1::-1] != lens.size:
            raise PairFileError(f"{p}: image size {img.shape[1::-1]} is not the lens's {lens.size}")
    noise = d.get("noise_dn")
    if not (isinstance(noise, int | float) and math.isfinite(noise) and 0 <= noise <= 100):
        raise PairFileError(f"{p}: noise_dn = {noise!r}: expected [0, 100]")
    cov = _matrix(d, "motion_cov", (6, 6), p)
    return StereoPair(
        imgs[0], imgs[1], _matrix(d, "pose_a", (4, 4), p), _matrix(d, "pose_b", (4, 4), p),
        lens, cov, float(noise),
    )  # fmt: skip


def sidecar_entry(pair_file: str, points: PointSet, results: list[MeasuredValue]) -> dict[str, Any]:
    """The ``measurement`` entry of a capture sidecar (millimetres, with +/- and flags)."""
    return {
        "pair": pair_file,
        "baseline_mm": points.pair.baseline_mm,
        "marks_px": points.uv_a.tolist(),
        "matches_px": [np.asarray(m.uv_b).tolist() for m in points.matches],
        "points_base_mm": points.points_base().tolist(),
        "results": [r.to_dict() for r in results],
    }


def result_lines(sidecar: dict[str, Any] | None) -> list[str]:
    """The sidecar's measurement results as text lines for the report and the annotation view:
    ``length 2.41 ± 0.15 mm (accuracy index 6 %)``, unreliable ones with their advice."""
    entry = (sidecar or {}).get("measurement")
    if not isinstance(entry, dict):
        return []
    out = []
    for r in entry.get("results", []):
        try:
            line = (
                f"{r['kind']} {float(r['value']):.2f} ± {float(r['plus_minus']):.2f} {r['unit']}"
                f" (accuracy index {float(r['accuracy_index_pct']):.0f} %)"
            )
        except (KeyError, TypeError, ValueError):
            continue  # a damaged entry is left out, never shown as a number
        if not r.get("reliable", False):
            line += f" UNRELIABLE: {r.get('advice', '')}"
        out.append(line)
    return out
