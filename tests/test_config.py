"""Configuration: defaults match the paper, every bad value is refused with key, value, range."""

from __future__ import annotations

import copy
import math
import re
import tomllib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.core.config import (
    ConfigError,
    config_from_dict,
    default_config_path,
    load_config,
    user_config_path,
)


@pytest.fixture
def raw() -> dict:
    with open(default_config_path(), "rb") as f:
        return tomllib.load(f)


def test_defaults_carry_table_ii(raw):
    cfg = load_config(use_user_file=False)
    lengths = [(s.s_min_mm, s.s_max_mm) for s in cfg.sections]
    assert lengths == [(38.0, 162.0), (44.0, 158.0), (78.0, 182.0)]
    assert [s.bend_capability_deg for s in cfg.sections] == [75.0, 75.0, 85.0]
    assert [s.tube_outer_diameter_mm for s in cfg.sections] == [1.44, 1.17, 0.90]
    assert [s.tube_inner_diameter_mm for s in cfg.sections] == [1.32, 1.05, 0.56]
    assert [s.tube_length_mm for s in cfg.sections] == [380.0, 678.0, 975.0]
    assert cfg.geometry.disk_outer_diameter_mm == 8.0
    assert cfg.geometry.disk_height_mm == 3.0
    assert cfg.tendon.diameter_mm == 0.3
    assert cfg.tendon.working_tension_max_n == 65.0
    assert cfg.control.tension_ceiling_n == 65.0
    # EA from the tension test: 4 kg gives 1.408 % strain.
    assert cfg.tendon.axial_stiffness_n == pytest.approx(4 * 9.80665 / 0.01408, rel=1e-4)
    # Whole-manipulator figures of Table II follow from the sections.
    assert sum(lo for lo, _ in lengths) == 160.0
    assert sum(hi for _, hi in lengths) == 502.0
    assert [s.name for s in cfg.sections] == ["proximal", "middle", "distal"]
    # Optional simulator effects are off by default.
    assert cfg.sim.capstan_mu == 0.0 and cfg.sim.gravity_m_s2 == 0.0
    assert cfg.control.compensation_mode == "group"


def test_every_value_is_tagged_paper_or_assumption():
    """The defaults file says, for each number, whether it is the paper's or ours."""
    text = default_config_path().read_text()
    for n, line in enumerate(text.splitlines(), 1):
        code = line.split("#", 1)[0]
        if "=" in code and not code.strip().startswith("["):
            assert "[paper]" in line or "[assumption]" in line, f"line {n} untagged: {line}"


def test_unknown_key_is_named_with_allowed_keys(raw):
    raw["control"]["kp_typo"] = 1.0
    with pytest.raises(ConfigError) as err:
        config_from_dict(raw)
    msg = str(err.value)
    assert "control.kp_typo" in msg and "1.0" in msg and "kp_mm_s_per_n" in msg


def test_out_of_range_names_key_value_and_range(raw):
    raw["control"]["rate_hz"] = 1e6
    with pytest.raises(
        ConfigError, match=r"control\.rate_hz = 1000000\.0: out of range, allowed \[10"
    ):
        config_from_dict(raw)


@pytest.mark.parametrize(
    ("path", "value", "pattern"),
    [
        (
            ("sections", "distal", "n_segments"),
            2.5,
            r"sections\.distal\.n_segments = 2\.5: expected an integer",
        ),
        (("sections", "distal", "n_segments"), True, r"expected an integer"),
        (("control", "tension_ref_n"), "5 N", r"control\.tension_ref_n = '5 N': expected a number"),
        (("control", "tension_ref_n"), math.nan, r"out of range"),
        (("geometry", "hole_angles_deg"), [0.0] * 8, r"geometry\.hole_angles_deg = .*list of 9"),
        (("can", "interface"), "", r"can\.interface = '': expected a non-empty string"),
        (("sections", "proximal"), 3, r"sections\.proximal: expected a table"),
    ],
)
def test_wrong_types_are_refused(raw, path, value, pattern):
    node = raw
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    with pytest.raises(ConfigError, match=pattern):
        config_from_dict(raw)


def test_missing_key_is_named(raw):
    del raw["drive"]["area_stroke_mm"]
    with pytest.raises(ConfigError, match=r"drive\.area_stroke_mm: missing key"):
        config_from_dict(raw)


@pytest.mark.parametrize(
    ("mutate", "pattern"),
    [
        (
            lambda r: r["sections"]["middle"].update(s_max_mm=40.0),
            r"sections\.middle\.s_max_mm = 40\.0",
        ),
        (
            lambda r: r["sections"]["proximal"].update(n_segments=13),
            r"do not fit .* n_segments < 12\.6",
        ),
        (lambda r: r["geometry"].update(tendon_pitch_radius_mm=3.6), r"inside the disk"),
        (lambda r: r["control"].update(tension_ref_n=70.0), r"tension_ref_n = 70\.0"),
        (lambda r: r["control"].update(tension_ceiling_n=80.0), r"allowed <= tendon"),
        (lambda r: r["drive"].update(area_bounds_mm=[0, 200, 100, 300]), r"must increase"),
        (lambda r: r["drive"].update(area_stroke_mm=150.0), r"narrowest area"),
        (lambda r: r["drive"].update(min_hold_pressure_mpa=0.7), r"below supply"),
        (lambda r: r["sections"]["distal"].update(tube_inner_diameter_mm=1.0), r"smaller than"),
        (
            lambda r: r["sim"].update(powerup_slack_mm=[3.0, 0.5]),
            r"sim\.powerup_slack_mm = \[3\.0, 0\.5\]",
        ),
        (
            lambda r: r["control"].update(compensation_mode="pid"),
            r"compensation_mode = 'pid': allowed",
        ),
    ],
)
def test_cross_field_rules(raw, mutate, pattern):
    mutate(raw)
    with pytest.raises(ConfigError, match=pattern):
        config_from_dict(raw)


def test_user_file_merges_over_defaults(tmp_path):
    user = tmp_path / "ppcm.toml"
    user.write_text(
        "[control]\ntension_ref_n = 7.5\n[can]\ninterface = 'socketcan'\nchannel = 'can0'\n"
    )
    cfg = load_config(user)
    assert cfg.control.tension_ref_n == 7.5
    assert cfg.can.interface == "socketcan" and cfg.can.channel == "can0"
    assert cfg.control.rate_hz == 500.0  # untouched defaults stay


def test_user_file_from_environment(tmp_path, monkeypatch):
    user = tmp_path / "mine.toml"
    user.write_text("[control]\nrate_hz = 250.0\n")
    monkeypatch.setenv("PPCM_CONFIG", str(user))
    assert user_config_path() == user
    assert load_config().control.rate_hz == 250.0


def test_missing_platform_user_file_is_fine_but_explicit_one_is_not(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path))
    monkeypatch.delenv("PPCM_CONFIG", raising=False)
    assert load_config().control.rate_hz == 500.0
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "nope.toml")


def test_invalid_user_file_is_refused_with_its_path(tmp_path):
    user = tmp_path / "bad.toml"
    user.write_text("[control\nrate_hz = 1")
    with pytest.raises(ConfigError, match=r"bad\.toml: not valid TOML"):
        load_config(user)
    user.write_text("[control]\nrate_hz = -1.0\n")
    with pytest.raises(ConfigError, match=r"control\.rate_hz = -1\.0"):
        load_config(user)


def test_overrides_and_immutability():
    cfg = load_config(use_user_file=False, overrides={"control": {"kp_mm_s_per_n": 0.0}})
    assert cfg.control.kp_mm_s_per_n == 0.0
    with pytest.raises(AttributeError):
        cfg.control.kp_mm_s_per_n = 1.0  # type: ignore[misc]


def _leaves(d: dict, prefix=()):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _leaves(v, (*prefix, k))
        else:
            yield (*prefix, k)


_VALUES = st.one_of(
    st.integers(-(10**9), 10**9),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.booleans(),
    st.lists(st.floats(-1e3, 1e3), max_size=10),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_fuzz_any_single_change_loads_or_is_refused_clearly(data):
    with open(default_config_path(), "rb") as f:
        raw = tomllib.load(f)
    leaves = list(_leaves(raw))
    path = data.draw(st.sampled_from(leaves))
    value = data.draw(_VALUES)
    mutated = copy.deepcopy(raw)
    node = mutated
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    try:
        config_from_dict(mutated)
    except ConfigError as exc:
        # The message names the key it is about (possibly a related key for cross-field rules).
        assert "." in str(exc) or "table" in str(exc)


# ----------------------------------------------------------------- hardware ratings (issue 13)


@pytest.mark.parametrize(
    ("text", "key", "allowed"),
    [
        ("[tendon]\nworking_tension_max_n = 9999.0\n", "tendon.working_tension_max_n", "[0.1, 65]"),
        ("[control]\ntension_ceiling_n = 9999.0\n", "control.tension_ceiling_n", "[0.1, 65]"),
        (
            "[drive]\nballscrew_speed_max_mm_s = 50.0\n",
            "drive.ballscrew_speed_max_mm_s",
            "[0.01, 10]",
        ),
        ("[sections.distal]\ns_max_mm = 300.0\n", "sections.distal.s_max_mm", "[1, 182]"),
        (
            "[sections.middle]\nbend_capability_deg = 120\n",
            "sections.middle.bend_capability_deg",
            "[1, 75]",
        ),
    ],
)
def test_a_user_file_may_not_raise_a_hardware_rating(tmp_path, text, key, allowed):
    user = tmp_path / "user.toml"
    user.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_config(user)
    msg = str(err.value)
    assert msg.startswith(f"{user}: {key} = ") and "never raise it" in msg
    assert f"allowed {allowed}" in msg


def test_a_user_file_may_not_lower_a_minimum_rating(tmp_path):
    user = tmp_path / "user.toml"
    user.write_text("[sections.proximal]\ns_min_mm = 20.0\n")
    with pytest.raises(
        ConfigError, match=r"s_min_mm = 20\.0: .*never lower it: allowed \[38, 2000\]"
    ):
        load_config(user)


def test_a_user_file_may_lower_ratings(tmp_path):
    user = tmp_path / "user.toml"
    user.write_text(
        "[tendon]\nworking_tension_max_n = 40.0\n[control]\ntension_ceiling_n = 30.0\n"
        "[drive]\nballscrew_speed_max_mm_s = 5.0\n[sections.proximal]\ns_min_mm = 40.0\n"
    )
    cfg = load_config(user)
    assert (cfg.tendon.working_tension_max_n, cfg.control.tension_ceiling_n) == (40.0, 30.0)
    assert cfg.drive.ballscrew_speed_max_mm_s == 5.0 and cfg.sections[0].s_min_mm == 40.0
    assert load_config(use_user_file=False, overrides={"drive": {"ballscrew_speed_max_mm_s": 50.0}})


def test_ppcm_config_pointing_to_a_missing_file_is_an_error(tmp_path, monkeypatch):
    missing = tmp_path / "gone.toml"
    monkeypatch.setenv("PPCM_CONFIG", str(missing))
    with pytest.raises(
        ConfigError, match=rf"PPCM_CONFIG={re.escape(str(missing))}: .*does not exist"
    ):
        load_config()
    assert load_config(use_user_file=False).control.rate_hz == 500.0
