"""The control process's clearance guard: slows inside the margin, stops at the stop gap,
never slows moving away, can be overridden; and the stop-before-contact campaign, reduced
(benchmarks/contact_campaign.py), against the plant's ground truth."""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import contact_campaign

from ppcm_gui.control.backbone_batch import points_at_many
from ppcm_gui.control.clearance_guard import ClearanceGuard, guide_depth_mm
from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.core.config import ConfigError, load_config
from ppcm_gui.engine.loader import engine_from_dict, load_engine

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


# ------------------------------------------------------------------ the port bore as a guide


def _radial_engine(rc: float, diameter: float, standoff: float, tilt: float = 0.0):
    return engine_from_dict(
        {
            "name": "bore",
            "engine": {
                "casing_radius_mm": rc,
                "hub_radius_mm": 0.3 * rc,
                "hub_start_mm": -100.0,
                "hub_end_mm": -50.0,
            },
            "port": {
                "axial_mm": 0.0,
                "angle_deg": 0.0,
                "tilt_deg": tilt,
                "diameter_mm": diameter,
                "standoff_mm": standoff,
            },
            "stage": [
                {
                    "name": "FAR",
                    "kind": "rotor",
                    "axial_mm": -400.0,
                    "blade_count": 10,
                    "hub_radius_mm": 0.3 * rc,
                    "tip_radius_mm": 0.5 * rc,
                    "chord_mm": 10.0,
                    "stagger_deg": 30.0,
                    "thickness_mm": 1.0,
                }
            ],
        }
    )


@settings(max_examples=25, deadline=None)
@given(
    rc=st.floats(60.0, 200.0),
    diameter=st.floats(9.0, 20.0),
    standoff=st.floats(0.0, 150.0),
)
def test_the_guide_depth_of_a_radial_port_is_where_the_bore_wall_meets_the_casing(
    rc, diameter, standoff
):
    """Radial port: the bore wall's deepest rim point is at the tangential offset r, where
    the casing circle lies rc - sqrt(rc^2 - r^2) below the port centre."""
    r = 0.5 * diameter
    expected = standoff + rc - np.sqrt(rc * rc - r * r)
    assert guide_depth_mm(_radial_engine(rc, diameter, standoff)) == pytest.approx(
        expected, abs=1e-6
    )


@settings(max_examples=15, deadline=None)
@given(tilt=st.floats(-60.0, 60.0), standoff=st.floats(0.0, 150.0))
def test_the_guide_depth_of_a_tilted_port_is_the_rim_s_deepest_point(tilt, standoff):
    """Any tilt: at the guide depth every bore-wall point is inside the casing radius, and a
    little shallower some point still is outside (checked on a finer ring)."""
    engine = _radial_engine(80.0, 14.0, standoff, tilt)
    depth = guide_depth_mm(engine)
    theta = np.linspace(0.0, 2 * np.pi, 997, endpoint=False)

    def rho(z: float) -> np.ndarray:
        ring = np.column_stack([7.0 * np.cos(theta), 7.0 * np.sin(theta), np.full_like(theta, z)])
        pe = engine.to_engine(ring)
        return np.hypot(pe[:, 1], pe[:, 2])

    assert np.all(rho(depth + 1e-3) < 80.0)
    assert np.any(rho(depth - 0.05) >= 80.0)
    assert depth >= standoff - 1e-9


START = np.array([[0.0004, -0.13, 38.0], [0.0003, 2.1, 44.0], [0.0007, -1.67, 78.0]])


@pytest.mark.parametrize("scene", ["compressor", "turbine"])
def test_in_the_port_the_bore_is_a_guide_not_metal_to_stop_at(scene):
    """The shipped scenes' start pose: the tube rests in the bore with ~1 mm a side (the rim
    was 0.03 mm from the estimated shape, inside any stop gap, and the guard stopped every
    motion). Now the bore is left out: feeding is free, the view shows the metal beyond the
    port, and every section's base is in the guide."""
    g = ClearanceGuard(CFG, MODEL, engine=load_engine(scene))
    g.evaluate(START)
    assert g.guided == (True, True, True)
    view = g.view()
    assert view is not None and view.gap_mm > CFG.guard.stop_gap_mm
    assert view.point[2] >= g.guide_depth + g.radius  # a point past the guide
    feed = np.zeros((3, 3))
    feed[0, 2] = 5.0
    assert g.scale_for(START, feed) == 1.0


class _Velocities(_Recorder):
    def __init__(self) -> None:
        super().__init__()
        self.cdot: list[np.ndarray] = []

    def set_velocity(self, cdot: np.ndarray, /) -> None:
        super().set_velocity(cdot)
        self.cdot.append(np.array(cdot))


def test_a_section_with_its_base_in_the_guide_may_not_bend_further():
    """Bending the distal while its base is in the port (a 100 mm guide) is held, with a
    notice; straightening it and rotating it are not; once its base is out, it bends."""
    g = ClearanceGuard(CFG, MODEL, engine=_radial_engine(200.0, 10.0, 100.0))
    rec = _Velocities()
    cdot = np.zeros((3, 3))
    cdot[2, 0], cdot[2, 1] = 0.01, 0.5  # bend and rotate the distal
    g.operator(cdot, None, 0.0)
    notice = g.tick(START, START, rec, rec)
    assert "distal: base still in the port" in notice
    assert rec.cdot and rec.cdot[-1][2, 0] == 0.0 and rec.cdot[-1][2, 1] == pytest.approx(0.5)
    assert g.tick(START, START, rec, rec) == ""  # said once
    n = len(rec.cdot)
    g.operator(cdot, None, 0.0)  # the input poller re-sends the bend: held again, silently
    assert g.tick(START, START, rec, rec) == ""
    assert len(rec.cdot) == n + 1 and rec.cdot[-1][2, 0] == 0.0
    straighten = np.zeros((3, 3))
    straighten[2, 0] = -0.01
    g.operator(straighten, None, 0.0)
    assert g.tick(START, START, rec, rec) == ""  # nothing held: no new notice
    assert rec.cdot[-1][2, 0] == pytest.approx(-0.01)
    out = START.copy()
    out[0, 2] = 60.0  # the distal's base at 104 mm: out of the guide
    g.operator(cdot, None, 0.0)
    g.evaluate(out)
    assert g.guided == (True, True, False)  # the middle's base at 60 mm: still in
    n = len(rec.cdot)
    assert g.tick(out, out, rec, rec) == ""
    assert len(rec.cdot) == n  # nothing held: the controller keeps the operator's bend


# ------------------------------------------------------------- the Jacobians, cheaply


@settings(max_examples=40, deadline=None)
@given(
    kappa=st.lists(st.floats(0.0, 0.012), min_size=3, max_size=3),
    phi=st.lists(st.floats(-3.1, 3.1), min_size=3, max_size=3),
    extra=st.lists(st.floats(0.0, 80.0), min_size=3, max_size=3),
)
def test_points_at_many_are_the_backbone_points_and_the_jacobian_the_full_difference(
    kappa, phi, extra
):
    """Independent formulations: the vectorised subset against backbone_points itself, and the
    guard's Jacobian against a finite difference of whole backbones (the old way)."""
    s = [sec.s_min_mm + e for sec, e in zip(CFG.sections, extra, strict=True)]
    C = np.column_stack([kappa, phi, s])
    g = ClearanceGuard(CFG, MODEL, engine=ROW)
    per = g.per_section
    full = MODEL.backbone_points(C, per).reshape(-1, 3)
    idx = np.array([0, 5, per - 1, per, 2 * per - 1, 2 * per + 3, 3 * per - 1])
    sec, frac = idx // per, (idx % per) / (per - 1)
    C2 = C.copy()
    C2[1, 0] += 1e-4
    many = points_at_many(MODEL, np.stack([C, C2]), sec, frac)
    assert np.allclose(many[0], full[idx], atol=1e-9)
    assert np.allclose(many[1], MODEL.backbone_points(C2, per).reshape(-1, 3)[idx], atol=1e-9)
    # a row beside the robot: some points are tracked whatever the shape
    C[:, 2] = [sec.s_min_mm for sec in CFG.sections]
    ev = g.evaluate(C)
    assert ev.index.size == ev.gap.size
    if ev.gap.size == 0:
        return
    p = g.points(C)
    steps = np.array([1e-6, 1e-5, 1e-3])
    for j in range(9):
        dC = C.copy()
        dC[j // 3, j % 3] += steps[j % 3]
        full_j = (g.points(dC)[ev.index] - p[ev.index]) / steps[j % 3]
        assert np.allclose(ev.jac[:, :, j], full_j, atol=1e-6, rtol=1e-6), j


@pytest.mark.parametrize("every", [1, 2, 5])
def test_an_evaluation_is_spread_over_three_ticks_and_none_is_lost(every):
    """Shape sampled on the cycle's first tick, gaps on the second, Jacobians on the third:
    the new linearisation is in force from the third tick on and is the first tick's shape
    (with fewer than three ticks per cycle, the whole evaluation on the first)."""
    cfg = load_config(use_user_file=False, overrides={"guard": {"evaluate_every_ticks": every}})
    g = ClearanceGuard(cfg, MODEL, engine=ROW)
    rec = _Recorder()
    C0, C1 = pose(0.001), pose(0.004)
    g.tick(C0, C0, rec, rec)  # the first evaluation is whole
    assert np.array_equal(g._eval.configuration, C0)
    for _ in range(every - 1):
        g.tick(C0, C0, rec, rec)
    seen = []
    for _ in range(every):
        g.tick(C1, C1, rec, rec)
        seen.append(np.array_equal(g._eval.configuration, C1))
    expected = [True] * every if every < 3 else [False, False] + [True] * (every - 2)
    assert seen == expected
    full = ClearanceGuard(cfg, MODEL, engine=ROW).evaluate(C1)
    assert np.allclose(g._eval.jac, full.jac) and np.allclose(g._eval.gap, full.gap)


def test_a_near_straight_section_s_bend_plane_is_not_a_rotation_toward_metal():
    """The estimate of a straight section has kappa ~ 5e-4 /mm and an arbitrary phi; the
    command's phi differs by radians. The linearised lag took that for a large rotation and
    held (cancelling a plan's first go-to at start-up); the shapes are the same to ~0.1 mm."""
    near = pose(_kappa_at_gap(0.5 * (CFG.guard.margin_mm + CFG.guard.stop_gap_mm)))
    measured = near.copy()
    measured[:2, 0], measured[:2, 1] = 5e-4, (2.1, -1.2)
    commanded = measured.copy()
    commanded[:2, 1] = (-0.9, 1.9)  # the same near-straight sections, other bend planes
    g = guard_at(measured)
    rec = _Recorder()
    g.tick(measured, commanded, rec, rec, operating=False)
    assert "hold" not in rec.calls and g.scale == 1.0
    toward = measured.copy()
    toward[2, 0] += 0.02  # a real bend toward the row is still held
    g.tick(measured, toward, rec, rec, operating=False)
    assert rec.calls == ["hold"]
