"""Robot and console parameters: loaded from TOML, validated, immutable.

The defaults live in ``resources/ppcm.toml`` (every value tagged [paper] or [assumption]).
A user file in the platform config directory is merged over them key by key. Any wrong key,
type or out-of-range value is refused with a :class:`ConfigError` that names the key, the value
and what is allowed, so a typo can never silently run the robot with a default.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_type_hints

from ppcm_gui.core.resources import resource_path

SECTION_NAMES = ("proximal", "middle", "distal")
USER_CONFIG_ENV = "PPCM_CONFIG"
COMPENSATION_MODES = ("group", "per_tendon")

# Hardware ratings of the robot, as shipped in resources/ppcm.toml: a user file may make the
# robot more careful (lower a "max", raise a "min") but never go beyond the rating. ``*`` stands
# for every section. Programmatic ``overrides`` (tests, the simulator) are not restricted.
HARDWARE_RATINGS: dict[str, str] = {
    "tendon.working_tension_max_n": "max",  # [paper] 65 N UHMWPE tendon in practical use
    "control.tension_ceiling_n": "max",  # the safe-stop threshold on that rating
    "drive.tendon_speed_max_mm_s": "max",  # winding unit
    "drive.tendon_accel_max_mm_s2": "max",
    "drive.ballscrew_speed_max_mm_s": "max",  # gripper d ballscrew
    "drive.ballscrew_accel_max_mm_s2": "max",
    "drive.ballscrew_travel_mm": "max",  # mechanical stroke
    "sections.*.s_max_mm": "max",  # [paper] Table II l_max
    "sections.*.s_min_mm": "min",  # [paper] Table II l_min
    "sections.*.bend_capability_deg": "max",  # [paper] Table II bend capability
    "sections.*.kappa_max_per_mm": "max",  # curvature limit of the tendons and backbone
}


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range."""


def _rng(lo: float, hi: float, *, length: int | None = None) -> Any:
    """Field metadata: allowed closed range (and list length) of a value."""
    return field(metadata={"range": (lo, hi), "length": length})


def _meta() -> Any:
    """A required field without a range (a choice or a flag, checked by its own rule)."""
    return field(metadata={})


@dataclass(frozen=True)
class GeometryConfig:
    disk_outer_diameter_mm: float = _rng(1.0, 50.0)
    disk_height_mm: float = _rng(0.1, 20.0)
    tendon_hole_diameter_mm: float = _rng(0.05, 5.0)
    tendon_pitch_radius_mm: float = _rng(0.1, 25.0)
    hole_angles_deg: tuple[float, ...] = _rng(-360.0, 360.0, length=9)


@dataclass(frozen=True)
class TendonConfig:
    diameter_mm: float = _rng(0.01, 5.0)
    test_length_mm: float = _rng(1.0, 1e5)
    test_load_n: float = _rng(0.01, 1e4)
    test_elongation_percent: float = _rng(1e-4, 50.0)
    working_tension_max_n: float = _rng(0.1, 1e4)
    drive_path_length_mm: float = _rng(0.0, 1e5)

    @property
    def axial_stiffness_n(self) -> float:
        """EA from the paper's tension test: load / strain."""
        return self.test_load_n / (self.test_elongation_percent / 100.0)


@dataclass(frozen=True)
class BackboneConfig:
    youngs_modulus_gpa: float = _rng(1.0, 400.0)
    spring_bending_stiffness_nmm2: float = _rng(0.0, 1e6)


@dataclass(frozen=True)
class SectionConfig:
    n_segments: int = _rng(1, 200)
    s_min_mm: float = _rng(1.0, 2000.0)
    s_max_mm: float = _rng(1.0, 2000.0)
    bend_capability_deg: float = _rng(1.0, 360.0)
    kappa_max_per_mm: float = _rng(1e-4, 1.0)
    tube_inner_diameter_mm: float = _rng(0.0, 20.0)
    tube_outer_diameter_mm: float = _rng(0.01, 20.0)
    tube_length_mm: float = _rng(1.0, 1e4)
    tube_mass_g: float = _rng(0.0, 1e4)
    disk_tube_hole_mm: float = _rng(0.01, 20.0)
    disk_mass_g: float = _rng(0.0, 1e3)
    section_mass_g: float = _rng(0.0, 1e4)
    name: str = ""


@dataclass(frozen=True)
class SectionsConfig:
    proximal: SectionConfig
    middle: SectionConfig
    distal: SectionConfig

    def __iter__(self) -> Iterator[SectionConfig]:
        return iter((self.proximal, self.middle, self.distal))

    def __getitem__(self, index: int) -> SectionConfig:
        return (self.proximal, self.middle, self.distal)[index]

    def __len__(self) -> int:
        return 3


@dataclass(frozen=True)
class DriveConfig:
    tendon_speed_max_mm_s: float = _rng(0.01, 1000.0)
    tendon_accel_max_mm_s2: float = _rng(0.01, 1e5)
    ballscrew_speed_max_mm_s: float = _rng(0.01, 1000.0)
    ballscrew_accel_max_mm_s2: float = _rng(0.01, 1e5)
    ballscrew_travel_mm: float = _rng(1.0, 5000.0)
    area_bounds_mm: tuple[float, ...] = _rng(0.0, 5000.0, length=4)
    area_stroke_mm: float = _rng(1.0, 5000.0)
    gripper_close_time_s: float = _rng(0.0, 10.0)
    gripper_open_time_s: float = _rng(0.0, 10.0)
    supply_pressure_mpa: float = _rng(0.01, 10.0)
    min_hold_pressure_mpa: float = _rng(0.0, 10.0)


@dataclass(frozen=True)
class ControlConfig:
    rate_hz: float = _rng(10.0, 5000.0)
    snapshot_rate_hz: float = _rng(1.0, 240.0)
    tension_ref_n: float = _rng(0.0, 100.0)
    kp_mm_s_per_n: float = _rng(0.0, 100.0)
    ki_mm_s_per_n_s: float = _rng(0.0, 1000.0)
    kd_mm_per_n: float = _rng(0.0, 100.0)
    derivative_filter_hz: float = _rng(0.1, 2500.0)
    integral_limit_mm_s: float = _rng(0.0, 1000.0)
    tension_ceiling_n: float = _rng(0.1, 1e4)
    slack_threshold_n: float = _rng(0.0, 100.0)
    break_detect_time_s: float = _rng(0.001, 10.0)
    kappa_rate_max_per_mm_s: float = _rng(1e-6, 1.0)
    phi_rate_max_deg_s: float = _rng(0.01, 3600.0)
    s_rate_max_mm_s: float = _rng(0.01, 1000.0)
    link_timeout_s: float = _rng(0.001, 10.0)
    deadline_miss_limit: int = _rng(1, 100000)
    compensation_mode: str = _meta()  # one of COMPENSATION_MODES
    config_loop_gain_per_s: float = _rng(0.0, 100.0)
    straight_kappa_per_mm: float = _rng(0.0, 0.1)
    limit_fault_margin: float = _rng(0.0, 1.0)
    stretch_rate_gain: float = _rng(0.0, 1.0)
    compliance_feedforward_gain: float = _rng(0.0, 2.0)
    realtime: bool = _meta()  # SCHED_FIFO, locked memory, GC in slack (control process)


@dataclass(frozen=True)
class CanConfig:
    interface: str = field(metadata={})
    channel: str = field(metadata={})
    bitrate: int = _rng(10_000, 8_000_000)


@dataclass(frozen=True)
class SimConfig:
    """Simulator plant parameters (devices/sim/plant.py); see docs/simulator.md."""

    tension_noise_std_n: float = _rng(0.0, 10.0)
    tension_offset_max_n: float = _rng(0.0, 10.0)
    powerup_slack_mm: tuple[float, ...] = _rng(0.0, 100.0, length=2)
    tube_friction_n: float = _rng(0.0, 1e4)
    tube_slip_damping_n_s_per_mm: float = _rng(0.01, 1e5)
    pressure_decay_time_s: float = _rng(0.001, 100.0)
    capstan_mu: float = _rng(0.0, 2.0)
    capstan_wrap_angle_deg: float = _rng(0.0, 3600.0)
    gravity_m_s2: float = _rng(0.0, 20.0)
    newton_iterations_per_step: int = _rng(1, 100)
    scene: str = _meta()  # "none" or a scene the plant touches (metal14)


@dataclass(frozen=True)
class GuardConfig:
    """Clearance guard of the control process (control/clearance_guard.py, metal14)."""

    engine_model: str = field(metadata={})  # "none", a built-in engine model or a file path
    margin_mm: float = _rng(0.1, 100.0)
    stop_gap_mm: float = _rng(0.0, 50.0)
    approach_speed_max_mm_s: float = _rng(0.1, 1000.0)
    evaluate_every_ticks: int = _rng(1, 100)


@dataclass(frozen=True)
class Config:
    geometry: GeometryConfig
    tendon: TendonConfig
    backbone: BackboneConfig
    sections: SectionsConfig
    drive: DriveConfig
    control: ControlConfig
    can: CanConfig
    sim: SimConfig
    guard: GuardConfig


def default_config_path() -> Path:
    return resource_path("ppcm.toml")


def _rating_keys() -> list[tuple[str, ...]]:
    out: list[tuple[str, ...]] = []
    for key in HARDWARE_RATINGS:
        parts = tuple(key.split("."))
        if parts[1] == "*":
            out += [(parts[0], name, parts[2]) for name in SECTION_NAMES]
        else:
            out.append(parts)
    return out


def _range_of(parts: tuple[str, ...]) -> tuple[float, float]:
    cls = {
        "tendon": TendonConfig,
        "control": ControlConfig,
        "drive": DriveConfig,
        "sections": SectionConfig,
    }[parts[0]]
    lo, hi = next(f for f in dataclasses.fields(cls) if f.name == parts[-1]).metadata["range"]
    return float(lo), float(hi)


def check_ratings(defaults: dict[str, Any], user: dict[str, Any], source: Path | str) -> None:
    """Refuse a user file that raises a hardware rating above the shipped value (or a minimum
    below it), naming the key, the value and the allowed range."""
    for parts in _rating_keys():
        d: Any = defaults
        u: Any = user
        for p in parts:
            d = d.get(p) if isinstance(d, dict) else None
            u = u.get(p) if isinstance(u, dict) else None
        if isinstance(u, bool) or not isinstance(u, int | float) or not isinstance(d, int | float):
            continue  # absent, or a type error the full validation reports
        key = ".".join(parts)
        lo, hi = _range_of(parts)
        kind = HARDWARE_RATINGS[key if parts[0] != "sections" else f"sections.*.{parts[-1]}"]
        if kind == "max" and u > d:
            raise ConfigError(
                f"{source}: {key} = {u!r}: a hardware rating ({d:g} in {default_config_path()}); "
                f"a user file may lower it, never raise it: allowed [{lo:g}, {d:g}]"
            )
        if kind == "min" and u < d:
            raise ConfigError(
                f"{source}: {key} = {u!r}: a hardware rating ({d:g} in {default_config_path()}); "
                f"a user file may raise it, never lower it: allowed [{d:g}, {hi:g}]"
            )


def user_config_path() -> Path:
    """The user override file: ``$PPCM_CONFIG`` or ``<config dir>/ppcm-gui/ppcm.toml``."""
    env = os.environ.get(USER_CONFIG_ENV)
    if env:
        return Path(env)
    from ppcm_gui.core.paths import config_dir

    return config_dir() / "ppcm.toml"


def load_config(
    user_file: Path | str | None = None,
    *,
    use_user_file: bool = True,
    overrides: dict[str, Any] | None = None,
) -> Config:
    """Defaults, then the user file (if present), then ``overrides`` (a nested dict), validated.

    ``user_file=None`` means ``$PPCM_CONFIG`` or the platform location; a missing file at the
    platform location is not an error, but a missing explicit or ``$PPCM_CONFIG`` file is, and
    so is an unreadable or invalid one, or one that raises a hardware rating.
    """
    data = _read_toml(default_config_path())
    if use_user_file:
        path = Path(user_file) if user_file is not None else user_config_path()
        env = os.environ.get(USER_CONFIG_ENV)
        if path.exists():
            user = _read_toml(path)
            check_ratings(data, user, path)
            data = merge(data, user)
        elif user_file is not None:
            raise ConfigError(f"user config file {path} does not exist")
        elif env:
            raise ConfigError(
                f"{USER_CONFIG_ENV}={env}: config file {path} does not exist "
                f"(point {USER_CONFIG_ENV} to a config file, or unset it for the defaults)"
            )
    if overrides:
        data = merge(data, overrides)
    return config_from_dict(data)


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text: {exc}") from exc
    except OSError as exc:
        raise ConfigError(f"{path}: cannot be read: {exc}") from exc


def merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """Recursive dict merge: tables merge, everything else is replaced."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def config_from_dict(data: dict[str, Any]) -> Config:
    """Validate a nested dict (as read from TOML) into a :class:`Config`."""
    if not isinstance(data, dict):
        raise ConfigError(f"configuration must be a table, got {type(data).__name__}")
    cfg: Config = _build(Config, data, "")
    _check_relations(cfg)
    return cfg


def _build(cls: type, data: Any, prefix: str) -> Any:
    where = prefix.rstrip(".") or "<top level>"
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a table, got {data!r}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name != "name"}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"{prefix}{unknown[0]}: unknown key (value {data[unknown[0]]!r}); "
            f"allowed keys in {where}: {', '.join(sorted(fields))}"
        )
    missing = sorted(set(fields) - set(data))
    if missing:
        raise ConfigError(f"{prefix}{missing[0]}: missing key in {where}")
    values: dict[str, Any] = {}
    for name, f in fields.items():
        key = prefix + name
        hint = hints[name]
        if isinstance(hint, type) and dataclasses.is_dataclass(hint):
            if hint is SectionConfig:
                values[name] = dataclasses.replace(_build(hint, data[name], key + "."), name=name)
            else:
                values[name] = _build(hint, data[name], key + ".")
        else:
            values[name] = _convert(key, data[name], hint, f.metadata)
    return cls(**values)


def _convert(key: str, value: Any, hint: Any, meta: Any) -> Any:
    lo, hi = meta.get("range", (None, None))
    bounds = f"[{lo}, {hi}]"
    if hint is str:
        if not isinstance(value, str) or not value:
            raise ConfigError(f"{key} = {value!r}: expected a non-empty string")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} = {value!r}: expected true or false")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} = {value!r}: expected an integer in {bounds}")
        if not lo <= value <= hi:
            raise ConfigError(f"{key} = {value!r}: out of range, allowed {bounds}")
        return value
    if hint is float:
        return _number(key, value, lo, hi)
    if hint == tuple[float, ...]:
        length = meta.get("length")
        if not isinstance(value, list) or (length is not None and len(value) != length):
            raise ConfigError(f"{key} = {value!r}: expected a list of {length} numbers in {bounds}")
        return tuple(_number(f"{key}[{i}]", v, lo, hi) for i, v in enumerate(value))
    raise TypeError(f"unsupported config type {hint} for {key}")  # pragma: no cover


def check_control_value(key: str, value: Any) -> Any:
    """One ``[control]`` value checked like a config file (key, type, range), e.g. by scripts.

    Cross-field rules (tension_ref_n below tension_ceiling_n, ...) need a whole config and are
    checked when the change is applied.
    """
    fields = {f.name: f for f in dataclasses.fields(ControlConfig)}
    if key not in fields:
        raise ConfigError(
            f"control.{key}: unknown key (value {value!r}); allowed keys: "
            f"{', '.join(sorted(fields))}"
        )
    if key == "compensation_mode" and value not in COMPENSATION_MODES:
        raise ConfigError(
            f"control.compensation_mode = {value!r}: allowed "
            f"{', '.join(repr(m) for m in COMPENSATION_MODES)}"
        )
    hint = get_type_hints(ControlConfig)[key]
    return _convert(f"control.{key}", value, hint, fields[key].metadata)


def _number(key: str, value: Any, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{key} = {value!r}: expected a number in [{lo}, {hi}]")
    number = float(value)
    if not math.isfinite(number) or not lo <= number <= hi:
        raise ConfigError(f"{key} = {number!r}: out of range, allowed [{lo}, {hi}]")
    return number


def _check_relations(cfg: Config) -> None:
    """Cross-field rules: what no single range can say."""
    if cfg.guard.stop_gap_mm >= cfg.guard.margin_mm:
        raise ConfigError(
            f"guard.stop_gap_mm = {cfg.guard.stop_gap_mm}: must be below guard.margin_mm = "
            f"{cfg.guard.margin_mm}"
        )
    g = cfg.geometry
    if g.tendon_pitch_radius_mm + g.tendon_hole_diameter_mm / 2 >= g.disk_outer_diameter_mm / 2:
        raise ConfigError(
            f"geometry.tendon_pitch_radius_mm = {g.tendon_pitch_radius_mm}: tendon holes must lie "
            f"inside the disk, allowed < "
            f"{g.disk_outer_diameter_mm / 2 - g.tendon_hole_diameter_mm / 2}"
        )
    for sec in cfg.sections:
        key = f"sections.{sec.name}"
        if sec.s_max_mm <= sec.s_min_mm:
            raise ConfigError(
                f"{key}.s_max_mm = {sec.s_max_mm}: must exceed s_min_mm = {sec.s_min_mm}"
            )
        disks = sec.n_segments * g.disk_height_mm
        if disks >= sec.s_min_mm:
            raise ConfigError(
                f"{key}.n_segments = {sec.n_segments}: {sec.n_segments} disks of "
                f"{g.disk_height_mm} mm do not fit in s_min_mm = {sec.s_min_mm}, "
                f"allowed n_segments < {sec.s_min_mm / g.disk_height_mm:g}"
            )
        if sec.tube_inner_diameter_mm >= sec.tube_outer_diameter_mm:
            raise ConfigError(
                f"{key}.tube_inner_diameter_mm = {sec.tube_inner_diameter_mm}: must be smaller "
                f"than tube_outer_diameter_mm = {sec.tube_outer_diameter_mm}"
            )
    d = cfg.drive
    if (
        list(d.area_bounds_mm) != sorted(d.area_bounds_mm)
        or d.area_bounds_mm[-1] > d.ballscrew_travel_mm
    ):
        raise ConfigError(
            f"drive.area_bounds_mm = {list(d.area_bounds_mm)}: must increase and end within "
            f"ballscrew_travel_mm = {d.ballscrew_travel_mm}"
        )
    widths = [b - a for a, b in zip(d.area_bounds_mm, d.area_bounds_mm[1:], strict=False)]
    if d.area_stroke_mm > min(widths):
        raise ConfigError(
            f"drive.area_stroke_mm = {d.area_stroke_mm}: out of range, allowed <= {min(widths)} "
            "(the narrowest area)"
        )
    if d.min_hold_pressure_mpa >= d.supply_pressure_mpa:
        raise ConfigError(
            f"drive.min_hold_pressure_mpa = {d.min_hold_pressure_mpa}: must be below "
            f"supply_pressure_mpa = {d.supply_pressure_mpa}"
        )
    c = cfg.control
    if c.tension_ref_n >= c.tension_ceiling_n:
        raise ConfigError(
            f"control.tension_ref_n = {c.tension_ref_n}: must be below tension_ceiling_n = "
            f"{c.tension_ceiling_n}"
        )
    if c.tension_ceiling_n > cfg.tendon.working_tension_max_n:
        raise ConfigError(
            f"control.tension_ceiling_n = {c.tension_ceiling_n}: out of range, allowed <= "
            f"tendon.working_tension_max_n = {cfg.tendon.working_tension_max_n}"
        )
    if c.compensation_mode not in COMPENSATION_MODES:
        raise ConfigError(
            f"control.compensation_mode = {c.compensation_mode!r}: allowed "
            f"{', '.join(repr(m) for m in COMPENSATION_MODES)}"
        )
    lo, hi = cfg.sim.powerup_slack_mm
    if lo > hi:
        raise ConfigError(f"sim.powerup_slack_mm = {[lo, hi]}: must be [min, max] with min <= max")
    if c.snapshot_rate_hz > c.rate_hz:
        raise ConfigError(
            f"control.snapshot_rate_hz = {c.snapshot_rate_hz}: out of range, allowed <= "
            f"control.rate_hz = {c.rate_hz}"
        )
