"""Input mappings: the TOML files that say which axis and button does what.

Mappings are TOML files (``resources/input/*.toml``, user overrides in
``<config dir>/ppcm-gui/input/``). Each axis role (bend, rotate, push_pull) has dead zone, expo
curve, scale and inversion; buttons select sections and trigger actions; an optional dead-man
button must be held for any motion. A bad mapping file is refused with its line and reason and
the built-in mappings stay in force. :func:`mapping_to_toml` writes one back (the editor).
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ppcm_gui.core.resources import resources_dir

AXIS_ROLES = ("bend", "rotate", "push_pull")
BUTTON_ACTIONS = (
    "select_proximal",
    "select_middle",
    "select_distal",
    "capture",
    "straighten",
    "emergency_stop",
    "mode_next",
)


class MappingError(ValueError):
    """A mapping file is invalid; ``line`` is 1-based or None when unknown."""

    def __init__(self, source: str, line: int | None, reason: str) -> None:
        where = f"{source}:{line}" if line else source
        super().__init__(f"{where}: {reason}")
        self.source, self.line, self.reason = source, line, reason


@dataclass(frozen=True, slots=True)
class AxisMapping:
    axis: int
    invert: bool = False
    dead_zone: float = 0.1
    expo: float = 0.0
    scale: float = 1.0

    def shape(self, raw: float) -> float:
        """Dead zone (rescaled so output starts at 0), expo blend, scale, inversion."""
        x = -raw if self.invert else raw
        mag = abs(x)
        if not math.isfinite(x) or mag <= self.dead_zone:
            return 0.0
        y = min(1.0, (mag - self.dead_zone) / (1.0 - self.dead_zone))
        y = (1.0 - self.expo) * y + self.expo * y**3
        return math.copysign(y * self.scale, x)


@dataclass(frozen=True, slots=True)
class Mapping:
    name: str
    match: tuple[str, ...]
    axes: dict[str, AxisMapping]
    buttons: dict[str, int]
    deadman_button: int | None
    source: str

    def matches(self, device_name: str) -> bool:
        low = device_name.lower()
        return any(m.lower() in low for m in self.match)


def _line_of(text: str, key: str, table: str | None = None) -> int | None:
    """1-based line where ``key`` is set (inside ``[table]`` when given)."""
    in_table = table is None
    for n, line in enumerate(text.splitlines(), 1):
        stripped = line.split("#", 1)[0].strip()
        header = re.fullmatch(r"\[\s*([^\]]+?)\s*\]", stripped)
        if header:
            in_table = table is None or header.group(1) == table
            if table is not None and header.group(1) == table and key == "":
                return n
            continue
        if in_table and re.match(rf"{re.escape(key)}\s*=", stripped):
            return n
    return None


def parse_mapping(text: str, source: str = "<mapping>") -> Mapping:
    """Validate a mapping file's text; raises :class:`MappingError` with line and reason."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        raise MappingError(
            source, int(m.group(1)) if m else None, f"not valid TOML: {exc}"
        ) from exc

    def fail(reason: str, key: str, table: str | None = None) -> MappingError:
        return MappingError(source, _line_of(text, key, table), reason)

    allowed_top = {"name", "match", "deadman_button", "axes", "buttons"}
    for key in data:
        if key not in allowed_top:
            raise fail(f"unknown key {key!r}; allowed: {', '.join(sorted(allowed_top))}", key)
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise fail("'name' must be a non-empty string", "name")
    match = data.get("match", [])
    if not isinstance(match, list) or not all(isinstance(m, str) for m in match):
        raise fail("'match' must be a list of strings", "match")
    deadman = data.get("deadman_button")
    if deadman is not None and (
        not isinstance(deadman, int) or isinstance(deadman, bool) or not 0 <= deadman < 64
    ):
        raise fail(
            f"deadman_button = {deadman!r}: expected a button index in [0, 63]", "deadman_button"
        )

    axes_raw = data.get("axes", {})
    if not isinstance(axes_raw, dict):
        raise fail("'axes' must be a table", "axes")
    axes: dict[str, AxisMapping] = {}
    for role, spec in axes_raw.items():
        table = f"axes.{role}"
        if role not in AXIS_ROLES:
            raise fail(f"unknown axis role {role!r}; allowed: {', '.join(AXIS_ROLES)}", "", table)
        if not isinstance(spec, dict):
            raise fail(f"[{table}] must be a table", role)
        axes[role] = _axis(spec, table, fail)

    buttons_raw = data.get("buttons", {})
    if not isinstance(buttons_raw, dict):
        raise fail("'buttons' must be a table", "buttons")
    buttons: dict[str, int] = {}
    for action, index in buttons_raw.items():
        if action not in BUTTON_ACTIONS:
            raise fail(
                f"unknown button action {action!r}; allowed: {', '.join(BUTTON_ACTIONS)}",
                action,
                "buttons",
            )
        if not isinstance(index, int) or isinstance(index, bool) or not 0 <= index < 64:
            raise fail(
                f"{action} = {index!r}: expected a button index in [0, 63]", action, "buttons"
            )
        if index == deadman:
            raise fail(f"{action} = {index}: that button is the dead-man button", action, "buttons")
        buttons[action] = index
    used: dict[int, str] = {}
    for role, ax in axes.items():
        if ax.axis in used:
            raise fail(
                f"axis {ax.axis} is mapped to both {used[ax.axis]} and {role}",
                "axis",
                f"axes.{role}",
            )
        used[ax.axis] = role
    return Mapping(name, tuple(match), axes, buttons, deadman, source)


def _axis(spec: dict[str, Any], table: str, fail: Callable[..., MappingError]) -> AxisMapping:
    limits = {"dead_zone": (0.0, 0.9), "expo": (0.0, 1.0), "scale": (-1.0, 1.0)}
    for key in spec:
        if key not in ("axis", "invert", *limits):
            raise fail(
                f"unknown key {key!r} in [{table}]; allowed: axis, invert, dead_zone, expo, scale",
                key,
                table,
            )
    axis = spec.get("axis")
    if not isinstance(axis, int) or isinstance(axis, bool) or not 0 <= axis < 32:
        raise fail(f"axis = {axis!r}: expected an axis index in [0, 31]", "axis", table)
    invert = spec.get("invert", False)
    if not isinstance(invert, bool):
        raise fail(f"invert = {invert!r}: expected true or false", "invert", table)
    values = {}
    for key, (lo, hi) in limits.items():
        value = spec.get(key, AxisMapping.__dataclass_fields__[key].default)
        if isinstance(value, bool) or not isinstance(value, int | float) or not lo <= value <= hi:
            raise fail(f"{key} = {value!r}: out of range, allowed [{lo}, {hi}]", key, table)
        values[key] = float(value)
    return AxisMapping(axis=axis, invert=invert, **values)


def load_mapping(path: Path) -> Mapping:
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MappingError(str(path), None, f"cannot be read: {exc}") from exc
    return parse_mapping(text, str(path))


def user_mapping_dir() -> Path:
    from ppcm_gui.core.paths import config_dir

    return config_dir() / "input"


def load_mappings(user_dir: Path | None = None) -> tuple[dict[str, Mapping], list[str]]:
    """Built-in mappings by file stem, with valid user files of the same stem (or new ones)
    replacing them; returns the mappings and the errors of refused user files."""
    mappings = {p.stem: load_mapping(p) for p in sorted((resources_dir() / "input").glob("*.toml"))}
    errors: list[str] = []
    folder = user_mapping_dir() if user_dir is None else user_dir
    if folder.is_dir():
        for path in sorted(folder.glob("*.toml")):
            try:
                mappings[path.stem] = load_mapping(path)
            except MappingError as exc:
                errors.append(f"{exc} (built-in mapping kept)")
    return mappings, errors


def mapping_for(device_name: str, mappings: dict[str, Mapping]) -> Mapping:
    """The mapping whose ``match`` names the device; else the generic one (empty ``match``)."""
    for mapping in mappings.values():
        if mapping.match and mapping.matches(device_name):
            return mapping
    for mapping in mappings.values():
        if not mapping.match:
            return mapping
    raise LookupError("no generic mapping (one with match = []) is installed")


def mapping_to_toml(mapping: Mapping) -> str:
    """TOML text of a mapping (round-trips through :func:`parse_mapping`)."""

    def q(text: str) -> str:
        out = []
        for ch in text:
            if ch in '"\\':
                out.append("\\" + ch)
            elif ord(ch) < 0x20 or ord(ch) == 0x7F:
                out.append(f"\\u{ord(ch):04x}")  # TOML forbids raw control characters
            else:
                out.append(ch)
        return '"' + "".join(out) + '"'

    lines = [f"name = {q(mapping.name)}", f"match = [{', '.join(q(m) for m in mapping.match)}]"]
    if mapping.deadman_button is not None:
        lines.append(f"deadman_button = {mapping.deadman_button}")
    for role in AXIS_ROLES:
        ax = mapping.axes.get(role)
        if ax is None:
            continue
        lines += [
            "",
            f"[axes.{role}]",
            f"axis = {ax.axis}",
            f"invert = {'true' if ax.invert else 'false'}",
            f"dead_zone = {ax.dead_zone!r}",
            f"expo = {ax.expo!r}",
            f"scale = {ax.scale!r}",
        ]
    lines += ["", "[buttons]"]
    lines += [f"{action} = {index}" for action, index in mapping.buttons.items()]
    return "\n".join(lines) + "\n"
