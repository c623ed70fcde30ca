"""Guided inspection sessions: plan, capture naming, observations and crash-safe storage (no Qt).

A session is one engine, one module and a plan of points to visit ("menu directed inspection").
It lives in its own folder: ``session.json`` (rewritten atomically on every change) plus one
untouched PNG and one JSON sidecar per capture, named from the session fields, e.g.
``ESN123_HPC_stg3_B017_LE_0001.png``. Observations and drawn marks go into the sidecar only, so
the original image is never modified. After a console crash the newest open session is reopened
and captures the crash kept out of ``session.json`` are recovered from their sidecars.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import math
import os
import re
import reprlib
import time
import unicodedata
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ppcm_gui.capture import (
    CaptureError,
    CaptureWriter,
    sidecar_from_snapshot,
    to_jsonable,
    write_atomic,
)
from ppcm_gui.core.commands import GoToConfiguration
from ppcm_gui.core.config import SECTION_NAMES, Config

log = logging.getLogger(__name__)

SESSION_FILE = "session.json"
SESSION_VERSION = 2  # 2 added engine model, work order, scope, percent inspected
SESSION_VERSIONS = (1, 2)  # versions load() reads; fields a version lacks take defaults
MODULES = ("fan", "LPC", "IPC", "HPC", "combustor", "HPT", "IPT", "LPT", "other")
LOCATIONS = ("LE", "TE", "PS", "SS", "tip", "platform", "other")
CLASSIFICATIONS = (
    "no_finding",
    "nick",
    "dent",
    "crack",
    "burn",
    "coating_loss",
    "erosion",
    "other",
)
MARK_KINDS = ("line", "rect", "arrow")
# The MRO disposition of a finding, judged against a limit (AMM/EM inspection limits).
DISPOSITIONS = ("serviceable", "monitor", "unserviceable")
# Field widths keep every stem within CaptureWriter's 64-character prefix limit.
_WIDTH = {"esn": 20, "module": 12, "stage": 8, "location": 8}
_MAX_BLADE = 9999
_WINDOWS_RESERVED = {"CON", "PRN", "AUX", "NUL"} | {
    f"{p}{i}" for p in ("COM", "LPT") for i in "123456789"
}


# Bounds of what the console reads back. A real session has thousands of captures; these leave
# a wide margin above that and keep start-up time and memory bounded for a hostile file.
MAX_CAPTURES = 20000
MAX_PLAN_POINTS = 5000
MAX_VIDEOS = 5000
MAX_SESSION_BYTES = 16 * 1024 * 1024  # 20k captures take about 6 MB
MAX_SIDECAR_BYTES = 1024 * 1024  # a sidecar is about 5 kB
MAX_JSON_DEPTH = 32  # session files and sidecars nest 4 levels
MAX_JSON_INT_DIGITS = 30


class InspectionError(ValueError):
    """A session field, plan point, observation, sidecar or session file is invalid."""


def classification_label(slug: str) -> str:
    """Human text of a classification slug (``coating_loss`` -> ``coating loss``)."""
    return slug.replace("_", " ")


def blade_label(blade: int | None) -> str:
    """A blade number for people: ``unknown`` rather than None, ``?`` or ``-``."""
    return "unknown" if blade is None else str(blade)


# ----------------------------------------------------------------- naming


def sanitise(value: str, max_len: int = 20) -> str:
    """A file-name-safe token: ASCII letters, digits and ``-`` only; ``NA`` when nothing is left.

    Underscore is the field separator of capture names, so it is mapped to ``-`` like every
    other character outside the safe set; reserved Windows device names get an ``x`` suffix.
    """
    if not isinstance(value, str):
        raise InspectionError(f"field value {value!r}: expected a string")
    if not 2 <= max_len <= 255:
        raise InspectionError(f"max_len = {max_len!r}: out of range, allowed [2, 255]")
    ascii_ = unicodedata.normalize("NFKD", value).encode("ascii", "ignore").decode()
    token = re.sub(r"[^A-Za-z0-9-]+", "-", ascii_).strip("-")
    token = re.sub(r"-{2,}", "-", token)[:max_len].strip("-")
    if not token:
        return "NA"
    if token.upper() in _WINDOWS_RESERVED:
        token = token[: max_len - 1] + "x"
    return token


def capture_stem(esn: str, module: str, stage: str, blade: int | None, location: str) -> str:
    """``ESN_MODULE_stgS_BNNN_LOC``: the common stem of a point's captures and recordings."""
    blade_token = "BNA" if blade is None else f"B{_check_blade(blade):03d}"
    return "_".join(
        (
            sanitise(esn, _WIDTH["esn"]),
            sanitise(module, _WIDTH["module"]),
            "stg" + sanitise(stage, _WIDTH["stage"]),
            blade_token,
            sanitise(location, _WIDTH["location"]),
        )
    )


def _check_blade(blade: Any) -> int:
    if isinstance(blade, bool) or not isinstance(blade, int) or not 0 <= blade <= _MAX_BLADE:
        raise InspectionError(f"blade = {_short(blade)}: allowed integer [0, {_MAX_BLADE}] or None")
    return blade


_SURROGATE = re.compile("[\ud800-\udfff]")


def _text(d: dict, key: str, where: str, max_len: int = 2000, required: bool = False) -> str:
    v = d.get(key, "")
    if not isinstance(v, str) or len(v) > max_len:
        raise InspectionError(
            f"{where}.{key} = {_short(v)}: expected a string of at most {max_len}"
        )
    if _SURROGATE.search(v):
        # JSON's "\ud800" escapes decode to text no file or report can encode.
        raise InspectionError(
            f"{where}.{key} = {v.encode('utf-8', 'backslashreplace').decode()!r}: "
            "contains a lone surrogate (\\ud800-\\udfff), not valid Unicode text"
        )
    if required and not v.strip():
        raise InspectionError(f"{where}.{key} = {v!r}: must not be empty")
    return v


_PATH_CHARS = re.compile(r"[/\\\0]")


def _plain_name(name: str) -> bool:
    """A file name with no directory part (string test: Path() costs 10 us a record)."""
    return bool(name) and name not in (".", "..") and not _PATH_CHARS.search(name)


def _choice(value: Any, where: str, allowed: tuple[str, ...]) -> str:
    if value not in allowed:
        raise InspectionError(f"{where} = {_short(value)}: allowed {', '.join(allowed)}")
    return value


# ----------------------------------------------------------------- plan and observations


@dataclass(frozen=True, slots=True)
class PlanPoint:
    """One point of the inspection plan: where to look and why."""

    stage: str
    blade: int | None = None
    location: str = "LE"
    note: str = ""

    def __post_init__(self) -> None:
        _text({"stage": self.stage}, "stage", "plan point", 40, required=True)
        if self.blade is not None:
            _check_blade(self.blade)
        _choice(self.location, "plan point location", LOCATIONS)
        _text({"note": self.note}, "note", "plan point", 2000)

    def label(self) -> str:
        blade = "any blade" if self.blade is None else f"blade {self.blade}"
        return f"stage {self.stage}, {blade}, {self.location}" + (
            f" ({self.note})" if self.note else ""
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "stage": self.stage,
            "blade": self.blade,
            "location": self.location,
            "note": self.note,
        }

    @classmethod
    def from_dict(cls, d: Any, where: str = "plan point") -> PlanPoint:
        if not isinstance(d, dict):
            raise InspectionError(f"{where} = {d!r}: expected an object")
        blade = d.get("blade")
        try:
            return cls(
                stage=_text(d, "stage", where, 40, required=True),
                blade=None if blade is None else _check_blade(blade),
                location=_choice(d.get("location", "LE"), f"{where}.location", LOCATIONS),
                note=_text(d, "note", where),
            )
        except InspectionError as exc:
            raise InspectionError(f"{where}: {exc}") from None


@dataclass(frozen=True, slots=True)
class Mark:
    """A mark drawn on a capture, in image pixels: two points (line, rectangle corners, arrow)."""

    kind: str
    x0: float
    y0: float
    x1: float
    y1: float

    def __post_init__(self) -> None:
        _choice(self.kind, "mark kind", MARK_KINDS)
        for name in ("x0", "y0", "x1", "y1"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise InspectionError(f"mark {name} = {v!r}: expected a finite number of pixels")

    @property
    def length_px(self) -> float:
        """Line/arrow length (rectangle: its diagonal), the inspector's size estimate in pixels."""
        return math.hypot(self.x1 - self.x0, self.y1 - self.y0)

    def check_inside(self, width: int, height: int) -> None:
        for name, lim in (("x0", width), ("x1", width), ("y0", height), ("y1", height)):
            v = getattr(self, name)
            if not 0 <= v <= lim:
                raise InspectionError(f"mark {name} = {v}: out of range, allowed [0, {lim}]")

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "x0": float(self.x0),
            "y0": float(self.y0),
            "x1": float(self.x1),
            "y1": float(self.y1),
            "length_px": round(self.length_px, 2),
        }

    @classmethod
    def from_dict(cls, d: Any, where: str = "mark") -> Mark:
        if not isinstance(d, dict):
            raise InspectionError(f"{where} = {d!r}: expected an object")
        try:
            return cls(d.get("kind"), d.get("x0"), d.get("y0"), d.get("x1"), d.get("y1"))
        except InspectionError as exc:
            raise InspectionError(f"{where}: {exc}") from None


@dataclass(frozen=True, slots=True)
class Observation:
    """The inspector's verdict on one capture."""

    classification: str = "no_finding"
    comment: str = ""
    marks: tuple[Mark, ...] = ()
    disposition: str = ""  # one of DISPOSITIONS, "" = not yet dispositioned
    limit: str = ""  # the limit the disposition was judged against, e.g. "EM 72-31 fig 601"
    inspector: str = ""  # name of the inspector who signed off
    licence: str = ""  # the inspector's licence / authorisation number
    signed_off_utc: str = ""  # ISO date-time of the sign-off, "" = not signed off

    def __post_init__(self) -> None:
        _choice(self.classification, "classification", CLASSIFICATIONS)
        _text({"comment": self.comment}, "comment", "observation", 10000)
        if not all(isinstance(m, Mark) for m in self.marks):
            raise InspectionError(f"marks = {self.marks!r}: expected Mark objects")
        if self.disposition:
            _choice(self.disposition, "disposition", DISPOSITIONS)
        for key, n in (("limit", 500), ("inspector", 120), ("licence", 64)):
            _text({key: getattr(self, key)}, key, "observation", n)
        if self.disposition and not self.limit.strip():
            raise InspectionError(
                f"disposition = {self.disposition!r}: name the limit it was judged against"
            )
        if self.signed_off_utc:
            _text({"signed_off_utc": self.signed_off_utc}, "signed_off_utc", "observation", 64)
            try:
                _dt.datetime.fromisoformat(self.signed_off_utc)
            except ValueError:
                raise InspectionError(
                    f"signed_off_utc = {self.signed_off_utc!r}: expected an ISO date-time"
                ) from None
            missing = [k for k in ("inspector", "licence") if not getattr(self, k).strip()]
            if self.is_finding and not self.disposition:
                missing.append("disposition")
            if missing:
                raise InspectionError(f"sign-off needs {', '.join(missing)}")

    @property
    def is_finding(self) -> bool:
        return self.classification != "no_finding"

    @property
    def signed_off(self) -> bool:
        return bool(self.signed_off_utc)

    def sign_off(self, inspector: str, licence: str, when: str | None = None) -> Observation:
        """This observation signed by ``inspector`` (licence number) now, or at ``when``."""
        return replace(
            self,
            inspector=inspector.strip(),
            licence=licence.strip(),
            signed_off_utc=when or _now_iso(),
        )

    def signed_like(self, previous: Observation, sign: bool) -> Observation:
        """This verdict, signed when ``sign``: if ``previous`` was signed with the same verdict
        and signatory its date is kept (re-saving a comment is no new sign-off), else now."""
        if not sign:
            return replace(self, signed_off_utc="")
        key = ("classification", "disposition", "limit", "inspector", "licence")
        same = previous.signed_off and all(getattr(self, k) == getattr(previous, k) for k in key)
        return self.sign_off(
            self.inspector, self.licence, previous.signed_off_utc if same else None
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "classification": self.classification,
            "comment": self.comment,
            "marks": [m.to_dict() for m in self.marks],
            "disposition": self.disposition,
            "limit": self.limit,
            "inspector": self.inspector,
            "licence": self.licence,
            "signed_off_utc": self.signed_off_utc,
        }

    @classmethod
    def from_dict(cls, d: Any, where: str = "observation") -> Observation:
        if not isinstance(d, dict):
            raise InspectionError(f"{where} = {d!r}: expected an object")
        marks = d.get("marks", [])
        if not isinstance(marks, list):
            raise InspectionError(f"{where}.marks = {marks!r}: expected a list")
        try:  # sidecars written before dispositions existed lack these keys: defaults
            return cls(
                classification=_choice(
                    d.get("classification", "no_finding"),
                    f"{where}.classification",
                    CLASSIFICATIONS,
                ),
                comment=_text(d, "comment", where, 10000),
                marks=tuple(Mark.from_dict(m, f"{where}.marks[{i}]") for i, m in enumerate(marks)),
                disposition=_text(d, "disposition", where, 32),
                limit=_text(d, "limit", where, 500),
                inspector=_text(d, "inspector", where, 120),
                licence=_text(d, "licence", where, 64),
                signed_off_utc=_text(d, "signed_off_utc", where, 64),
            )
        except InspectionError as exc:
            if str(exc).startswith(where):
                raise
            raise InspectionError(f"{where}: {exc}") from None


# ----------------------------------------------------------------- sidecars


@dataclass(frozen=True, slots=True)
class CaptureRecord:
    """What the session index keeps about one capture (the sidecar holds the rest)."""

    image: str  # file name inside the session folder
    sidecar: str
    time_utc: str
    stage: str
    blade: int | None
    location: str
    point: int | None  # index into the plan, None for an unplanned capture
    classification: str = "no_finding"

    def to_dict(self) -> dict[str, Any]:
        return {
            "image": self.image,
            "sidecar": self.sidecar,
            "time_utc": self.time_utc,
            "stage": self.stage,
            "blade": self.blade,
            "location": self.location,
            "point": self.point,
            "classification": self.classification,
        }

    @classmethod
    def from_dict(cls, d: Any, where: str, n_points: int) -> CaptureRecord:
        if not isinstance(d, dict):
            raise InspectionError(f"{where} = {d!r}: expected an object")
        for key in ("image", "sidecar"):
            name = _text(d, key, where, 255, required=True)
            if not _plain_name(name) or name.startswith("."):
                raise InspectionError(f"{where}.{key} = {name!r}: must be a plain file name")
        point = d.get("point")
        if point is not None and (
            isinstance(point, bool) or not isinstance(point, int) or not 0 <= point < n_points
        ):
            raise InspectionError(
                f"{where}.point = {point!r}: allowed None or integer [0, {n_points - 1}]"
            )
        blade = d.get("blade")
        return cls(
            image=d["image"],
            sidecar=d["sidecar"],
            time_utc=_text(d, "time_utc", where, 64),
            stage=_text(d, "stage", where, 40),
            blade=None if blade is None else _check_blade(blade),
            location=_choice(d.get("location"), f"{where}.location", LOCATIONS),
            point=point,
            classification=_choice(
                d.get("classification", "no_finding"), f"{where}.classification", CLASSIFICATIONS
            ),
        )


def _short(value: Any, limit: int = 80) -> str:
    """``repr`` cut to ``limit`` characters: error messages stay readable for hostile input."""
    text = reprlib.repr(value) if not isinstance(value, str) else repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _no_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number JSON allows")


def _bounded_int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_JSON_INT_DIGITS:
        raise ValueError(
            f"integer of {len(text.lstrip('-'))} digits: allowed at most {MAX_JSON_INT_DIGITS}"
        )
    return int(text)


def json_depth(data: Any, limit: int) -> int:
    """Nesting depth of parsed JSON, level by level without recursion; stops beyond ``limit``."""
    level = [data] if isinstance(data, dict | list) else []
    depth = 0
    while level and depth <= limit:
        depth += 1
        nxt: list = []
        for node in level:
            values = node.values() if isinstance(node, dict) else node
            nxt += [v for v in values if isinstance(v, dict | list)]
        level = nxt
    return depth


_TOO_DEEP = object()


def _read_json(path: Path, what: str, max_bytes: int) -> dict[str, Any]:
    """One JSON object from a file, refused with a clear reason when hostile or oversized.

    The size is checked before reading, so a huge file cannot exhaust memory; nesting beyond
    the parser's stack (100k ``[``) or beyond MAX_JSON_DEPTH is refused, so nothing later
    recurses into it; NaN/Infinity and integers of more than MAX_JSON_INT_DIGITS digits are
    refused by the parser itself.
    """
    try:
        size = path.stat().st_size
        if size > max_bytes:
            raise InspectionError(f"{what} {path}: {size} bytes, allowed at most {max_bytes} bytes")
        raw = path.read_bytes()
        text = raw.decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InspectionError(f"{what} {path}: cannot be read: {exc}") from exc
    try:
        data = json.loads(text, parse_constant=_no_constant, parse_int=_bounded_int)
    except RecursionError:
        data = _TOO_DEEP  # nested deeper than the parser's stack: refused as too deep below
    except ValueError as exc:
        raise InspectionError(f"{what} {path}: not valid JSON: {_short(str(exc), 200)}") from exc
    if data is _TOO_DEEP or json_depth(data, MAX_JSON_DEPTH) > MAX_JSON_DEPTH:
        raise InspectionError(
            f"{what} {path}: nested more than {MAX_JSON_DEPTH} levels deep, which no session "
            "file or sidecar does"
        )
    if not isinstance(data, dict):
        raise InspectionError(f"{what} {path}: expected a JSON object, got {type(data).__name__}")
    return data


def _dump(data: dict[str, Any]) -> bytes:
    return json.dumps(to_jsonable(data), indent=2, sort_keys=True, allow_nan=False).encode()


def read_sidecar(path: Path | str) -> dict[str, Any]:
    """A capture sidecar as a dict, with its image size and observation validated."""
    path = Path(path)
    data = _read_json(path, "sidecar", MAX_SIDECAR_BYTES)
    img = data.get("image")
    if not isinstance(img, dict):
        raise InspectionError(f"sidecar {path}: 'image' = {img!r}: expected an object")
    for key in ("width", "height"):
        v = img.get(key)
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 65535:
            raise InspectionError(f"sidecar {path}: image.{key} = {v!r}: allowed [1, 65535]")
    name = img.get("file")
    if not isinstance(name, str) or not _plain_name(name):
        raise InspectionError(f"sidecar {path}: image.file = {name!r}: must be a plain file name")
    try:
        obs = Observation.from_dict(data.get("observation", {}))
        for m in obs.marks:
            m.check_inside(img["width"], img["height"])
    except InspectionError as exc:
        raise InspectionError(f"sidecar {path}: {exc}") from None
    return data


def read_observation(sidecar_path: Path | str) -> Observation:
    return Observation.from_dict(read_sidecar(sidecar_path).get("observation", {}))


def write_observation(sidecar_path: Path | str, observation: Observation) -> dict[str, Any]:
    """Store ``observation`` in the sidecar (atomically); the PNG is never touched."""
    path = Path(sidecar_path)
    data = read_sidecar(path)
    for m in observation.marks:
        m.check_inside(data["image"]["width"], data["image"]["height"])
    data["observation"] = observation.to_dict()
    data["observation"]["time_utc"] = _now_iso()
    write_atomic(path, _dump(data))
    return data


MEASURED_S_TOLERANCE_MM = 0.5  # measured section length noise accepted beyond a bound
MEASURED_KAPPA_TOLERANCE = 0.05  # relative, beyond kappa_max


def saved_configuration(
    sidecar_path: Path | str, config: Config | None = None
) -> tuple[tuple[float, float, float], ...]:
    """The measured configuration stored with a capture (rows kappa 1/mm, phi rad, s mm).

    Validated: three sections in order, finite values, and with ``config`` each length within
    [s_min, s_max] and each curvature within kappa_max, so the console can send it as is.
    """
    path = Path(sidecar_path)
    data = _read_json(path, "sidecar", MAX_SIDECAR_BYTES)
    secs = data.get("sections")
    if not isinstance(secs, list) or len(secs) != len(SECTION_NAMES):
        raise InspectionError(f"sidecar {path}: 'sections' = {secs!r}: expected 3 sections")
    rows = []
    for i, (sec, name) in enumerate(zip(secs, SECTION_NAMES, strict=True)):
        where = f"sidecar {path}: sections[{i}]"
        if not isinstance(sec, dict) or sec.get("name") != name:
            raise InspectionError(f"{where} = {sec!r}: expected the {name} section")
        vals = []
        for key in ("kappa_per_mm", "phi_deg", "s_mm"):
            v = sec.get(key)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise InspectionError(f"{where}.{key} = {v!r}: expected a finite number")
            vals.append(float(v))
        kappa, phi_deg, s = vals
        if config is not None:
            sc = config.sections[i]
            # A measured configuration sits on its limits up to the measurement noise: accept
            # that much beyond a bound and clamp it; refuse anything further out.
            lo, hi = sc.s_min_mm - MEASURED_S_TOLERANCE_MM, sc.s_max_mm + MEASURED_S_TOLERANCE_MM
            if not lo <= s <= hi:
                raise InspectionError(
                    f"{where}.s_mm = {s}: out of range, allowed [{sc.s_min_mm}, {sc.s_max_mm}]"
                )
            s = min(max(s, sc.s_min_mm), sc.s_max_mm)
            if abs(kappa) > sc.kappa_max_per_mm * (1.0 + MEASURED_KAPPA_TOLERANCE):
                raise InspectionError(
                    f"{where}.kappa_per_mm = {kappa}: out of range, allowed "
                    f"[-{sc.kappa_max_per_mm}, {sc.kappa_max_per_mm}]"
                )
            kappa = math.copysign(min(abs(kappa), sc.kappa_max_per_mm), kappa)
        rows.append((kappa, math.radians(phi_deg), s))
    return tuple(rows)


def goto_saved_view(sidecar_path: Path | str, config: Config | None = None) -> GoToConfiguration:
    """The command that drives the robot back to the view a capture was taken from."""
    return GoToConfiguration(saved_configuration(sidecar_path, config))


# ----------------------------------------------------------------- simulation ground truth


@dataclass(frozen=True, slots=True)
class AutoLocation:
    """Stage/blade under the image centre, from the simulator scene."""

    stage_index: int
    stage: str  # the scene's stage name, e.g. "R1"
    blade: int
    location: str  # one of LOCATIONS, from where on the blade the centre ray lands
    span: float  # 0 hub .. 1 tip
    chord: float  # 0 LE .. 1 TE
    distance_mm: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "stage_index": self.stage_index,
            "stage": self.stage,
            "blade": self.blade,
            "location": self.location,
            "span": self.span,
            "chord": self.chord,
            "distance_mm": self.distance_mm,
        }


EDGE_BAND = 0.12  # fraction of chord/span counted as the edge / tip / platform


def locate_in_scene(scene: Any, tip_pose: np.ndarray) -> AutoLocation | None:
    """Which blade the camera (looking along +z of ``tip_pose``) has in the image centre.

    None when the centre ray meets the hub or casing first, or nothing. The face is PS when the
    camera is on the +normal side of the plate ([assumption]: the scene defines no rotation
    sense, so PS/SS is by convention).
    """
    pose = np.asarray(tip_pose, dtype=float)
    if pose.shape != (4, 4) or not np.isfinite(pose).all():
        raise InspectionError(f"tip_pose shape {pose.shape}: expected a finite 4x4 pose")
    origin, direction = pose[:3, 3], pose[:3, 2]
    hit = scene.blade_at_ray(origin, direction)
    if hit is None:
        return None
    span, chord = scene.blade_coords(hit.stage, hit.blade, hit.point)
    if chord <= EDGE_BAND:
        loc = "LE"
    elif chord >= 1 - EDGE_BAND:
        loc = "TE"
    elif span >= 1 - EDGE_BAND:
        loc = "tip"
    elif span <= EDGE_BAND:
        loc = "platform"
    else:
        k = scene.blade_id(hit.stage, hit.blade)
        side = (scene.to_engine(origin) - scene.blades.center[k]) @ scene.blades.normal[k]
        loc = "PS" if side >= 0 else "SS"
    return AutoLocation(
        hit.stage, scene.stages[hit.stage].name, hit.blade, loc, span, chord, hit.distance
    )


# ----------------------------------------------------------------- session


def _bounded_list(d: dict, key: str, limit: int) -> list:
    """``d[key]`` (default empty) checked to be a list of at most ``limit`` entries."""
    v = d.get(key, [])
    if not isinstance(v, list):
        raise InspectionError(f"{key} = {_short(v)}: expected a list")
    if len(v) > limit:
        raise InspectionError(f"{key}: {len(v)} entries, allowed at most {limit}")
    return v


def _now_iso() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds")


def _check_percent(v: Any) -> float | None:
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, int | float) or not 0 <= v <= 100:
        raise InspectionError(
            f"percent_inspected = {_short(v)}: allowed a number [0, 100] or None (not stated)"
        )
    return float(v)


@dataclass(frozen=True, slots=True)
class SessionInfo:
    """The fields an inspector enters when opening a session."""

    esn: str
    module: str
    stage: str = ""
    blade: int | None = None
    location: str = "LE"
    operator: str = ""
    plan: tuple[PlanPoint, ...] = ()
    engine_model: str = ""  # e.g. "V2500-A5"
    work_order: str = ""
    scope: str = ""  # what the task card asks to inspect
    percent_inspected: float | None = None  # of the component, as the inspector states it

    def __post_init__(self) -> None:
        _text({"esn": self.esn}, "esn", "session", 64, required=True)
        _text({"module": self.module}, "module", "session", 32, required=True)
        _text({"stage": self.stage}, "stage", "session", 40)
        _text({"operator": self.operator}, "operator", "session", 120)
        _text({"engine_model": self.engine_model}, "engine_model", "session", 64)
        _text({"work_order": self.work_order}, "work_order", "session", 64)
        _text({"scope": self.scope}, "scope", "session", 2000)
        _check_percent(self.percent_inspected)
        if self.blade is not None:
            _check_blade(self.blade)
        _choice(self.location, "session location", LOCATIONS)
        if not all(isinstance(p, PlanPoint) for p in self.plan):
            raise InspectionError(f"plan = {self.plan!r}: expected PlanPoint objects")


@dataclass
class Session:
    """One open session; every mutating call rewrites ``session.json`` atomically."""

    folder: Path
    info: SessionInfo
    created_utc: str
    captures: list[CaptureRecord] = field(default_factory=list)
    current_point: int | None = None
    closed: bool = False
    videos: list[str] = field(default_factory=list)  # recordings' file names, oldest first
    recovered: int = 0  # captures found on disk but missing from session.json (crash)
    skipped: list[str] = field(default_factory=list)  # why stray *.json files were not recovered

    # ----- persistence
    def to_dict(self) -> dict[str, Any]:
        i = self.info
        return {
            "version": SESSION_VERSION,
            "esn": i.esn,
            "module": i.module,
            "stage": i.stage,
            "blade": i.blade,
            "location": i.location,
            "operator": i.operator,
            "engine_model": i.engine_model,
            "work_order": i.work_order,
            "scope": i.scope,
            "percent_inspected": i.percent_inspected,
            "plan": [p.to_dict() for p in i.plan],
            "created_utc": self.created_utc,
            "updated_unix": time.time(),
            "current_point": self.current_point,
            "closed": self.closed,
            "captures": [c.to_dict() for c in self.captures],
            "videos": list(self.videos),
        }

    def save(self) -> None:
        write_atomic(self.folder / SESSION_FILE, _dump(self.to_dict()))

    @classmethod
    def load(cls, folder: Path | str) -> Session:
        """Read and validate ``session.json``; recover captures a crash left out of it."""
        folder = Path(folder)
        path = folder / SESSION_FILE
        d = _read_json(path, "session file", MAX_SESSION_BYTES)
        where = f"session file {path}"
        try:
            version = d.get("version")
            if isinstance(version, bool) or version not in SESSION_VERSIONS:
                raise InspectionError(
                    f"version = {_short(version)}: allowed {', '.join(map(str, SESSION_VERSIONS))}"
                )
            raw_plan = _bounded_list(d, "plan", MAX_PLAN_POINTS)
            plan = tuple(PlanPoint.from_dict(p, f"plan[{k}]") for k, p in enumerate(raw_plan))
            blade = d.get("blade")
            info = SessionInfo(
                esn=_text(d, "esn", "session", 64, required=True),
                module=_text(d, "module", "session", 32, required=True),
                stage=_text(d, "stage", "session", 40),
                blade=None if blade is None else _check_blade(blade),
                location=_choice(d.get("location", "LE"), "location", LOCATIONS),
                operator=_text(d, "operator", "session", 120),
                plan=plan,
                engine_model=_text(d, "engine_model", "session", 64),
                work_order=_text(d, "work_order", "session", 64),
                scope=_text(d, "scope", "session", 2000),
                percent_inspected=_check_percent(d.get("percent_inspected")),
            )
            raw_caps = _bounded_list(d, "captures", MAX_CAPTURES)
            caps = [
                CaptureRecord.from_dict(c, f"captures[{k}]", len(plan))
                for k, c in enumerate(raw_caps)
            ]
            cur = d.get("current_point")
            if cur is not None and (
                isinstance(cur, bool) or not isinstance(cur, int) or not 0 <= cur < len(plan)
            ):
                raise InspectionError(
                    f"current_point = {cur!r}: allowed None or [0, {len(plan) - 1}]"
                )
            closed = d.get("closed", False)
            if not isinstance(closed, bool):
                raise InspectionError(f"closed = {closed!r}: expected true or false")
            created = _text(d, "created_utc", "session", 64)
            videos = _bounded_list(d, "videos", MAX_VIDEOS)
            if not all(isinstance(v, str) and _plain_name(v) for v in videos):
                raise InspectionError(f"videos = {_short(videos)}: expected a list of file names")
        except InspectionError as exc:
            raise InspectionError(f"{where}: {exc}") from None
        session = cls(folder, info, created, caps, cur, closed, videos)
        session._recover()
        return session

    def _recover(self) -> None:
        """Add sidecars of this session that session.json does not list (crash after capture).

        Stray or hostile ``*.json`` files are left alone; why each was refused is kept in
        ``skipped``. Recovery never grows the session beyond MAX_CAPTURES.
        """
        known = {c.sidecar for c in self.captures}
        with os.scandir(self.folder) as entries:  # names, not Paths: 10x faster to sort
            names = sorted(
                e.name
                for e in entries
                if e.name.endswith(".json") and e.name != SESSION_FILE and e.name not in known
            )
        candidates = [self.folder / name for name in names]
        room = MAX_CAPTURES - len(self.captures)
        if len(candidates) > room:
            self.skipped.append(
                f"{self.folder}: {len(candidates)} unlisted *.json files, more than the "
                f"{room} captures the session may still hold (at most {MAX_CAPTURES}): "
                "none recovered"
            )
            return
        found = []
        for p in candidates:
            try:
                if p.stat().st_size == 0:
                    continue
                data = read_sidecar(p)
                ins = data["inspection"]
                if ins["session_created_utc"] != self.created_utc:
                    continue
                if not (self.folder / data["image"]["file"]).stat().st_size:
                    continue
                raw = {
                    "image": data["image"]["file"],
                    "sidecar": p.name,
                    "time_utc": data.get("time_utc", ""),
                    "stage": ins["stage"],
                    "blade": ins["blade"],
                    "location": ins["location"],
                    "point": ins.get("point"),
                    "classification": data.get("observation", {}).get(
                        "classification", "no_finding"
                    ),
                }
                found.append(CaptureRecord.from_dict(raw, p.name, len(self.plan)))
            except InspectionError as exc:
                self.skipped.append(str(exc))  # malformed or hostile: say why, leave it alone
                log.warning("not recovered: %s", exc)
            except (KeyError, TypeError, AttributeError, OSError):
                continue  # not ours or incomplete: leave the file alone
        if found:
            self.captures.extend(found)
            self.recovered = len(found)
            self.save()

    # ----- queries
    @property
    def plan(self) -> tuple[PlanPoint, ...]:
        return self.info.plan

    def point_captures(self, index: int) -> list[CaptureRecord]:
        return [c for c in self.captures if c.point == index]

    def visited(self) -> list[bool]:
        return [bool(self.point_captures(k)) for k in range(len(self.plan))]

    def target(self) -> tuple[str, int | None, str]:
        """(stage, blade, location) the next capture is named after: current point or session."""
        if self.current_point is not None:
            p = self.plan[self.current_point]
            return p.stage, p.blade, p.location
        return self.info.stage, self.info.blade, self.info.location

    def naming(self, auto: AutoLocation | None = None) -> tuple[str, int | None, str]:
        """(stage, blade, location) of the next capture; the scene's blade wins in simulation."""
        stage, blade, location = self.target()
        if auto is not None:
            stage, blade = auto.stage, auto.blade
            if self.current_point is None:
                location = auto.location
        return stage, blade, location

    def stem(self, auto: AutoLocation | None = None) -> str:
        return capture_stem(self.info.esn, self.info.module, *self.naming(auto))

    # ----- changes
    def set_current_point(self, index: int | None) -> None:
        if index is not None and (
            isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < len(self.plan)
        ):
            raise InspectionError(
                f"plan point = {index!r}: allowed None or [0, {len(self.plan) - 1}]"
            )
        self.current_point = index
        self.save()

    def capture(
        self,
        image: np.ndarray,
        snapshot: Any = None,
        *,
        scene: Any = None,
        camera: dict[str, Any] | None = None,
        extra: dict[str, Any] | None = None,
        naming: tuple[str, int | None, str] | None = None,
    ) -> CaptureRecord:
        """Save a frame with its sidecar under the session's naming; never overwrites.

        With ``scene`` (simulation) the stage and blade under the image centre are taken from
        the scene and the snapshot's tip pose; the plan point, if any, still sets the location.
        ``naming`` (stage, blade, location) overrides both: a blade survey knows the blade
        number from its count.
        """
        if self.closed:
            raise InspectionError(f"session {self.folder.name} is closed: reopen it to capture")
        if len(self.captures) >= MAX_CAPTURES:
            raise InspectionError(
                f"session {self.folder.name} holds {len(self.captures)} captures, allowed at "
                f"most {MAX_CAPTURES}: start a new session"
            )
        auto = None
        if naming is None and scene is not None and snapshot is not None:
            auto = locate_in_scene(scene, snapshot.tip_pose)
        stage, blade, location = naming if naming is not None else self.naming(auto)
        stem = capture_stem(self.info.esn, self.info.module, stage, blade, location)
        meta = {} if snapshot is None else sidecar_from_snapshot(snapshot)
        if snapshot is None:
            meta["time_utc"] = _now_iso()
            meta["warning"] = "no robot state"
        meta.update(extra or {})
        if camera is not None or "camera" not in meta:
            meta["camera"] = camera or {}
        meta["inspection"] = {
            "esn": self.info.esn,
            "module": self.info.module,
            "operator": self.info.operator,
            "session_folder": self.folder.name,
            "session_created_utc": self.created_utc,
            "stage": stage,
            "blade": blade,
            "location": location,
            "point": self.current_point,
            "plan_point": None
            if self.current_point is None
            else self.plan[self.current_point].to_dict(),
            "auto_location": None if auto is None else auto.to_dict(),
        }
        meta["observation"] = Observation().to_dict()
        try:
            cap = CaptureWriter(self.folder, prefix=stem).save(image, meta)
        except CaptureError as exc:
            raise InspectionError(str(exc)) from exc
        rec = CaptureRecord(
            image=cap.image_path.name,
            sidecar=cap.sidecar_path.name,
            time_utc=str(meta["time_utc"]),
            stage=stage,
            blade=blade,
            location=location,
            point=self.current_point,
        )
        self.captures.append(rec)
        self.save()
        return rec

    def set_observation(self, sidecar: str, observation: Observation) -> CaptureRecord:
        """Record the inspector's observation on one capture (sidecar and session index)."""
        for k, rec in enumerate(self.captures):
            if rec.sidecar == sidecar or rec.image == sidecar:
                write_observation(self.folder / rec.sidecar, observation)
                self.captures[k] = replace(rec, classification=observation.classification)
                self.save()
                return self.captures[k]
        raise InspectionError(f"capture {sidecar!r}: not in session {self.folder.name}")

    def set_blade(self, sidecar: str, blade: int | None) -> CaptureRecord:
        """Correct the blade of a capture (sidecar and index); file names stay as taken."""
        if blade is not None:
            _check_blade(blade)
        for k, rec in enumerate(self.captures):
            if rec.sidecar == sidecar or rec.image == sidecar:
                path = self.folder / rec.sidecar
                data = read_sidecar(path)
                ins = data.setdefault("inspection", {})
                if not isinstance(ins, dict):
                    raise InspectionError(f"sidecar {path}: 'inspection' is not an object")
                ins["blade"] = blade
                ins["blade_set_by_inspector"] = True
                write_atomic(path, _dump(data))
                self.captures[k] = replace(rec, blade=blade)
                self.save()
                return self.captures[k]
        raise InspectionError(f"capture {sidecar!r}: not in session {self.folder.name}")

    def refresh_observation(self, sidecar: str) -> None:
        """Re-read one sidecar's classification into the index (after an external edit)."""
        for k, rec in enumerate(self.captures):
            if rec.sidecar == sidecar or rec.image == sidecar:
                obs = read_observation(self.folder / rec.sidecar)
                self.captures[k] = replace(rec, classification=obs.classification)
                self.save()
                return
        raise InspectionError(f"capture {sidecar!r}: not in session {self.folder.name}")

    def add_video(self, path: Path | str) -> None:
        """List a finished recording (a file in the session folder) in the session."""
        path = Path(path)
        if path.parent.resolve() != self.folder.resolve() or not path.is_file():
            raise InspectionError(f"video {path}: not a file in session folder {self.folder}")
        self.videos.append(path.name)
        self.save()

    def close(self) -> None:
        self.closed = True
        self.save()

    def reopen(self) -> None:
        self.closed = False
        self.save()


@dataclass(frozen=True, slots=True)
class SessionSummary:
    folder: Path
    esn: str
    module: str
    created_utc: str
    updated_unix: float
    captures: int
    closed: bool


class SessionStore:
    """All sessions under one root folder (one sub-folder each)."""

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root)
        self.skipped: list[str] = []  # why folders were left out of the last list_sessions()

    def create(self, info: SessionInfo) -> Session:
        """A new session folder ``ESN_MODULE_<UTC stamp>`` with its session.json."""
        self.root.mkdir(parents=True, exist_ok=True)
        now = _dt.datetime.now(_dt.UTC)
        base = f"{sanitise(info.esn)}_{sanitise(info.module, 12)}_{now:%Y%m%dT%H%M%SZ}"
        for n in range(1000):
            folder = self.root / (base if n == 0 else f"{base}-{n}")
            try:
                folder.mkdir()
            except FileExistsError:
                continue
            session = Session(folder, info, now.isoformat(timespec="milliseconds"))
            session.save()
            return session
        raise InspectionError(f"no free session folder for {base} in {self.root}")

    def list_sessions(self) -> list[SessionSummary]:
        """Readable sessions, newest change first; unreadable folders are skipped, not touched."""
        out = []
        self.skipped = []
        if not self.root.is_dir():
            return out
        for sub in self.root.iterdir():
            path = sub / SESSION_FILE
            if not path.is_file():
                continue
            try:
                d = _read_json(path, "session file", MAX_SESSION_BYTES)
                updated = d.get("updated_unix")
                if not isinstance(updated, int | float):
                    updated = path.stat().st_mtime
                out.append(
                    SessionSummary(
                        sub,
                        str(d.get("esn", "")),
                        str(d.get("module", "")),
                        str(d.get("created_utc", "")),
                        float(updated),
                        len(d.get("captures", [])),
                        bool(d.get("closed", False)),
                    )
                )
            except (InspectionError, OSError, TypeError) as exc:
                self.skipped.append(str(exc))
                log.warning("session skipped: %s", exc)
                continue
        out.sort(key=lambda s: s.updated_unix, reverse=True)
        return out

    def open(self, folder: Path | str) -> Session:
        folder = Path(folder)
        if not folder.is_absolute() and not folder.exists():
            folder = self.root / folder
        return Session.load(folder)

    def reopen_last(self) -> Session | None:
        """The most recently changed session that was not closed (the one a crash left open)."""
        for s in self.list_sessions():
            if not s.closed:
                try:
                    return Session.load(s.folder)
                except InspectionError:
                    continue
        return None


__all__ = [
    "CLASSIFICATIONS",
    "DISPOSITIONS",
    "LOCATIONS",
    "MARK_KINDS",
    "MODULES",
    "AutoLocation",
    "CaptureRecord",
    "InspectionError",
    "Mark",
    "Observation",
    "PlanPoint",
    "Session",
    "SessionInfo",
    "SessionStore",
    "SessionSummary",
    "blade_label",
    "capture_stem",
    "classification_label",
    "goto_saved_view",
    "locate_in_scene",
    "read_observation",
    "read_sidecar",
    "sanitise",
    "saved_configuration",
    "write_observation",
]
