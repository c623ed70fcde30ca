"""The insertion planner: plans keep the margin (checked by brute force with the engine model's
own exact query), respect the push-pull / follow-the-leader structure, see the chosen blade, and
refuse impassable rows and unreachable views with the reason."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from planning_engines import open_engine

from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.engine import clearance as engine_clearance
from ppcm_gui.planning.engine_model import ConsoleEngine
from ppcm_gui.planning.planner import Planner
from ppcm_gui.planning.views import PlanRefused, ViewTarget, view_geometry

MODEL = ManipulatorModel()
START = np.array([[0.0, 0.0, 38.0], [0.0, 0.0, 44.0], [0.0, 0.0, 78.0]])
OPEN = open_engine()
TARGET = ViewTarget(0, 22, "aft", span=0.3)  # not in sight from the start


@pytest.fixture(scope="module")
def plan():
    return Planner(OPEN, MODEL, margin_mm=1.0).plan(TARGET, START, budget_s=30.0)


def _u(c):
    return c[:, :1] * np.column_stack([np.cos(c[:, 1]), np.sin(c[:, 1])])


def test_the_plan_moves_and_ends_where_the_camera_sees_the_chosen_blade(plan):
    assert len(plan.waypoints) >= 3 and np.allclose(plan.waypoints[0], START)
    assert np.abs(plan.goal[:, 2] - START[:, 2]).max() > 5.0  # a real insertion, not the start
    pose = MODEL.tip_pose(plan.goal)
    geo = view_geometry(OPEN, TARGET, 8.0, 1.0)
    ray = geo.point - pose[:3, 3]
    angle = math.degrees(math.acos(ray @ pose[:3, 2] / np.linalg.norm(ray)))
    assert angle <= 55.0
    hit = OPEN.blade_at_ray(pose[:3, 3], ray)
    assert hit is not None and (hit.stage, hit.blade) == (0, 22)
    assert np.allclose(hit.point, geo.point, atol=1e-6)  # nothing in between


def test_brute_force_clearance_along_the_path_keeps_the_margin(plan):
    # Independent of the planner's sampling: 0.25 mm configuration steps, backbone every 0.5 mm,
    # the engine package's exact minimum (not the console's per-point variant).
    worst = math.inf
    for a, b in zip(plan.waypoints[:-1], plan.waypoints[1:], strict=True):
        pa, pb = MODEL.backbone_points(a, 32), MODEL.backbone_points(b, 32)
        n = max(1, math.ceil(float(np.max(np.linalg.norm(pa - pb, axis=2))) / 0.25))
        for t in np.linspace(0.0, 1.0, n + 1):
            u = (1 - t) * _u(a) + t * _u(b)
            c = np.column_stack(
                [
                    np.hypot(u[:, 0], u[:, 1]),
                    np.arctan2(u[:, 1], u[:, 0]),
                    (1 - t) * a[:, 2] + t * b[:, 2],
                ]
            )
            count = math.ceil(float(c[:, 2].max()) / 0.5) + 1
            pts = MODEL.backbone_points(c, count).reshape(-1, 3)
            worst = min(worst, engine_clearance(OPEN.scene, pts, 4.0))
    # The planner's check (2 mm steps, 2 mm spacing) is conservative to its stated 0.13 mm.
    assert worst >= plan.margin_mm - 0.15, worst
    assert worst == pytest.approx(plan.min_clearance_mm, abs=0.5)


def test_each_step_is_push_pull_or_a_bend_never_both(plan):
    for a, b in zip(plan.waypoints[:-1], plan.waypoints[1:], strict=True):
        ds = np.abs(b[:, 2] - a[:, 2])
        du = np.abs(_u(b) - _u(a)).max()
        if ds.max() > 1e-9:
            assert np.count_nonzero(ds > 1e-9) == 1  # one tube at a time
            assert du < 1e-12  # at constant curvature: the grown section follows its own arc
        else:
            assert du <= 0.002 + 1e-12  # bends in small steps
    names = [p for p, _ in plan.phases]
    assert (
        names.index("feed proximal") < names.index("extend middle")
        if "extend middle" in names
        else True
    )


def test_reversed_waypoints_retrace_the_path(plan):
    back = plan.reversed_waypoints(len(plan.waypoints) - 1)
    assert len(back) == len(plan.waypoints)
    for w, v in zip(back, plan.waypoints[::-1], strict=True):
        assert np.array_equal(w, v)


def test_a_row_too_tight_is_refused_with_its_gap():
    turbine = ConsoleEngine.load("turbine")
    with pytest.raises(PlanRefused) as err:
        Planner(turbine, MODEL, margin_mm=0.5).plan(ViewTarget(1, 0, "aft"), START)
    text = str(err.value)
    assert "NGV2" in text and "too tight" in text and "7.87 mm" in text and "margin" in text


def test_the_compressor_s0_fore_side_needs_s0_crossed_and_is_refused():
    comp = ConsoleEngine.load("compressor")
    with pytest.raises(PlanRefused, match=r"row S0 must be crossed but is impassable.*5\.38 mm"):
        Planner(comp, MODEL, margin_mm=0.5).plan(ViewTarget(0, 3, "fore"), START)


def test_an_unreachable_view_is_refused_saying_so():
    turbine = ConsoleEngine.load("turbine")
    with pytest.raises(PlanRefused, match="no pose within reach that passes the R2 gap"):
        Planner(turbine, MODEL, margin_mm=0.5).plan(ViewTarget(2, 10, "aft"), START)


@pytest.mark.parametrize(
    ("target", "message"),
    [
        (ViewTarget(9, 0, "aft"), r"stage = 9: out of range, allowed \[0, 1\]"),
        (ViewTarget(0, 99, "aft"), r"blade = 99: out of range .* allowed \[0, 23\]"),
        (ViewTarget(0, 0, "left"), "side = 'left': expected one of fore, aft"),
        (ViewTarget(0, 0, "aft", span=1.5), r"span = 1.5: out of range, allowed \[0, 1\]"),
    ],
)
def test_bad_targets_name_the_value_and_range(target, message):
    with pytest.raises(PlanRefused, match=message):
        Planner(OPEN, MODEL).plan(target, START)


def test_bad_planner_parameters_are_refused():
    with pytest.raises(ValueError, match=r"margin_mm = -1: out of range, allowed \[0, 10\]"):
        Planner(OPEN, MODEL, margin_mm=-1)
    with pytest.raises(ValueError, match="start"):
        Planner(OPEN, MODEL).plan(TARGET, np.zeros((2, 3)))
