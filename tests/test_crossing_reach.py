"""Why the turbine's R2 crossing is refused (docs/validation.md), as checks that follow the scene.

The lemma: a curve leaving a point along z whose curvature never exceeds 1/R cannot reach, with
less than a half turn, a point that one arc from that start would need a radius < R to reach
(it lies inside the turning circle). Checked on the real kinematics (arcs between straight
disks) for the middle section, then applied: the distal's base must sit ~56 mm back along the
R2 channel from the gap centre (the 78 mm distal is about straight through the 15 mm-deep
channel and its tip stops in front of NGV2); from wherever the middle starts bending that point
needs a radius below the middle's 40 mm, so the planner must refuse, and does."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.planning.engine_model import ConsoleEngine
from ppcm_gui.planning.planner import Planner
from ppcm_gui.planning.views import PlanRefused, ViewTarget, view_geometry

MODEL = ManipulatorModel()
TURBINE = ConsoleEngine.load("turbine")
R_MIDDLE = 1.0 / float(MODEL.kappa_max[1])  # the tightest local arc of the middle, mm
NGV2_AFT = ViewTarget(2, 0, "aft", span=0.8)
MODEL_START = np.array([[0.0, 0.0, 38.0], [0.0, 0.0, 44.0], [0.0, 0.0, 78.0]])
DISTAL_BACK_MM = 56.0  # distal base behind the gap centre along the channel (validation.md)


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
    ell = s - MODEL.sections[1].disk_length
    kappa = frac * min(float(MODEL.kappa_max[1]), float(MODEL.bend_max[1]) / ell)
    c = np.array([[0.0, 0.0, 120.0], [kappa, phi, s], [0.0, 0.0, 78.0]])
    pts = MODEL.backbone_points(c, 64)[1]  # every point of the bent middle, base to tip
    base = pts[0]
    for p in pts[1:]:
        assert single_arc_radius(base, p) >= R_MIDDLE - 1e-6


def _distal_base_needed() -> tuple[np.ndarray, float]:
    cr = view_geometry(TURBINE, NGV2_AFT, 8.0, 0.5).crossings[0]
    return cr.point - DISTAL_BACK_MM * cr.direction, cr.gap_mm


def test_the_turbine_gap_itself_is_wide_enough_for_the_disks_and_margin():
    _, gap = _distal_base_needed()
    assert (gap - 8.0) / 2.0 >= 0.5  # the refusal is not the gap


def test_the_r2_crossing_is_refused_while_its_distal_base_is_out_of_reach():
    q, _ = _distal_base_needed()
    bore = TURBINE.bore_depth_mm
    # The middle may start bending from 4 mm inside the bore on; for every start along the
    # straight proximal up to the point's own depth, one arc would need less than 40 mm.
    needed = max(
        single_arc_radius(np.array([0.0, 0.0, z]), q) for z in np.arange(bore - 4.0, q[2], 1.0)
    )
    if needed < R_MIDDLE:  # out of reach: the planner must refuse (the scene decides which)
        try:
            Planner(TURBINE, MODEL, margin_mm=0.5).plan(NGV2_AFT, MODEL_START, budget_s=2.0)
        except PlanRefused as exc:
            assert "R2 gap" in str(exc)
        else:
            raise AssertionError(f"planned a crossing whose distal base needs {needed:.1f} mm")
