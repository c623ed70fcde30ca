"""The engine-model file: TOML, validated key by key (errors name key, value and allowed range).

Format (docs/simulator.md, "Engine model file"): ``name``, ``description``, ``[engine]``
(casing and hub), ``[port]``, and one ``[[stage]]`` per blade row. A stage may state its
``passage_gap_mm``: the loader recomputes it and refuses a file whose statement is wrong, so a
stated gap is always the model's. The simulator's scene files are engine-model files with
extra simulator-only tables (``surface``, ``defect``, ``sim``) that :func:`load_engine` skips.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

from ppcm_gui.core.resources import resource_path
from ppcm_gui.engine.model import STAGE_KINDS, EngineError, EngineModel, Port, Stage
from ppcm_gui.engine.passage import REFERENCE_DIAMETER_MM, passage_gap

SIMULATOR_TABLES = frozenset({"surface", "defect", "sim"})
_TOP_KEYS = {"name", "description", "engine", "port", "stage"}
_ENGINE_KEYS = {"casing_radius_mm", "hub_radius_mm", "hub_start_mm", "hub_end_mm"}
_PORT_KEYS = {"axial_mm", "angle_deg", "tilt_deg", "lean_deg", "diameter_mm", "standoff_mm"}
_STAGE_KEYS = {
    "name",
    "kind",
    "axial_mm",
    "blade_count",
    "hub_radius_mm",
    "tip_radius_mm",
    "chord_mm",
    "stagger_deg",
    "thickness_mm",
    "clocking_deg",
    "passage_gap_mm",
}
GAP_STATEMENT_TOL_MM = 0.05


def number(table: dict[str, Any], key: str, where: str, lo: float, hi: float) -> float:
    if key not in table:
        raise EngineError(f"{where}.{key}: missing key")
    v = table[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise EngineError(f"{where}.{key} = {v!r}: expected a number in [{lo}, {hi}]")
    if not lo <= v <= hi:
        raise EngineError(f"{where}.{key} = {v!r}: out of range, allowed [{lo}, {hi}]")
    return float(v)


def integer(table: dict[str, Any], key: str, where: str, lo: int, hi: int) -> int:
    if key not in table:
        raise EngineError(f"{where}.{key}: missing key")
    v = table[key]
    if isinstance(v, bool) or not isinstance(v, int):
        raise EngineError(f"{where}.{key} = {v!r}: expected an integer in [{lo}, {hi}]")
    if not lo <= v <= hi:
        raise EngineError(f"{where}.{key} = {v!r}: out of range, allowed [{lo}, {hi}]")
    return v


def choice(table: dict[str, Any], key: str, where: str, allowed: tuple[str, ...]) -> str:
    if key not in table:
        raise EngineError(f"{where}.{key}: missing key")
    v = table[key]
    if v not in allowed:
        raise EngineError(f"{where}.{key} = {v!r}: expected one of {', '.join(allowed)}")
    return str(v)


def no_unknown(t: dict[str, Any], where: str, allowed: set[str] | frozenset[str]) -> None:
    unknown = sorted(set(t) - set(allowed))
    if unknown:
        raise EngineError(
            f"{where}.{unknown[0]}: unknown key (value {t[unknown[0]]!r}); "
            f"allowed keys: {', '.join(sorted(allowed))}"
        )


def _table(data: dict[str, Any], key: str, allowed: set[str]) -> dict[str, Any]:
    t = data.get(key)
    if not isinstance(t, dict):
        raise EngineError(f"{key}: missing or not a table (got {t!r})")
    no_unknown(t, key, allowed)
    return t


def read_toml(
    name_or_path: str | Path, what: str = "engine model", folder: str = "scenes"
) -> tuple[Path, dict[str, Any]]:
    """A built-in file by name (``resources/<folder>/<name>.toml``) or a path, parsed."""
    p = Path(name_or_path)
    if p.suffix != ".toml" and p.parent == Path("."):
        try:
            p = resource_path(folder, f"{name_or_path}.toml")
        except FileNotFoundError as exc:
            raise EngineError(
                f"{what} {name_or_path!r}: no such built-in {what} (try 'compressor', "
                "'turbine' or a path to a .toml file)"
            ) from exc
    try:
        with open(p, "rb") as f:
            return p, tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise EngineError(f"{p}: not valid TOML: {exc}") from exc
    except OSError as exc:
        raise EngineError(f"{p}: cannot be read: {exc}") from exc


def engine_kwargs(
    data: dict[str, Any], extra_tables: frozenset[str] = frozenset()
) -> dict[str, Any]:
    """Validated keyword arguments of :class:`EngineModel` from a nested dict."""
    no_unknown(data, "<top level>", _TOP_KEYS | extra_tables)
    name = data.get("name", "engine")
    if not isinstance(name, str) or not name:
        raise EngineError(f"name = {name!r}: expected a non-empty string")
    eng = _table(data, "engine", _ENGINE_KEYS)
    rc = number(eng, "casing_radius_mm", "engine", 5.0, 2000.0)
    rh = number(eng, "hub_radius_mm", "engine", 0.0, rc)
    h0 = number(eng, "hub_start_mm", "engine", -1e4, 1e4)
    h1 = number(eng, "hub_end_mm", "engine", h0, 1e4)
    pt = _table(data, "port", _PORT_KEYS)
    port = Port(
        axial_mm=number(pt, "axial_mm", "port", -1e4, 1e4),
        angle_deg=number(pt, "angle_deg", "port", -360.0, 360.0),
        tilt_deg=number(pt, "tilt_deg", "port", -75.0, 75.0),
        diameter_mm=number(pt, "diameter_mm", "port", 1.0, rc),
        standoff_mm=number(pt, "standoff_mm", "port", 0.0, 1000.0) if "standoff_mm" in pt else 0.0,
        lean_deg=number(pt, "lean_deg", "port", -60.0, 60.0) if "lean_deg" in pt else 0.0,
    )
    raw_stages = data.get("stage")
    if not isinstance(raw_stages, list) or not raw_stages:
        raise EngineError(f"stage = {raw_stages!r}: expected at least one [[stage]] table")
    stages = [_stage(st, i, rh, rc) for i, st in enumerate(raw_stages)]
    return {
        "name": name,
        "description": str(data.get("description", "")),
        "casing_radius_mm": rc,
        "hub_radius_mm": rh,
        "hub_extent_mm": (h0, h1),
        "port": port,
        "stages": stages,
    }


def _stage(st: object, i: int, rh: float, rc: float) -> Stage:
    w = f"stage[{i}]"
    if not isinstance(st, dict):
        raise EngineError(f"{w} = {st!r}: expected a table")
    no_unknown(st, w, _STAGE_KEYS)
    sname = st.get("name", f"stage {i}")
    if not isinstance(sname, str) or not sname:
        raise EngineError(f"{w}.name = {sname!r}: expected a non-empty string")
    hub = number(st, "hub_radius_mm", w, rh, rc)
    stage = Stage(
        name=sname,
        kind=choice(st, "kind", w, STAGE_KINDS),
        axial_mm=number(st, "axial_mm", w, -1e4, 1e4),
        blade_count=integer(st, "blade_count", w, 1, 500),
        hub_radius_mm=hub,
        tip_radius_mm=number(st, "tip_radius_mm", w, hub, rc),
        chord_mm=number(st, "chord_mm", w, 0.5, 500.0),
        stagger_deg=number(st, "stagger_deg", w, 0.0, 80.0),
        thickness_mm=number(st, "thickness_mm", w, 0.05, 20.0),
        clocking_deg=(
            number(st, "clocking_deg", w, -360.0, 360.0) if "clocking_deg" in st else 0.0
        ),
    )
    if "passage_gap_mm" in st:
        stated = number(st, "passage_gap_mm", w, -1e3, 1e3)
        actual = passage_gap(stage, REFERENCE_DIAMETER_MM)
        if abs(stated - actual) > GAP_STATEMENT_TOL_MM:
            raise EngineError(
                f"{w}.passage_gap_mm = {stated!r}: the geometry gives {actual:.2f} mm (gap normal "
                f"to the blades at tip - {REFERENCE_DIAMETER_MM:g} mm); allowed "
                f"[{actual - GAP_STATEMENT_TOL_MM:.2f}, {actual + GAP_STATEMENT_TOL_MM:.2f}]"
            )
    return stage


def engine_from_dict(data: dict[str, Any]) -> EngineModel:
    """An engine model from a nested dict (simulator-only tables skipped, not validated)."""
    engine_only = {k: v for k, v in data.items() if k not in SIMULATOR_TABLES}
    return EngineModel(**engine_kwargs(engine_only))


def load_engine(name_or_path: str | Path) -> EngineModel:
    """An engine-model file: a built-in name (``compressor``, ``turbine``: the simulator's
    scenes) or a path. Errors name the file, the key, the value and the allowed range."""
    p, data = read_toml(name_or_path)
    try:
        return engine_from_dict(data)
    except EngineError as exc:
        raise EngineError(f"{p}: {exc}") from None
