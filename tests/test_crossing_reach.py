"""The turbine's R2 crossing (docs/validation.md, "Inspection experiment"): the planner threads the
gap and keeps its margin; the too-tight row and a gap out of the port's plane are refused, saying
why; the crossing builder's closed form against the kinematics it stands in for."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.planning.crossing import section_tip_planar
from ppcm_gui.planning.engine_model import ConsoleEngine
from ppcm_gui.planning.planner import Planner
from ppcm_gui.planning.views import PlanRefused, ViewTarget, view_geometry

MODEL = ManipulatorModel()
TURBINE = ConsoleEngine.load("turbine")
R_MIDDLE = 1.0 / float(MODEL.kappa_max[1])  # the tightest local arc of the middle, mm
NGV2_AFT = ViewTarget(2, 26, "aft", span=0.8)  # the script's view through the R2 gap
MODEL_START = np.array([[0.0, 0.0, 38.0], [0.0, 0.0, 44.0], [0.0, 0.0, 78.0]])
MARGIN = 0.5
ISSUE_PHASES = ["feed proximal", "bend middle", "extend middle", "bend distal", "extend distal"]


def single_arc_radius(start: np.ndarray, point: np.ndarray) -> float:
    """Radius of the one arc leaving ``start`` along +z that passes ``point`` (inf: straight)."""
    v = point - start
    lateral = math.hypot(float(v[0]), float(v[1]))
    if lateral < 1e-12:
        return math.inf
    return float(v @ v) / (2.0 * lateral)


@settings(max_examples=60, deadline=None)
@given(
    st.floats(0.0, 1.0),
    st.floats(-math.pi, math.pi),
    st.floats(float(MODEL.s_min[1]), float(MODEL.s_max[1])),
)
def test_the_middle_never_reaches_inside_its_turning_circle(frac, phi, s):
    """Why the old port (55 deg below the axis, 55 mm aft of R2) could not turn into the gap."""
    ell = s - MODEL.sections[1].disk_length
    kappa = frac * min(float(MODEL.kappa_max[1]), float(MODEL.bend_max[1]) / ell)
    c = np.array([[0.0, 0.0, 120.0], [kappa, phi, s], [0.0, 0.0, 78.0]])
    pts = MODEL.backbone_points(c, 64)[1]  # every point of the bent middle, base to tip
    base = pts[0]
    for p in pts[1:]:
        assert single_arc_radius(base, p) >= R_MIDDLE - 1e-6


@settings(max_examples=80, deadline=None)
@given(st.sampled_from([0, 1, 2]), st.floats(-1.0, 1.0), st.floats(0.0, 1.0))
def test_the_planar_section_tip_is_the_kinematics_tip(k, frac_kappa, frac_s):
    sec = MODEL.sections[k]
    s = float(MODEL.s_min[k] + frac_s * (MODEL.s_max[k] - MODEL.s_min[k]))
    kappa = frac_kappa * min(
        float(MODEL.kappa_max[k]), float(MODEL.bend_max[k]) / (s - sec.disk_length)
    )
    c = np.column_stack([np.zeros(3), np.zeros(3), np.asarray(MODEL.s_min, dtype=float)])
    c[k] = [abs(kappa), 0.0 if kappa >= 0 else math.pi, s]
    f = MODEL.section_frames(c)
    local = np.linalg.inv(f[k]) @ f[k + 1][:, 3]
    lat, along = section_tip_planar(sec.n, sec.h, sec.disk_length, np.array([kappa]), np.array([s]))
    assert lat[0] == pytest.approx(local[0], abs=1e-9)
    assert along[0] == pytest.approx(local[2], abs=1e-9)
    assert abs(local[1]) < 1e-9  # in the bending plane


@pytest.fixture(scope="module")
def plan():
    return Planner(TURBINE, MODEL, margin_mm=MARGIN).plan(NGV2_AFT, MODEL_START, budget_s=2.0)


def test_the_crossing_is_planned_platform_first_then_the_distal(plan):
    assert plan.crossings == ("R2",)
    assert [name for name, _ in plan.phases] == ISSUE_PHASES
    # the platform: at the end of "extend middle" the distal is still contracted and straight
    end_platform = dict(plan.phases)["extend middle"]
    platform = plan.waypoints[end_platform]
    assert platform[2, 0] == 0.0 and platform[2, 2] == pytest.approx(MODEL.s_min[2])
    assert np.allclose(platform[:2], plan.goal[:2])
    # then only the distal moves: its bend, then its extension
    for w in plan.waypoints[end_platform:]:
        assert np.allclose(w[:2], plan.goal[:2])
    assert plan.goal[2, 2] > MODEL.s_min[2] + 10.0


def test_the_crossing_keeps_the_margin_on_a_dense_brute_force_recheck(plan):
    radius = 4.0
    gaps = [
        float(
            TURBINE.point_clearance(
                MODEL.backbone_points(c, 160).reshape(-1, 3), radius, 20.0
            ).min()
        )
        for c in plan.dense
    ]
    assert min(gaps) >= MARGIN - 0.15  # 0.13 mm: the sphere envelope of the planner's 2 mm checks
    assert plan.min_clearance_mm >= MARGIN


def test_the_distal_passes_between_two_r2_blades_into_the_next_stage(plan):
    cr = view_geometry(TURBINE, NGV2_AFT, 8.0, MARGIN).crossings[0]
    distal = MODEL.backbone_points(plan.goal, 400)[2]
    pe = TURBINE.to_engine(distal)
    r2 = TURBINE.stages[3]
    half = r2.axial_half_extent_mm
    inside = np.abs(pe[:, 0] - r2.axial_mm) <= half  # the stretch inside the R2 row
    assert inside.sum() > 10
    # on the gap's mid-plane there (a few tenths of a millimetre at most) ...
    off = np.abs((distal[inside] - cr.point) @ cr.normal)
    assert off.max() < 0.5 * cr.gap_mm - 4.0 - MARGIN
    # ... and the tip beyond R2's leading edges, before NGV2's trailing edges: the next stage
    tip_x = float(TURBINE.to_engine(MODEL.tip_pose(plan.goal)[:3, 3])[0])
    ngv2 = TURBINE.stages[2]
    assert ngv2.axial_mm + ngv2.axial_half_extent_mm < tip_x < r2.axial_mm - half


def test_the_too_tight_row_is_refused_with_its_reason():
    with pytest.raises(PlanRefused) as err:
        Planner(TURBINE, MODEL, margin_mm=MARGIN).plan(ViewTarget(1, 27, "aft"), MODEL_START)
    text = str(err.value)
    assert "row NGV2 must be crossed but is impassable" in text
    assert "too tight" in text and "7.87 mm" in text and "margin -0.13 mm" in text


def test_a_gap_out_of_the_ports_plane_is_refused_saying_so():
    """NGV2 blade 10 is a quarter turn around the engine from the gap the port can reach."""
    with pytest.raises(PlanRefused, match="no pose within reach that passes the R2 gap"):
        Planner(TURBINE, MODEL, margin_mm=MARGIN).plan(
            ViewTarget(2, 10, "aft", span=0.8), MODEL_START, budget_s=2.0
        )
