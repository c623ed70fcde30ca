"""The field checks every inspection record uses, and the one error they raise (no Qt).

Kept apart so the model, the storage and the naming modules share one wording for every
refusal ("key = value: allowed ..."), whatever file or form the value came from.
"""

from __future__ import annotations

import datetime as _dt
import re
import reprlib
from typing import Any

MAX_BLADE = 9999


class InspectionError(ValueError):
    """A session field, plan point, observation, sidecar or session file is invalid."""


def short(value: Any, limit: int = 80) -> str:
    """``repr`` cut to ``limit`` characters: error messages stay readable for hostile input."""
    text = reprlib.repr(value) if not isinstance(value, str) else repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def check_blade(blade: Any) -> int:
    if isinstance(blade, bool) or not isinstance(blade, int) or not 0 <= blade <= MAX_BLADE:
        raise InspectionError(f"blade = {short(blade)}: allowed integer [0, {MAX_BLADE}] or None")
    return blade


_SURROGATE = re.compile("[\ud800-\udfff]")


def text(
    d: dict[str, Any], key: str, where: str, max_len: int = 2000, required: bool = False
) -> str:
    """``d[key]`` (default "") checked to be valid text of at most ``max_len`` characters."""
    v = d.get(key, "")
    if not isinstance(v, str) or len(v) > max_len:
        raise InspectionError(f"{where}.{key} = {short(v)}: expected a string of at most {max_len}")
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


def plain_name(name: str) -> bool:
    """A file name with no directory part (string test: Path() costs 10 us a record)."""
    return bool(name) and name not in (".", "..") and not _PATH_CHARS.search(name)


def choice(value: Any, where: str, allowed: tuple[str, ...]) -> str:
    if value not in allowed:
        raise InspectionError(f"{where} = {short(value)}: allowed {', '.join(allowed)}")
    return str(value)  # one of ``allowed``: already a str


def bounded_list(d: dict[str, Any], key: str, limit: int) -> list[Any]:
    """``d[key]`` (default empty) checked to be a list of at most ``limit`` entries."""
    v = d.get(key, [])
    if not isinstance(v, list):
        raise InspectionError(f"{key} = {short(v)}: expected a list")
    if len(v) > limit:
        raise InspectionError(f"{key}: {len(v)} entries, allowed at most {limit}")
    return v


def check_percent(v: Any) -> float | None:
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, int | float) or not 0 <= v <= 100:
        raise InspectionError(
            f"percent_inspected = {short(v)}: allowed a number [0, 100] or None (not stated)"
        )
    return float(v)


def now_iso() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds")
