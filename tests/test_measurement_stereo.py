"""Stereo from motion: triangulation, uncertainty propagation (vs Monte Carlo), epipolar
search on rendered views, baseline planning, measurement formulas."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from hypothesis import Phase, given, settings
from hypothesis import strategies as st

from ppcm_gui.core.camera_model import FisheyeCamera, pose_inverse
from ppcm_gui.devices.sim.endoscope import EndoscopeRenderer, look_at
from ppcm_gui.devices.sim.scene import Scene
from ppcm_gui.measurement.baseline import baseline_length, plan_baseline
from ppcm_gui.measurement.measure import PointSet, point_plane_distance, polygon_area
from ppcm_gui.measurement.stereo import Match, StereoPair, find_match, triangulate
from ppcm_gui.measurement.uncertainty import (
    COVERAGE_K,
    MotionErrorModel,
    judge,
    monte_carlo,
    propagate,
)

CAM = FisheyeCamera.borescope(1280, 720)


def _pair(baseline: np.ndarray, cov: np.ndarray) -> StereoPair:
    pose_b = np.eye(4)
    pose_b[:3, 3] = baseline
    img = np.zeros((720, 1280), np.uint8)
    return StereoPair(img, img, np.eye(4), pose_b, CAM, cov)


def _synthetic(points: np.ndarray, baseline: np.ndarray, cov: np.ndarray, match_px: float):
    """A PointSet whose matches are the exact projections (no images needed)."""
    pair = _pair(baseline, cov)
    uva = CAM.project(points)
    uvb = CAM.project(points - baseline)
    matches = [Match(u, 1.0, np.eye(2) * match_px**2, False, True) for u in uvb]
    return PointSet(pair, uva, matches, mark_px=0.3)


geometry = st.tuples(
    st.floats(12.0, 40.0),  # depth
    st.floats(1.0, 5.0),  # baseline
    st.floats(0.0, 2 * math.pi),  # baseline direction
    st.floats(0.5, 6.0),  # feature length
    st.floats(-0.4, 0.4),  # lateral offset (fraction of depth)
)


def _points(depth, length, off):
    c = np.array([off * depth, 0.3 * off * depth, depth])
    half = np.array([length / 2, 0.0, 0.2])
    return np.stack([c - half, c + half * [1, 1, -1]])


@settings(max_examples=30, deadline=None)
@given(g=geometry)
def test_triangulation_recovers_exact_points(g):
    depth, b, ang, length, off = g
    pts = _points(depth, length, off)
    base = b * np.array([math.cos(ang), math.sin(ang), 0.0])
    ps = _synthetic(pts, base, np.eye(6) * 1e-8, 0.3)
    np.testing.assert_allclose(ps.points_cam(), pts, atol=1e-6)
    # Independent formulation: the midpoint of two rays that meet is their intersection.
    da = pts / np.linalg.norm(pts, axis=1)[:, None]
    db = (pts - base) / np.linalg.norm(pts - base, axis=1)[:, None]
    np.testing.assert_allclose(triangulate(da, np.broadcast_to(base, (2, 3)), db), pts, atol=1e-9)


# No shrinking: each example runs a 1500-draw Monte Carlo, and shrinking one took > 5 min.
@settings(max_examples=12, deadline=None, phases=(Phase.explicit, Phase.reuse, Phase.generate))
@given(g=geometry, tension=st.floats(0.5, 1.2))
def test_first_order_uncertainty_matches_monte_carlo(g, tension):
    depth, b, ang, length, off = g
    pts = _points(depth, length, off)
    base = b * np.array([math.cos(ang), math.sin(ang), 0.0])
    cov = MotionErrorModel().covariance(b, tension)
    ps = _synthetic(pts, base, cov, 0.4)
    res = ps.length(0, 1)
    assert res.value == pytest.approx(float(np.linalg.norm(pts[1] - pts[0])), rel=1e-6)
    total = sum(ps.blocks().values())

    def f(th):  # the joint estimator itself, evaluated at each draw
        p = ps.points_cam(th)
        return np.linalg.norm(p[1] - p[0])

    samples = monte_carlo(f, ps.theta(), total, n=1500, seed=3)[:, 0]
    # RMS about the nominal value: spread and bias (a short feature's length is biased long).
    mc_sigma = float(np.sqrt(np.mean((samples - res.value) ** 2)))
    if res.sigma > 0.2 * res.value:
        # Far from linear (the spread is a large part of the value): the propagation is not
        # trusted there, and the result must say so.
        assert not res.reliable
        return
    # Under-stating is the dangerous side (15 %); the curvature term may over-state a little
    # more (random generation found 15.3 % at a 2.8 mm feature, 6.5 % sigma).
    assert 0.85 * mc_sigma <= res.sigma <= 1.25 * mc_sigma
    # The budget's parts add up (independent blocks, plus the curvature term) to the total.
    parts = sum(v**2 for v in res.budget.values())
    assert parts == pytest.approx(res.sigma**2, rel=1e-6)
    # The stated +/- covers about 95 % of the Monte-Carlo draws.
    inside = np.mean(np.abs(samples - res.value) <= res.plus_minus)
    assert inside > 0.9


def test_propagation_of_a_linear_function_is_exact():
    a = np.array([[1.0, 2.0, -1.0], [0.5, 0.0, 3.0]])
    cov = np.diag([0.1, 0.2, 0.3])
    value, out, jac = propagate(lambda th: a @ th, np.array([1.0, 1.0, 1.0]), cov)
    np.testing.assert_allclose(jac, a, atol=1e-9)
    np.testing.assert_allclose(out, a @ cov @ a.T, atol=1e-9)
    np.testing.assert_allclose(value, [2.0, 3.5])


def test_larger_baseline_and_closer_view_reduce_the_uncertainty():
    pts = _points(30.0, 3.0, 0.1)
    small = _synthetic(pts, np.array([1.0, 0, 0]), MotionErrorModel().covariance(1.0), 0.5)
    large = _synthetic(pts, np.array([4.0, 0, 0]), MotionErrorModel().covariance(4.0), 0.5)
    assert large.point_sigma_mm().max() < small.point_sigma_mm().max()
    near = _synthetic(_points(15.0, 3.0, 0.1), np.array([2.0, 0, 0]), np.eye(6) * 1e-6, 0.5)
    far = _synthetic(_points(40.0, 3.0, 0.1), np.array([2.0, 0, 0]), np.eye(6) * 1e-6, 0.5)
    assert near.point_sigma_mm().max() < far.point_sigma_mm().max()


def test_motion_model_grows_with_the_move_and_with_slack():
    m = MotionErrorModel()
    assert m.covariance(4.0)[0, 0] > m.covariance(1.0)[0, 0]
    assert m.covariance(2.0, 0.3)[0, 0] > m.covariance(2.0, 1.0)[0, 0]
    assert m.covariance(2.0, 1.5)[0, 0] == m.covariance(2.0, 1.0)[0, 0]
    with pytest.raises(ValueError, match="baseline_mm"):
        m.covariance(-1.0)
    with pytest.raises(ValueError, match="tension_ratio"):
        m.covariance(1.0, 11.0)


def test_unreliable_results_say_what_to_do():
    good = judge("length", 3.0, 0.05, {"motion": 0.04, "matching": 0.03, "marking": 0.01})
    assert good.reliable and good.advice == "" and good.plus_minus == COVERAGE_K * 0.05
    bad = judge("length", 3.0, 0.5, {"motion": 0.1, "matching": 0.45, "marking": 0.1})
    assert not bad.reliable and "closer" in bad.advice and "unreliable" in bad.text()
    slack = judge("length", 3.0, 0.5, {"motion": 0.45, "matching": 0.1, "marking": 0.1})
    assert "tension" in slack.advice
    lost = judge("length", 3.0, 0.01, {}, match_ok=False)
    assert not lost.reliable and "not found" in lost.advice
    assert bad.to_dict()["accuracy_index_pct"] == pytest.approx(100 * 1.0 / 3.0)


def test_formulas_against_geometry():
    sq = np.array([[0, 0, 5.0], [2, 0, 5.0], [2, 2, 5.0], [0, 2, 5.0]])
    assert polygon_area(sq) == pytest.approx(4.0)
    tilted = sq @ np.array([[1, 0, 0], [0, 0.6, 0.8], [0, -0.8, 0.6]]).T
    assert polygon_area(tilted) == pytest.approx(4.0)
    assert point_plane_distance(sq[:3], np.array([1.0, 1.0, 6.5])) == pytest.approx(1.5)
    pts = np.concatenate([sq, [[1.0, 1.0, 6.0]]])
    ps = _synthetic(pts, np.array([2.0, 0, 0]), MotionErrorModel().covariance(2.0), 0.3)
    assert ps.area([0, 1, 2, 3]).value == pytest.approx(4.0, rel=1e-6)
    assert ps.depth([0, 1, 2, 3], 4).value == pytest.approx(1.0, rel=1e-6)
    assert ps.polyline([0, 1, 2]).value == pytest.approx(4.0, rel=1e-6)
    with pytest.raises(ValueError, match="need >= 3"):
        ps.area([0, 1])
    with pytest.raises(ValueError, match="point indices"):
        ps.length(0, 9)


@functools.cache
def _compressor() -> tuple[Scene, EndoscopeRenderer]:
    s = Scene.load("compressor")
    return s, EndoscopeRenderer(s)


def _rendered_pair(defect: int, chord: float):
    scene, r = _compressor()
    d = scene.defects[defect]
    target = scene.blade_point(d.stage, d.blade, d.span, chord)
    n = scene.T_base_engine[:3, :3] @ scene.blades.normal[scene.blade_id(d.stage, d.blade)]
    side = 1.0 if scene.clearance((target + 18 * n)[None], 1.0) > 0 else -1.0
    pose_a = look_at(target + 18.0 * side * n, target)
    pose_b = pose_a.copy()
    pose_b[:3, 3] += 2.0 * pose_a[:3, 0]
    pair = StereoPair(
        r.render(pose_a, index=0), r.render(pose_b, index=1), pose_a, pose_b, r.camera,
        MotionErrorModel().covariance(2.0),
    )  # fmt: skip
    uv_a = r.project(((target - pose_a[:3, 3]) @ pose_a[:3, :3])[None])[0]
    want = r.project(((target - pose_b[:3, 3]) @ pose_b[:3, :3])[None])[0]
    return pair, uv_a, want, target


@pytest.mark.parametrize("defect", [1, 5])
def test_epipolar_search_finds_a_marked_defect_point_in_a_rendered_pair(defect):
    """A crack's edge end, 18 mm away, 2 mm baseline: found within 1.5 px, triangulated
    within 0.3 mm of the scene's point."""
    pair, uv_a, want, target = _rendered_pair(defect, 0.1)
    m = find_match(pair, uv_a)
    assert m.ok and np.linalg.norm(m.uv_b - want) < 1.5
    ps = PointSet(pair, uv_a[None], [m])
    assert np.linalg.norm(ps.points_base()[0] - target) < 0.3
    assert np.linalg.norm(pose_inverse(pair.pose_a) @ pair.pose_b - pair.relative) < 1e-12


def test_a_point_on_repetitive_texture_is_flagged_not_trusted():
    """Beside nick 0 the machining marks repeat along the search: the best NCC is a wrong
    place far off, and the match says it is ambiguous (the result is then unreliable)."""
    pair, uv_a, want, _ = _rendered_pair(0, 0.1)
    m = find_match(pair, uv_a)
    assert np.linalg.norm(m.uv_b - want) > 5 and not m.ok
    ps = PointSet(pair, np.stack([uv_a, uv_a + 30]), [m, m])
    res = ps.length(0, 1)
    assert not res.reliable and "not found" in res.advice


def test_baseline_keeps_clearance_and_prefers_texture():
    pose = np.eye(4)

    def wall_on_plus_x(points, radius):
        return float(np.min(3.0 - points[:, 0]) - radius)  # metal at x = 3 mm

    plan = plan_baseline(pose, wall_on_plus_x, length_mm=3.0, radius_mm=1.0)
    assert plan.move_base[0] < 2.0 - 1e-9 and plan.clearance_mm >= 0.5
    assert any("clearance" in r for r in plan.rejected)
    # Horizontal stripes: texture varies along y only, so the move must be along y.
    img = np.tile((np.arange(720) % 8 < 4).astype(np.uint8)[:, None] * 200, (1, 1280))
    free = plan_baseline(
        pose, lambda p, r: 10.0, length_mm=2.0, radius_mm=1.0, image=img,
        marks=np.array([[640.0, 360.0]]),
    )  # fmt: skip
    assert abs(free.move_base[1]) > 1.9
    with pytest.raises(ValueError, match="no sideways move"):
        plan_baseline(pose, lambda p, r: -1.0, length_mm=2.0, radius_mm=1.0)
    assert baseline_length(10.0) == 1.2 and baseline_length(100.0) == 5.0


def test_pair_round_trips_and_remeasures_identically(tmp_path):
    import json

    from ppcm_gui.measurement.record import PairFileError, load_pair, save_pair, sidecar_entry

    pair, uv_a, _, _ = _rendered_pair(1, 0.1)
    path = save_pair(tmp_path, "cap0001", pair)
    back = load_pair(path)
    np.testing.assert_array_equal(back.image_a, pair.image_a)
    np.testing.assert_array_equal(back.pose_b, pair.pose_b)
    marks = np.stack([uv_a, uv_a + np.array([0.0, 40.0])])
    first = PointSet.mark(pair, marks)
    again = PointSet.mark(back, marks)
    assert again.length().value == first.length().value
    entry = sidecar_entry(path.name, again, [again.length()])
    assert entry["results"][0]["unit"] == "mm" and json.dumps(entry)
    data = json.loads(path.read_text())
    data["schema_version"] = 9
    path.write_text(json.dumps(data))
    with pytest.raises(PairFileError, match="schema_version = 9"):
        load_pair(path)
    data["schema_version"] = 1
    data["image_a"] = "../etc/passwd"
    path.write_text(json.dumps(data))
    with pytest.raises(PairFileError, match="file name beside the pair"):
        load_pair(path)
    assert sorted(p.suffix for p in tmp_path.iterdir()) == [".json", ".png", ".png"]


def test_measurement_results_reach_the_capture_sidecar_and_the_report(tmp_path):
    from ppcm_gui.inspection import SessionInfo, SessionStore
    from ppcm_gui.inspection.report import write_report
    from ppcm_gui.measurement.record import result_lines, save_pair, sidecar_entry

    pair, uv_a, _, _ = _rendered_pair(1, 0.1)
    ps = PointSet.mark(pair, np.stack([uv_a, uv_a + np.array([0.0, 40.0])]))
    res = ps.length()
    session = SessionStore(tmp_path).create(SessionInfo("ESN-7", "HPC"))
    pair_file = save_pair(session.folder, "measure0001", pair).name
    entry = sidecar_entry(pair_file, ps, [res])
    session.capture(pair.image_a, extra={"measurement": entry})
    text = write_report(session).read_text(encoding="utf-8")
    (line,) = result_lines({"measurement": entry})
    assert line.startswith(f"length {res.value:.2f} ± {res.plus_minus:.2f} mm")
    assert line.replace("±", "&#177;") in text or line in text
    assert result_lines({"measurement": {"results": [{"kind": "length"}]}}) == []
