"""Constant-force calibration against a fake tendon plant: tension = k * max(0, wound - slack)."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.control.calibration import (
    ALL_OPEN,
    Calibration,
    CalibrationFileError,
    CalibrationOutput,
    CalibrationResult,
    load_result,
    save_result,
)
from ppcm_gui.core.config import load_config
from ppcm_gui.core.snapshot import CalibrationState

CFG = load_config(use_user_file=False)
F_REF = CFG.control.tension_ref_n
DT = 0.002


class TendonPlant:
    """Nine tendons: position integrates the command; tension from the wound-in length."""

    def __init__(self, k, slack, *, stalled=(), offset=None) -> None:
        self.k = np.asarray(k, float)
        self.slack = np.asarray(slack, float)  # mm to wind in before the tendon bears load
        self.position = np.zeros(9)  # station odometry; winding in makes it negative
        self.stalled = np.zeros(9, bool)
        self.stalled[list(stalled)] = True
        self.offset = np.zeros(9) if offset is None else np.asarray(offset, float)

    @property
    def tension(self) -> np.ndarray:
        return self.k * np.maximum(0.0, -self.position - self.slack) + self.offset

    def apply(self, velocity: np.ndarray, dt: float) -> None:
        self.position += np.where(self.stalled, 0.0, velocity) * dt

    def equilibrium(self, f: float) -> np.ndarray:
        """Position at which tension is exactly f (independent of the controller)."""
        return -(self.slack + (f - self.offset) / self.k)


def run(cal: Calibration, plant: TendonPlant, seconds: float, t0: float = 0.0):
    outs: list[CalibrationOutput] = []
    t = t0
    for _ in range(round(seconds / DT)):
        out = cal.step(t, plant.tension, plant.position)
        outs.append(out)
        plant.apply(out.tendon_velocity_mm_s, DT)
        t += DT
        if out.state is not CalibrationState.RUNNING:
            break
    return outs, t


def test_converges_and_stores_the_steady_state():
    rng = np.random.default_rng(7)
    plant = TendonPlant(rng.uniform(1.0, 20.0, 9), rng.uniform(-1.5, 8.0, 9))
    cal = Calibration(CFG.control, CFG.sections, clock=lambda: 1234.5)
    cal.start(0.0, (40.0, 50.0, 80.0))
    outs, _ = run(cal, plant, 30.0)
    assert cal.state is CalibrationState.CALIBRATED, cal.message
    res = cal.result
    assert res is not None and res.timestamp == 1234.5
    assert res.section_lengths_mm == (40.0, 50.0, 80.0)
    assert np.all(np.abs(res.tensions_n - F_REF) <= 0.3)
    # The stored positions are where the plant really holds F_ref (within tolerance / k).
    err = np.abs(res.tendon_positions_mm - plant.equilibrium(F_REF))
    assert np.all(err <= 0.3 / plant.k + 1e-9)
    assert outs[-1].progress == 1.0 and outs[-1].gripper_cmd is None
    assert all(o.gripper_cmd == ALL_OPEN for o in outs[:-1])
    assert np.all(outs[-1].tendon_velocity_mm_s == 0.0)
    assert max(np.abs(o.tendon_velocity_mm_s).max() for o in outs) <= cal.speed_limit_mm_s
    progress = [o.progress for o in outs]
    assert all(0.0 <= p <= 1.0 for p in progress) and max(progress[:-1]) > 0.5


@settings(max_examples=8, deadline=None)
@given(
    k=st.lists(st.floats(0.5, 40.0), min_size=9, max_size=9),
    slack=st.lists(st.floats(-2.0, 12.0), min_size=9, max_size=9),
)
def test_converges_for_any_stiffness_and_slack(k, slack):
    slack = np.maximum(slack, -30.0 / np.asarray(k))  # a taut start, below the 65 N ceiling
    plant = TendonPlant(k, slack)
    cal = Calibration(CFG.control, CFG.sections, timeout_s=40.0)
    cal.start(0.0)
    run(cal, plant, 40.0)
    assert cal.state is CalibrationState.CALIBRATED, cal.message
    assert np.all(np.abs(plant.tension - F_REF) <= 0.3)
    assert cal.result is not None
    assert cal.result.section_lengths_mm == tuple(s.s_min_mm for s in CFG.sections)


def test_steady_time_is_respected():
    plant = TendonPlant(np.full(9, 5.0), np.full(9, 2.0))
    cal = Calibration(CFG.control, CFG.sections, steady_time_s=1.5)
    cal.start(0.0)
    outs, _ = run(cal, plant, 30.0)
    assert cal.state is CalibrationState.CALIBRATED
    tensions = []  # replay: the last time any tendon was outside the band
    replay = TendonPlant(np.full(9, 5.0), np.full(9, 2.0))
    for out in outs:
        tensions.append(replay.tension.copy())
        replay.apply(out.tendon_velocity_mm_s, DT)
    inside = [bool(np.all(np.abs(x - F_REF) <= 0.3)) for x in tensions]
    last_out = max(i for i, ok in enumerate(inside) if not ok)
    assert (len(outs) - 1 - (last_out + 1)) * DT == pytest.approx(1.5, abs=2 * DT)


def test_signs_pay_out_when_high_wind_in_when_low():
    cal = Calibration(CFG.control, CFG.sections)
    cal.start(0.0)
    zero = np.zeros(9)
    cal.step(0.0, zero, zero)  # all slack: relax ends at once
    tension = np.where(np.arange(9) % 2 == 0, F_REF + 3.0, F_REF - 3.0)
    v = cal.step(DT, tension, zero).tendon_velocity_mm_s
    assert np.all(v[::2] > 0) and np.all(v[1::2] < 0)


def test_taut_tendons_are_relaxed_first():
    plant = TendonPlant(np.full(9, 4.0), np.array([-3.0] * 3 + [2.0] * 6))  # 1-3 start at 12 N
    cal = Calibration(CFG.control, CFG.sections)
    cal.start(0.0)
    outs, _ = run(cal, plant, 0.1)
    first = outs[0]
    assert np.all(first.tendon_velocity_mm_s[:3] == cal.speed_limit_mm_s)
    assert np.all(first.tendon_velocity_mm_s[3:] == 0.0)
    assert "relaxing tendons 1, 2, 3" in first.message
    outs, _ = run(cal, plant, 30.0, 0.1)
    assert cal.state is CalibrationState.CALIBRATED


@pytest.mark.parametrize(
    ("offset", "expected"),
    [
        (0.3, "timed out after 5 s: tendons 3 (0.30 N) never reached F_ref = 5 N ± 0.3 N"),
        (2.0, "timed out after 5 s relaxing: tendons 3 (2.00 N) never went slack"),
    ],
)
def test_stalled_tendon_times_out_naming_it(offset, expected):
    """Tendon 3's motor does not move: its tension stays at the offset, slack or taut."""
    plant = TendonPlant(
        np.full(9, 5.0), np.full(9, 1.0), stalled=[2], offset=[0, 0, offset] + [0] * 6
    )
    cal = Calibration(CFG.control, CFG.sections, timeout_s=5.0)
    cal.start(10.0)
    outs, t = run(cal, plant, 10.0, 10.0)
    assert cal.state is CalibrationState.FAILED
    assert t - 10.0 == pytest.approx(5.0, abs=2 * DT)
    assert cal.message == f"calibration failed: {expected}"
    assert outs[-1].gripper_cmd is None and np.all(outs[-1].tendon_velocity_mm_s == 0)
    assert cal.result is None


def test_broken_tendon_is_reported_after_20_mm():
    plant = TendonPlant(np.full(9, 5.0), [1.0, 1.0, 1.0, 1.0, 1e9, 1.0, 1.0, 1.0, 1.0])
    cal = Calibration(CFG.control, CFG.sections)
    cal.start(0.0)
    run(cal, plant, 30.0)
    assert cal.state is CalibrationState.FAILED
    assert "tendons 5 (0.00 N) still slack after winding in 20 mm: broken or unhooked" in (
        cal.message
    )
    assert 20.0 < -plant.position[4] <= 20.0 + cal.speed_limit_mm_s * DT * 2


def test_stuck_load_cell_fails_while_relaxing():
    plant = TendonPlant(np.full(9, 5.0), np.full(9, 1.0), offset=[0] * 8 + [3.0])
    cal = Calibration(CFG.control, CFG.sections)
    cal.start(0.0)
    run(cal, plant, 30.0)
    assert cal.state is CalibrationState.FAILED
    assert "tendons 9 (3.00 N) still taut after paying out 20 mm" in cal.message


def test_tension_ceiling_and_nan_fail_at_once():
    cal = Calibration(CFG.control, CFG.sections)
    cal.start(0.0)
    tension = np.zeros(9)
    tension[6] = 70.0
    out = cal.step(0.0, tension, np.zeros(9))
    assert out.state is CalibrationState.FAILED and "tendons 7 (70.00 N) above" in out.message
    cal.start(1.0)
    tension[6] = math.nan
    out = cal.step(1.0, tension, np.zeros(9))
    assert out.state is CalibrationState.FAILED and "tendon 7: tension nan" in out.message


def test_cancel_stops_and_keeps_the_earlier_result():
    plant = TendonPlant(np.full(9, 5.0), np.full(9, 1.0))
    cal = Calibration(CFG.control, CFG.sections)
    cal.start(0.0)
    run(cal, plant, 30.0)
    earlier = cal.result
    assert earlier is not None
    cal.start(100.0)
    run(cal, plant, 0.2, 100.0)
    cal.cancel()
    out = cal.step(100.3, plant.tension, plant.position)
    assert out.state is CalibrationState.CANCELLED and "cancelled" in out.message
    assert out.gripper_cmd is None and np.all(out.tendon_velocity_mm_s == 0)
    assert cal.result is earlier


def test_idle_output_is_zero_and_read_only():
    cal = Calibration(CFG.control, CFG.sections)
    out = cal.step(0.0, np.zeros(9), np.zeros(9))
    assert out.state is CalibrationState.UNCALIBRATED and out.gripper_cmd is None
    with pytest.raises(ValueError):
        out.tendon_velocity_mm_s[0] = 1.0


@pytest.mark.parametrize(
    ("lengths", "match"),
    [
        ((10.0, 50.0, 80.0), r"\(proximal\) = 10.0: out of range, allowed \[38, 162\]"),
        ((40.0, 50.0), "expected 3 numbers"),
        ((40.0, math.nan, 80.0), r"\(middle\) = nan"),
    ],
)
def test_start_rejects_bad_lengths(lengths, match):
    cal = Calibration(CFG.control, CFG.sections)
    with pytest.raises(ValueError, match=match):
        cal.start(0.0, lengths)
    assert cal.state is CalibrationState.UNCALIBRATED


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"timeout_s": 0.0}, "timeout_s = 0.0"),
        ({"steady_time_s": 40.0}, "steady_time_s = 40.0"),
        ({"tolerance_n": 4.8}, "tolerance_n = 4.8"),
    ],
)
def test_bad_settings_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Calibration(CFG.control, CFG.sections, **kwargs)


def test_wrong_shapes_are_refused():
    cal = Calibration(CFG.control, CFG.sections)
    cal.start(0.0)
    with pytest.raises(ValueError, match=r"expected \(9,\)"):
        cal.step(0.0, np.zeros(8), np.zeros(9))


# --- stored result -------------------------------------------------------------------------
finite = st.floats(-1e6, 1e6, allow_nan=False)


@given(
    ts=st.floats(0.0, 4e9),
    lengths=st.tuples(finite, finite, finite),
    pos=st.lists(finite, min_size=9, max_size=9),
    ten=st.lists(finite, min_size=9, max_size=9),
)
def test_json_round_trip(ts, lengths, pos, ten):
    res = CalibrationResult(ts, lengths, np.array(pos), np.array(ten))
    back = CalibrationResult.from_json(res.to_json())
    assert back.timestamp == ts and back.section_lengths_mm == lengths
    assert np.array_equal(back.tendon_positions_mm, pos) and np.array_equal(back.tensions_n, ten)


def _good() -> dict:
    res = CalibrationResult(1.0, (38.0, 44.0, 78.0), np.arange(9.0), np.full(9, 5.0))
    return json.loads(res.to_json())


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda d: d.pop("tensions_n"), "tensions_n: missing"),
        (lambda d: d.update(tensions_n=[5.0] * 8), "tensions_n = .*expected 9 finite"),
        (lambda d: d.update(format="other"), "format = 'other'"),
        (lambda d: d.update(version=2), "version = 2: unsupported"),
        (lambda d: d.update(timestamp="x"), "timestamp = 'x'"),
        (lambda d: d.update(extra=1), "extra: unknown key"),
        (lambda d: d.update(section_lengths_mm=[1, True, 3]), "section_lengths_mm = "),
    ],
)
def test_from_json_names_what_is_wrong(edit, match):
    data = _good()
    edit(data)
    with pytest.raises(CalibrationFileError, match=match):
        CalibrationResult.from_json(json.dumps(data))


def test_from_json_rejects_nan_and_garbage():
    text = _good()
    text["tendon_positions_mm"][3] = math.nan
    with pytest.raises(CalibrationFileError, match="tendon_positions_mm"):
        CalibrationResult.from_json(json.dumps(text))
    with pytest.raises(CalibrationFileError, match="not valid JSON"):
        CalibrationResult.from_json("{")


def test_save_load_atomic(tmp_path, monkeypatch):
    path = tmp_path / "calibration.json"
    first = CalibrationResult(1.0, (38.0, 44.0, 78.0), np.arange(9.0), np.full(9, 5.0))
    save_result(first, path)
    loaded = load_result(path, CFG.sections)
    assert loaded.timestamp == 1.0 and np.array_equal(loaded.tendon_positions_mm, np.arange(9))

    second = CalibrationResult(2.0, (38.0, 44.0, 78.0), np.zeros(9), np.full(9, 5.0))

    def broken_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError, match="disk full"):
        save_result(second, path)
    monkeypatch.undo()
    assert load_result(path).timestamp == 1.0  # the old file is intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calibration.json"]  # no temp left


def test_load_checks_lengths_against_sections(tmp_path):
    path = tmp_path / "c.json"
    save_result(CalibrationResult(1.0, (1.0, 44.0, 78.0), np.zeros(9), np.zeros(9)), path)
    with pytest.raises(CalibrationFileError, match=r"c.json: section_lengths_mm \(proximal\)"):
        load_result(path, CFG.sections)
    with pytest.raises(CalibrationFileError, match="cannot be read"):
        load_result(tmp_path / "missing.json")
