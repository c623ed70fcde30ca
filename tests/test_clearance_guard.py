"""The control process's clearance guard: slows inside the margin, stops at the stop gap,
never slows moving away, can be overridden; and the stop-before-contact campaign, reduced
(benchmarks/contact_campaign.py), against the plant's ground truth."""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import contact_campaign

from ppcm_gui.control.clearance_guard import ClearanceGuard
from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.core.config import ConfigError, load_config
from ppcm_gui.engine.loader import engine_from_dict

CFG = load_config(use_user_file=False)
MODEL = ManipulatorModel(CFG)
ROW = engine_from_dict(tomllib.loads(contact_campaign.SCENE_TOML))


def pose(kappa: float, phi: float = 0.0) -> np.ndarray:
    C = np.array([[0.0, 0.0, 38.0], [0.0, 0.0, 44.0], [kappa, phi, 78.0]])
    return C


def guard_at(C: np.ndarray) -> ClearanceGuard:
    g = ClearanceGuard(CFG, MODEL, engine=ROW)
    g.evaluate(C)
    return g


def bend(rate: float) -> np.ndarray:
    cdot = np.zeros((3, 3))
    cdot[2, 0] = rate
    return cdot


def _kappa_at_gap(target: float) -> float:
    lo, hi = 0.0, 0.02
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        gap = guard_at(pose(mid)).view().gap_mm
        lo, hi = (mid, hi) if gap > target else (lo, mid)
    return lo


def test_free_far_from_metal_slowed_inside_the_margin_stopped_at_the_stop_gap():
    far = guard_at(pose(0.0))
    assert far.view().gap_mm > CFG.guard.margin_mm + 5
    assert far.scale_for(pose(0.0), bend(0.01)) == 1.0
    inside = pose(_kappa_at_gap(0.5 * (CFG.guard.margin_mm + CFG.guard.stop_gap_mm)))
    g = guard_at(inside)
    s = g.scale_for(inside, bend(0.01))
    assert 0.0 < s < 1.0
    rate = g.approach_rates(bend(0.01) * s).max()  # the fastest point's approach speed
    allowed = g.allowed_rate(g.gaps_now(inside)).min()
    assert rate == pytest.approx(allowed, rel=1e-6)
    stop = pose(_kappa_at_gap(CFG.guard.stop_gap_mm - 0.05))
    assert guard_at(stop).scale_for(stop, bend(0.01)) == 0.0


def test_moving_away_is_always_allowed_and_the_override_lifts_the_guard():
    stop = pose(_kappa_at_gap(CFG.guard.stop_gap_mm - 0.05))
    g = guard_at(stop)
    assert g.scale_for(stop, bend(-0.01)) == 1.0  # straightening moves away from the row
    g.set_override(True)
    assert g.scale_for(stop, bend(0.01)) == 1.0
    g.set_override(False)
    assert g.scale_for(stop, bend(0.01)) == 0.0


def test_linearised_gaps_follow_the_true_gaps_between_evaluations():
    C0 = pose(_kappa_at_gap(2.0))
    g = guard_at(C0)
    C1 = C0.copy()
    C1[2, 0] += 2e-4
    predicted = g.gaps_now(C1).min()
    actual = guard_at(C1).view().gap_mm
    assert predicted == pytest.approx(actual, abs=0.05)


def test_guard_settings_are_validated():
    with pytest.raises(ConfigError, match=r"guard\.stop_gap_mm = 5\.0: must be below"):
        load_config(use_user_file=False, overrides={"guard": {"stop_gap_mm": 5.0}})
    with pytest.raises(ConfigError, match=r"guard\.margin_mm = 0\.0: out of range"):
        load_config(use_user_file=False, overrides={"guard": {"margin_mm": 0.0}})
    assert not ClearanceGuard(CFG, MODEL).active  # "none": no engine model, no guard


def test_reduced_stop_before_contact_campaign_never_penetrates():
    camp = contact_campaign.Campaign(seed=2, fixed_row=True)
    try:
        result = camp.run(1)
    finally:
        camp.close()
    assert result.penetrations == 0, result
    assert result.reached_margin >= 1  # the approaches did come within the margin
    assert 0.0 <= result.closest_gap_mm < CFG.guard.margin_mm
    snap_view = camp.worker.guard.view()
    assert snap_view is not None and snap_view.object.startswith("ROW blade")


class _Recorder:
    """Controller and actuator stand-in: the guard's calls, in order."""

    def __init__(self) -> None:
        self.calls: list[str] = []

    def hold(self) -> None:
        self.calls.append("hold")

    def stop(self) -> None:
        self.calls.append("stop")

    def set_velocity(self, cdot: np.ndarray, /) -> None:
        self.calls.append("velocity")

    def request(self, section: int | None, s_dot: float, /) -> None:
        self.calls.append(f"request {section} {s_dot:g}")


def test_a_goal_is_held_toward_metal_but_never_cancelled_by_the_resume_after():
    """No operator velocity (a go-to drives the robot): a commanded shape ahead of the
    measured one that would close the stop gap is held; on the next ticks, with the lag gone
    or pointing away, the guard has nothing to scale and must not stop the controller (that
    cancelled the next go-to, k14's finding); an operator velocity is still scaled."""
    near = pose(_kappa_at_gap(0.5 * (CFG.guard.margin_mm + CFG.guard.stop_gap_mm)))
    g = guard_at(near)
    rec = _Recorder()
    toward = near.copy()
    toward[2, 0] += 0.02  # far past the stop gap
    g.tick(near, toward, rec, rec, operating=False)
    assert rec.calls == ["hold"] and g.scale == 0.0
    rec.calls.clear()
    g.tick(near, near, rec, rec, operating=False)  # held: the lag is gone
    away = near.copy()
    away[2, 0] -= 0.002  # the next go-to straightens
    for _ in range(3):
        g.tick(near, away, rec, rec, operating=False)
    assert rec.calls == [] and g.scale == 1.0
    g.operator(bend(0.01), None, 0.0)  # an operator bend toward the row is scaled
    g.tick(near, near, rec, rec)
    assert rec.calls == ["velocity", "request None 0"] and 0.0 < g.scale < 1.0
