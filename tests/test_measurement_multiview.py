"""Multi-baseline stereo (``measurement/multiview.py``) against independent formulations: with
one further view it is the two-view estimate exactly; synthetic points projected with the lens
model into several views with known motion errors are triangulated back (exact data: exact
points; noisy data: the stated sigma against the simulated process); the posterior of all
motions against the linear-Gaussian update with analytic Jacobians; and on ray-cast images a
mark whose texture repeats along one baseline is found through the other."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.core.camera_model import FisheyeCamera
from ppcm_gui.measurement.measure import PointSet
from ppcm_gui.measurement.multiview import MultiPointSet, multi_matches
from ppcm_gui.measurement.multiview_match import depth_window
from ppcm_gui.measurement.stereo import (
    Match,
    StereoPair,
    find_match,
    motion_pixel_jacobian,
    perturbed_relative,
)

CAM = FisheyeCamera.borescope(1280, 720)
BLANK = np.zeros((720, 1280), np.uint8)

scenario = st.tuples(
    st.floats(12.0, 40.0),  # depth
    st.floats(1.0, 5.0),  # baseline
    st.floats(0.0, 2 * math.pi),  # first baseline direction
    st.integers(2, 4),  # points
    st.integers(0, 2**31 - 1),  # seed
)


def _cov(rng: np.random.Generator) -> np.ndarray:
    a = rng.normal(size=(6, 6))
    s = np.diag(np.concatenate([rng.uniform(0.05, 0.2, 3), rng.uniform(3e-4, 2e-3, 3)]))
    m = a @ a.T + 6 * np.eye(6)
    c = m / np.sqrt(np.outer(np.diag(m), np.diag(m)))
    out: np.ndarray = s @ c @ s
    return out


def _views(b: float, ang: float, covs: list[np.ndarray]) -> list[StereoPair]:
    out = []
    for k, cov in enumerate(covs):
        a = ang + k * math.pi / 2  # the second view about perpendicular to the first
        pose = np.eye(4)
        pose[:3, 3] = b * np.array([math.cos(a), math.sin(a), 0.0])
        out.append(StereoPair(BLANK, BLANK, np.eye(4), pose, CAM, cov))
    return out


def _points(depth, n, rng):
    c = np.array([0.15 * depth, -0.1 * depth, depth])
    return c + rng.normal(0.0, 1.0, (n, 3)) * [3.0, 3.0, 0.5]


def _observe(pair, pts, delta, match_px, rng):
    r, t = perturbed_relative(pair.relative, delta)
    uvb = CAM.project((pts - t) @ r) + rng.normal(0.0, match_px, (len(pts), 2))
    return [Match(u, 1.0, np.eye(2) * max(match_px, 0.05) ** 2, False, True) for u in uvb]


@settings(max_examples=15, deadline=None)
@given(scenario)
def test_one_further_view_is_the_two_view_estimate(sc):
    """N = 2 (A and B): the motion estimate, the points, every result's value and sigma and the
    reliability equal ``PointSet``'s."""
    depth, b, ang, n, seed = sc
    rng = np.random.default_rng(seed)
    cov = _cov(rng)
    (pair,) = _views(b, ang, [cov])
    pts = _points(depth, n, rng)
    delta = rng.multivariate_normal(np.zeros(6), cov)
    matches = _observe(pair, pts, delta, 0.7, rng)
    uva = CAM.project(pts)
    two = PointSet(pair, uva, matches)
    multi = MultiPointSet((pair,), uva, [matches])
    assert np.allclose(multi.solution.delta[0], two.solution.delta, atol=1e-9)
    assert np.allclose(multi.solution.motion_cov, two.solution.motion_cov, rtol=1e-6, atol=1e-15)
    assert multi.solution.dof == two.solution.dof
    assert math.isclose(multi.solution.chi2, two.solution.chi2, rel_tol=1e-6, abs_tol=1e-9)
    assert np.allclose(multi.points_cam(), two.points_cam(), atol=1e-9)
    for got, want in ((multi.length(0, 1), two.length(0, 1)),
                      (multi.polyline(list(range(n))), two.polyline(list(range(n))))):  # fmt: skip
        assert math.isclose(got.value, want.value, rel_tol=1e-9)
        assert math.isclose(got.sigma, want.sigma, rel_tol=1e-5)
        assert got.reliable == want.reliable


@settings(max_examples=15, deadline=None)
@given(scenario, st.integers(2, 3))
def test_exact_projections_into_several_views_triangulate_back(sc, m):
    """Points projected with the lens model into every view at its measured pose (zero motion
    error, exact pixels): the estimate is the measured poses, the points are the true ones,
    the fit's residual is nil."""
    depth, b, ang, n, seed = sc
    rng = np.random.default_rng(seed)
    views = _views(b, ang, [_cov(rng) for _ in range(m)])
    pts = _points(depth, n, rng)
    matches = [_observe(p, pts, np.zeros(6), 0.0, rng) for p in views]
    ps = MultiPointSet(tuple(views), CAM.project(pts), matches)
    assert np.allclose(ps.points_cam(), pts, atol=1e-6)
    assert np.allclose(ps.solution.delta, 0.0, atol=1e-7)
    assert ps.solution.chi2 < 1e-8
    assert ps.solution.dof == 2 * m * n - n
    assert np.allclose(ps.weights.sum(axis=0), 1.0)


@settings(max_examples=15, deadline=None)
@given(scenario)
def test_posterior_of_all_motions_equals_the_kalman_update(sc):
    """Two views: the posterior of the 12 motion parameters from the Gauss-Newton (numeric
    Jacobians) vs the covariance form of the linear-Gaussian update with
    ``motion_pixel_jacobian`` and the lens's analytic Jacobian, depths shared."""
    depth, b, ang, n, seed = sc
    rng = np.random.default_rng(seed)
    covs = [_cov(rng), _cov(rng)]
    views = _views(b, ang, covs)
    pts = _points(depth, n, rng)
    mc = np.diag([0.5, 0.9])
    matches = [
        [Match(mt.uv_b, 1.0, mc, False, True) for mt in _observe(p, pts, np.zeros(6), 0.0, rng)]
        for p in views
    ]
    sol = MultiPointSet(tuple(views), CAM.project(pts), matches).solution
    rays = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    h = np.zeros((4 * n, 12 + n))
    for k, p in enumerate(views):
        rel = p.relative
        jm = motion_pixel_jacobian(CAM, rel, pts)
        xb = (pts - rel[:3, 3]) @ rel[:3, :3]
        jz = np.einsum("nij,jk,nk->ni", CAM.project_jacobian(xb), rel[:3, :3].T, rays)
        for i in range(n):
            r0 = 2 * n * k + 2 * i
            h[r0 : r0 + 2, 6 * k : 6 * k + 6] = jm[i]
            h[r0 : r0 + 2, 12 + i] = jz[i]
    p0 = np.zeros((12 + n, 12 + n))
    p0[:6, :6], p0[6:12, 6:12] = covs
    p0[12:, 12:] = 1e8 * np.eye(n)
    s = h @ p0 @ h.T + np.kron(np.eye(2 * n), mc)
    post = p0 - p0 @ h.T @ np.linalg.solve(s, h @ p0)
    sd = np.sqrt(np.diag(p0[:12, :12]))
    got, want = sol.motion_cov / np.outer(sd, sd), post[:12, :12] / np.outer(sd, sd)
    assert np.allclose(got, want, atol=2e-3)


@settings(max_examples=5, deadline=None, derandomize=True)  # statistical: the same draws
@given(scenario)
def test_stated_length_sigma_covers_the_simulated_three_view_process(sc):
    """True motion errors drawn from each view's prior, match noise: the RMS of the length
    error over the draws against the stated sigma; and the third view's sigma is below the
    two-view one (the along-baseline scale errors of the two moves partly average)."""
    depth, b, ang, _, seed = sc
    rng = np.random.default_rng(seed)
    covs = [_cov(rng), _cov(rng)]
    views = _views(b, ang, covs)
    pts = _points(depth, 2, rng)
    uva = CAM.project(pts)
    truth = float(np.linalg.norm(pts[1] - pts[0]))
    errs, sig3, sig2 = [], [], []
    for _ in range(40):
        matches = [
            _observe(p, pts, rng.multivariate_normal(np.zeros(6), c), 0.7, rng)
            for p, c in zip(views, covs, strict=True)
        ]
        res = MultiPointSet(tuple(views), uva, matches).length()
        errs.append(res.value - truth)
        sig3.append(res.sigma)
        sig2.append(PointSet(views[0], uva, matches[0]).length().sigma)
    rms, stated = float(np.sqrt(np.mean(np.square(errs)))), float(np.median(sig3))
    # 40 draws: the RMS is within about +-25 % of the true sigma (3 sd of a chi(40) ratio)
    assert 0.6 * stated < rms < 1.45 * stated
    assert np.median(sig3) < np.median(sig2)


def test_depth_window_contains_the_true_depth_under_the_motion_prior():
    """The window from a match in view B at the measured pose contains the true depth for
    nearly every motion error drawn from the prior (3 sigma)."""
    rng = np.random.default_rng(3)
    cov = np.diag([0.1**2] * 3 + [1e-3**2] * 3)
    (pair,) = _views(2.5, 0.3, [cov])
    x = np.array([2.0, -1.0, 20.0])
    uva = CAM.project(x[None])[0]
    inside = 0
    for _ in range(200):
        delta = rng.multivariate_normal(np.zeros(6), cov)
        uvb = _observe(pair, x[None], delta, 0.0, rng)[0].uv_b
        _, lo, hi = depth_window(pair, uva, uvb, 0.5 * np.eye(2))
        inside += lo <= np.linalg.norm(x) <= hi
    assert inside >= 196


# ---------------------------------------------------------------- ray-cast images

PLANE_Z = 20.0
PERIOD_MM = 0.9  # ~33 px at 20 mm along x: rivals along view B's curve


def _texture(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A grating along x (period PERIOD_MM) plus random texture along y only: unique along y,
    periodic along x."""
    rng = np.random.default_rng(7)
    out = 3.0 * np.cos(2 * np.pi * x / PERIOD_MM)
    for _ in range(24):
        w = rng.uniform(2.0, 14.0) * rng.choice([-1, 1])
        out += 0.7 * np.cos(w * y + rng.uniform(0, 6.3))
    return out


def _render(pose: np.ndarray) -> np.ndarray:
    v, u = np.mgrid[0:720, 0:1280].astype(float)
    d = CAM.unproject(np.stack([u, v], -1)) @ pose[:3, :3].T
    s = (PLANE_Z - pose[2, 3]) / d[..., 2]
    p = pose[:3, 3] + s[..., None] * d
    img = 128 + 16 * _texture(p[..., 0], p[..., 1])
    out: np.ndarray = np.clip(img, 0, 255).astype(np.uint8)
    return out


def test_a_mark_repeating_along_one_baseline_is_found_through_the_other():
    """Baseline B along x (the grating's direction: rivals one period along B's curve, at other
    depths), baseline C along y: C alone is unambiguous; its depth window then excludes B's
    rivals, and both views find the true place; the length uses both."""
    cov = np.diag([0.08**2] * 3 + [2e-4**2] * 3)
    img_a = _render(np.eye(4))
    views = []
    truths = []
    for move, err in (([2.5, 0.0, 0.0], [0.05, -0.04, 0.0]), ([0.0, 2.5, 0.0], [-0.03, 0.05, 0])):
        pose = np.eye(4)
        pose[:3, 3] = move
        true = pose.copy()
        true[:3, 3] += err
        views.append(StereoPair(img_a, _render(true), np.eye(4), pose, CAM, cov, 0.5))
        truths.append(true)
    pts = np.array([[-2.0, 0.5, PLANE_Z], [2.5, 0.4, PLANE_Z]])
    uva = CAM.project(pts)
    assert not any(find_match(views[0], p).ok for p in uva)  # the grating along B's curve
    got = multi_matches(views, uva)
    for k, true in enumerate(truths):
        want = CAM.project(pts - true[:3, 3])
        assert all(m.ok for m in got[k])
        assert np.linalg.norm(np.array([m.uv_b for m in got[k]]) - want, axis=1).max() < 1.0
    res = MultiPointSet(tuple(views), uva, got).length()
    assert res.reliable and abs(res.value - 4.5) < res.plus_minus


def test_views_must_share_view_a():
    """Views of another view A (pose) are refused, naming the view; the same A is accepted."""
    (p,) = _views(2.0, 0.0, [np.eye(6) * 1e-4])
    same = StereoPair(BLANK, BLANK, np.eye(4), p.pose_b, CAM, p.motion_cov)
    assert MultiPointSet.mark((p, same), [[640.0, 360.0]]).m == 2
    moved = np.eye(4)
    moved[0, 3] = 1.0
    bad = StereoPair(BLANK, BLANK, moved, p.pose_b, CAM, p.motion_cov)
    with pytest.raises(ValueError, match="view 2"):
        MultiPointSet.mark((p, bad), [[640.0, 360.0]])


# ---------------------------------------------------------------- on disk


def _three_views():
    rng = np.random.default_rng(5)
    img_a = rng.integers(0, 255, (720, 1280), dtype=np.uint8)
    views = []
    for k, move in enumerate(([2.0, 0.0, 0.0], [0.0, 2.0, 0.0])):
        pose = np.eye(4)
        pose[:3, 3] = move
        img = rng.integers(0, 255, (720, 1280), dtype=np.uint8)
        views.append(StereoPair(img_a, img, np.eye(4), pose, CAM, np.eye(6) * (k + 1) * 1e-4))
    return tuple(views)


def test_a_three_view_file_round_trips_and_a_pair_file_stays_schema_1(tmp_path):
    import json

    from ppcm_gui.measurement.record import (
        PairFileError,
        load_pair,
        load_views,
        save_pair,
        save_views,
    )

    views = _three_views()
    path = save_views(tmp_path, "m1", views)
    data = json.loads(path.read_text())
    assert data["schema_version"] == 2 and len(data["views"]) == 2
    back = load_views(path)
    assert len(back) == 2
    for got, want in zip(back, views, strict=True):
        np.testing.assert_array_equal(got.image_a, want.image_a)
        np.testing.assert_array_equal(got.image_b, want.image_b)
        np.testing.assert_array_equal(got.pose_b, want.pose_b)
        np.testing.assert_array_equal(got.motion_cov, want.motion_cov)
    np.testing.assert_array_equal(load_pair(path).image_b, views[0].image_b)  # A and B
    # One further view: the old format, loadable by old consoles and by load_views.
    old = save_pair(tmp_path, "m0", views[0])
    d0 = json.loads(old.read_text())
    assert d0["schema_version"] == 1 and "views" not in d0 and d0["image_b"] == "m0_B.png"
    assert len(load_views(old)) == 1
    np.testing.assert_array_equal(load_views(old)[0].pose_b, views[0].pose_b)
    # A damaged view is refused with the key.
    data["views"][1]["image"] = "../x.png"
    path.write_text(json.dumps(data))
    with pytest.raises(PairFileError, match=r"views\[1\]\.image"):
        load_views(path)
    data["views"] = data["views"][:1]
    path.write_text(json.dumps(data))
    with pytest.raises(PairFileError, match="2 to 8 views"):
        load_views(path)


def test_mark_views_gives_the_two_view_set_for_one_view_and_the_multi_set_for_more():
    from ppcm_gui.measurement.multiview import mark_views

    views = _three_views()
    marks = [[640.0, 360.0], [700.0, 380.0]]
    assert isinstance(mark_views(views[:1], marks), PointSet)
    ps = mark_views(views, marks)
    assert isinstance(ps, MultiPointSet) and ps.views == views


@settings(max_examples=10, deadline=None, derandomize=True)
@given(scenario, st.floats(-400.0, 400.0))
def test_a_view_that_disagrees_grossly_is_flagged_never_raised(sc, shift_px):
    """View C's matches displaced by 80 to 400 pixels (a wrong match trusted): the fit either
    fails the consistency test or, when it cannot converge (a point pulled behind a view), says
    so; the result is unreliable and nothing raises. (At 40 px a weak geometry, a 1 mm baseline
    12 mm from the blade, can absorb the shift into view C's motion prior: 1 of 150 random
    scenarios came out consistent and reliable; a with-hogs run drew such a case.)"""
    depth, b, ang, n, seed = sc
    if abs(shift_px) < 80.0:
        shift_px = 80.0 if shift_px >= 0 else -80.0
    rng = np.random.default_rng(seed)
    covs = [_cov(rng), _cov(rng)]
    views = _views(b, ang, covs)
    pts = _points(depth, n, rng)
    matches = [_observe(p, pts, np.zeros(6), 0.3, rng) for p in views]
    off = np.array([shift_px, 0.5 * shift_px])
    matches[1] = [Match(m.uv_b + off, 1.0, m.cov_px, False, True)
                  for m in matches[1]]  # fmt: skip
    ps = MultiPointSet(tuple(views), CAM.project(pts), matches)
    assert not ps.consistent
    assert not ps.length(0, 1).reliable
