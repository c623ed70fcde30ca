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
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ppcm_gui.core.atomic import write_atomic
from ppcm_gui.core.camera_model import FisheyeCamera
from ppcm_gui.measurement.measure import PointSet
from ppcm_gui.measurement.multiview import MultiPointSet, check_views
from ppcm_gui.measurement.stereo import StereoPair
from ppcm_gui.measurement.uncertainty import MeasuredValue

PAIR_SCHEMA = 2  # 2: view A and a list of further views (B, C, ...); 1: A and B only
PAIR_KIND = "ppcm-stereo-pair"


class PairFileError(ValueError):
    """A stereo-pair file that cannot be used; the message names the file and the reason."""


def save_pair(directory: str | os.PathLike[str], stem: str, pair: StereoPair) -> Path:
    """``<stem>_A.png``, ``<stem>_B.png`` and ``<stem>.pair.json``; returns the JSON path.
    (One further view: written as schema 1, which every console version reads.)"""
    return save_views(directory, stem, (pair,))


def _png(d: Path, name: str, img: np.ndarray, tag: str) -> str:
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise OSError(f"could not encode view {tag} as PNG")
    write_atomic(d / name, buf.tobytes())
    return name


def save_views(directory: str | os.PathLike[str], stem: str, views: Sequence[StereoPair]) -> Path:
    """View A and every further view (``<stem>_A.png``, ``_B.png``, ``_C.png``, ...) and the
    JSON; one further view is schema 1 (the pair format), more are schema 2 (``views``: image,
    commanded pose and motion covariance of each). Returns the JSON path."""
    vs = check_views(views)
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    a = vs[0]
    meta: dict[str, Any] = {
        "kind": PAIR_KIND,
        "schema_version": 1 if len(vs) == 1 else PAIR_SCHEMA,
        "image_a": _png(d, f"{stem}_A.png", a.image_a, "A"),
        "pose_a": np.asarray(a.pose_a, float).tolist(),
        "lens": a.camera.to_dict(),
        "noise_dn": a.noise_dn,
    }
    entries = []
    for k, v in enumerate(vs):
        tag = chr(ord("B") + k)
        entries.append(
            {
                "image": _png(d, f"{stem}_{tag}.png", v.image_b, tag),
                "pose": np.asarray(v.pose_b, float).tolist(),
                "motion_cov": np.asarray(v.motion_cov, float).tolist(),
            }
        )
    if len(vs) == 1:
        meta["image_b"] = entries[0]["image"]
        meta["pose_b"] = entries[0]["pose"]
        meta["motion_cov"] = entries[0]["motion_cov"]
    else:
        meta["views"] = entries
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


def _image(p: Path, key: str, name: Any, size: tuple[int, int]) -> np.ndarray:
    if not isinstance(name, str) or "/" in name or "\\" in name or name.startswith("."):
        raise PairFileError(f"{p}: {key} = {name!r}: expected a file name beside the pair")
    img = cv2.imread(str(p.parent / name), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise PairFileError(f"{p}: {key}: cannot read {name}")
    if img.shape[1::-1] != size:
        raise PairFileError(f"{p}: image size {img.shape[1::-1]} is not the lens's {size}")
    return img


def load_pair(path: str | os.PathLike[str]) -> StereoPair:
    """View A and B of a saved pair or multi-view file (schema 1 or 2)."""
    return load_views(path)[0]


def load_views(path: str | os.PathLike[str]) -> tuple[StereoPair, ...]:
    """Every further view of a saved file, each a ``StereoPair`` with view A: schema 1 (one)
    and schema 2 (``views``, two or more) are read; anything else is refused with the
    reason."""
    p = Path(path)
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PairFileError(f"{p}: cannot read: {exc}") from exc
    if not isinstance(d, dict) or d.get("kind") != PAIR_KIND:
        raise PairFileError(f"{p}: not a stereo-pair file (kind {PAIR_KIND!r})")
    version = d.get("schema_version")
    if version not in (1, PAIR_SCHEMA):
        raise PairFileError(
            f"{p}: schema_version = {version!r}, this console reads 1 and {PAIR_SCHEMA}"
        )
    try:
        lens = FisheyeCamera.from_dict(d["lens"])
    except (KeyError, TypeError, ValueError) as exc:
        raise PairFileError(f"{p}: lens: {exc}") from exc
    noise = d.get("noise_dn")
    if not (isinstance(noise, int | float) and math.isfinite(noise) and 0 <= noise <= 100):
        raise PairFileError(f"{p}: noise_dn = {noise!r}: expected [0, 100]")
    img_a = _image(p, "image_a", d.get("image_a"), lens.size)
    pose_a = _matrix(d, "pose_a", (4, 4), p)
    if version == 1:
        entries: Any = [{"image": d.get("image_b"), "pose": d.get("pose_b"),
                         "motion_cov": d.get("motion_cov")}]  # fmt: skip
        keys = ("image_b", "pose_b", "motion_cov")
    else:
        entries = d.get("views")
        if not isinstance(entries, list) or not 2 <= len(entries) <= 8:
            raise PairFileError(f"{p}: views: expected a list of 2 to 8 views")
        keys = ("image", "pose", "motion_cov")
    out = []
    for k, e in enumerate(entries):
        if not isinstance(e, dict):
            raise PairFileError(f"{p}: views[{k}]: expected an object")
        where = "" if version == 1 else f"views[{k}]."
        img = _image(p, where + keys[0], e.get("image"), lens.size)
        named = {keys[1]: e.get("pose"), keys[2]: e.get("motion_cov")}
        pose = _matrix(named, keys[1], (4, 4), p)
        cov = _matrix(named, keys[2], (6, 6), p)
        out.append(StereoPair(img_a, img, pose_a, pose, lens, cov, float(noise)))
    return tuple(out)


def sidecar_entry(
    pair_file: str, points: PointSet | MultiPointSet, results: list[MeasuredValue]
) -> dict[str, Any]:
    """The ``measurement`` entry of a capture sidecar (millimetres, with +/- and flags); with
    a third view also each further view's baseline and matches."""
    per_view = points.matches if isinstance(points, MultiPointSet) else [points.matches]
    entry: dict[str, Any] = {
        "pair": pair_file,
        "baseline_mm": points.pair.baseline_mm,
        "marks_px": points.uv_a.tolist(),
        "matches_px": [_px(m.uv_b) for m in per_view[0]],
        "points_base_mm": _finite(points.points_base()),
        "results": [r.to_dict() for r in results],
    }
    if len(per_view) > 1:
        entry["views"] = [
            {"baseline_mm": v.baseline_mm, "matches_px": [_px(m.uv_b) for m in ms]}
            for v, ms in zip(points.views, per_view, strict=True)
        ]
    return entry


def _px(uv: Any) -> list[float] | None:
    a = np.asarray(uv, float)
    return a.tolist() if np.all(np.isfinite(a)) else None


def _finite(pts: np.ndarray) -> list[list[float] | None]:
    return [p.tolist() if np.all(np.isfinite(p)) else None for p in np.asarray(pts, float)]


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
