"""Crash-safe, hardened session storage: session files and capture sidecars (no Qt).

Everything is written to a temp file and renamed (:func:`write_atomic`), so a crash leaves the
old or the new file, never a torn one. Everything read back is bounded before it is parsed
(size, nesting, number sizes, list lengths), so a hostile or corrupted file is refused with a
reason and cannot exhaust memory or recursion. After a crash, captures whose sidecars reached
the disk but not ``session.json`` are recovered from those sidecars.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ppcm_gui.core.atomic import write_atomic
from ppcm_gui.inspection.capture import to_jsonable
from ppcm_gui.inspection.fields import (
    InspectionError,
    bounded_list,
    check_blade,
    check_percent,
    choice,
    now_iso,
    plain_name,
    short,
    text,
)
from ppcm_gui.inspection.model import LOCATIONS, CaptureRecord, Observation, PlanPoint, SessionInfo

log = logging.getLogger(__name__)

SESSION_FILE = "session.json"
SESSION_VERSION = 2  # 2 added engine model, work order, scope, percent inspected
SESSION_VERSIONS = (1, 2)  # versions load() reads; fields a version lacks take defaults


# Bounds of what the console reads back. A real session has thousands of captures; these leave
# a wide margin above that and keep start-up time and memory bounded for a hostile file.
MAX_CAPTURES = 20000
MAX_PLAN_POINTS = 5000
MAX_VIDEOS = 5000
MAX_SESSION_BYTES = 16 * 1024 * 1024  # 20k captures take about 6 MB
MAX_SIDECAR_BYTES = 1024 * 1024  # a sidecar is about 5 kB
MAX_JSON_DEPTH = 32  # session files and sidecars nest 4 levels
MAX_JSON_INT_DIGITS = 30


def _no_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number JSON allows")


def _bounded_int(digits: str) -> int:
    if len(digits.lstrip("-")) > MAX_JSON_INT_DIGITS:
        raise ValueError(
            f"integer of {len(digits.lstrip('-'))} digits: allowed at most {MAX_JSON_INT_DIGITS}"
        )
    return int(digits)


def json_depth(data: Any, limit: int) -> int:
    """Nesting depth of parsed JSON, level by level without recursion; stops beyond ``limit``."""
    level = [data] if isinstance(data, dict | list) else []
    depth = 0
    while level and depth <= limit:
        depth += 1
        nxt: list[Any] = []
        for node in level:
            values = node.values() if isinstance(node, dict) else node
            nxt += [v for v in values if isinstance(v, dict | list)]
        level = nxt
    return depth


_TOO_DEEP = object()


def read_json(path: Path, what: str, max_bytes: int) -> dict[str, Any]:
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
        raise InspectionError(f"{what} {path}: not valid JSON: {short(str(exc), 200)}") from exc
    if data is _TOO_DEEP or json_depth(data, MAX_JSON_DEPTH) > MAX_JSON_DEPTH:
        raise InspectionError(
            f"{what} {path}: nested more than {MAX_JSON_DEPTH} levels deep, which no session "
            "file or sidecar does"
        )
    if not isinstance(data, dict):
        raise InspectionError(f"{what} {path}: expected a JSON object, got {type(data).__name__}")
    return data


def dump(data: dict[str, Any]) -> bytes:
    return json.dumps(to_jsonable(data), indent=2, sort_keys=True, allow_nan=False).encode()


def read_sidecar(path: Path | str) -> dict[str, Any]:
    """A capture sidecar as a dict, with its image size and observation validated."""
    path = Path(path)
    data = read_json(path, "sidecar", MAX_SIDECAR_BYTES)
    img = data.get("image")
    if not isinstance(img, dict):
        raise InspectionError(f"sidecar {path}: 'image' = {img!r}: expected an object")
    for key in ("width", "height"):
        v = img.get(key)
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 65535:
            raise InspectionError(f"sidecar {path}: image.{key} = {v!r}: allowed [1, 65535]")
    name = img.get("file")
    if not isinstance(name, str) or not plain_name(name):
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
    data["observation"]["time_utc"] = now_iso()
    write_atomic(path, dump(data))
    return data


def read_session_file(path: Path) -> dict[str, Any]:
    """``session.json`` as a dict, bounded to MAX_SESSION_BYTES (not yet validated)."""
    return read_json(path, "session file", MAX_SESSION_BYTES)


@dataclass(frozen=True, slots=True)
class SessionFile:
    """The validated content of one ``session.json``."""

    info: SessionInfo
    created_utc: str
    captures: list[CaptureRecord]
    current_point: int | None
    closed: bool
    videos: list[str]


def parse_session(d: dict[str, Any], where: str) -> SessionFile:
    """Validate a session file's dict, field by field; errors name ``where``, key and value."""
    try:
        version = d.get("version")
        if isinstance(version, bool) or version not in SESSION_VERSIONS:
            raise InspectionError(
                f"version = {short(version)}: allowed {', '.join(map(str, SESSION_VERSIONS))}"
            )
        raw_plan = bounded_list(d, "plan", MAX_PLAN_POINTS)
        plan = tuple(PlanPoint.from_dict(p, f"plan[{k}]") for k, p in enumerate(raw_plan))
        blade = d.get("blade")
        info = SessionInfo(
            esn=text(d, "esn", "session", 64, required=True),
            module=text(d, "module", "session", 32, required=True),
            stage=text(d, "stage", "session", 40),
            blade=None if blade is None else check_blade(blade),
            location=choice(d.get("location", "LE"), "location", LOCATIONS),
            operator=text(d, "operator", "session", 120),
            plan=plan,
            engine_model=text(d, "engine_model", "session", 64),
            work_order=text(d, "work_order", "session", 64),
            scope=text(d, "scope", "session", 2000),
            percent_inspected=check_percent(d.get("percent_inspected")),
        )
        raw_caps = bounded_list(d, "captures", MAX_CAPTURES)
        caps = [
            CaptureRecord.from_dict(c, f"captures[{k}]", len(plan)) for k, c in enumerate(raw_caps)
        ]
        cur = d.get("current_point")
        if cur is not None and (
            isinstance(cur, bool) or not isinstance(cur, int) or not 0 <= cur < len(plan)
        ):
            raise InspectionError(f"current_point = {cur!r}: allowed None or [0, {len(plan) - 1}]")
        closed = d.get("closed", False)
        if not isinstance(closed, bool):
            raise InspectionError(f"closed = {closed!r}: expected true or false")
        created = text(d, "created_utc", "session", 64)
        videos = bounded_list(d, "videos", MAX_VIDEOS)
        if not all(isinstance(v, str) and plain_name(v) for v in videos):
            raise InspectionError(f"videos = {short(videos)}: expected a list of file names")
    except InspectionError as exc:
        raise InspectionError(f"{where}: {exc}") from None
    return SessionFile(info, created, caps, cur, closed, videos)


def recover_captures(
    folder: Path, created_utc: str, known: set[str], n_points: int, room: int
) -> tuple[list[CaptureRecord], list[str]]:
    """Captures of this session (``created_utc``) on disk that ``known`` does not list.

    Stray or hostile ``*.json`` files are left alone; why each was refused is returned beside
    the records found. At most ``room`` captures are recovered (the session's capture bound).
    """
    skipped: list[str] = []
    with os.scandir(folder) as entries:  # names, not Paths: 10x faster to sort
        names = sorted(
            e.name
            for e in entries
            if e.name.endswith(".json") and e.name != SESSION_FILE and e.name not in known
        )
    candidates = [folder / name for name in names]
    if len(candidates) > room:
        skipped.append(
            f"{folder}: {len(candidates)} unlisted *.json files, more than the "
            f"{room} captures the session may still hold (at most {MAX_CAPTURES}): "
            "none recovered"
        )
        return [], skipped
    found = []
    for p in candidates:
        try:
            if p.stat().st_size == 0:
                continue
            data = read_sidecar(p)
            ins = data["inspection"]
            if ins["session_created_utc"] != created_utc:
                continue
            if not (folder / data["image"]["file"]).stat().st_size:
                continue
            raw = {
                "image": data["image"]["file"],
                "sidecar": p.name,
                "time_utc": data.get("time_utc", ""),
                "stage": ins["stage"],
                "blade": ins["blade"],
                "location": ins["location"],
                "point": ins.get("point"),
                "classification": data.get("observation", {}).get("classification", "no_finding"),
            }
            found.append(CaptureRecord.from_dict(raw, p.name, n_points))
        except InspectionError as exc:
            skipped.append(str(exc))  # malformed or hostile: say why, leave it alone
            log.warning("not recovered: %s", exc)
        except (KeyError, TypeError, AttributeError, OSError):
            continue  # not ours or incomplete: leave the file alone
    return found, skipped
