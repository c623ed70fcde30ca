"""The joint estimate of a pair's motion error and points (``measurement/joint.py``) against
independent formulations: synthetic projections with a known motion error (the estimate and
its covariance), the linear-Gaussian (Kalman) conditioning with the analytic Jacobians, the
chi-square table, and the joint match on a ray-cast plane whose grating makes one mark
ambiguous on its own."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from ppcm_gui.core.camera_model import FisheyeCamera
from ppcm_gui.measurement.joint import chi2_quantile, chi2_survival, joint_matches, problem_for
from ppcm_gui.measurement.measure import PointSet
from ppcm_gui.measurement.stereo import (
    Match,
    StereoPair,
    find_match,
    motion_pixel_jacobian,
    perturbed_relative,
)
from ppcm_gui.measurement.uncertainty import RELIABLE_REL

CAM = FisheyeCamera.borescope(1280, 720)
BLANK = np.zeros((720, 1280), np.uint8)

scenario = st.tuples(
    st.floats(12.0, 40.0),  # depth
    st.floats(1.0, 5.0),  # baseline
    st.floats(0.0, 2 * math.pi),  # baseline direction
    st.integers(1, 4),  # points
    st.integers(0, 2**31 - 1),  # seed
)


def _pair(depth: float, b: float, ang: float, cov: np.ndarray) -> StereoPair:
    pose_b = np.eye(4)
    pose_b[:3, 3] = b * np.array([math.cos(ang), math.sin(ang), 0.0])
    return StereoPair(BLANK, BLANK, np.eye(4), pose_b, CAM, cov)


def _cov(rng: np.random.Generator) -> np.ndarray:
    """A random full-rank motion covariance of the kinematic model's size (0.05-0.2 mm,
    0.3-2 mrad), correlated."""
    a = rng.normal(size=(6, 6))
    s = np.diag(np.concatenate([rng.uniform(0.05, 0.2, 3), rng.uniform(3e-4, 2e-3, 3)]))
    m = a @ a.T + 6 * np.eye(6)
    c = m / np.sqrt(np.outer(np.diag(m), np.diag(m)))
    out: np.ndarray = s @ c @ s
    return out


def _observe(pair, pts, delta, match_px, rng):
    r, t = perturbed_relative(pair.relative, delta)
    uva = CAM.project(pts)
    uvb = CAM.project((pts - t) @ r) + rng.normal(0.0, match_px, (len(pts), 2))
    return uva, [Match(u, 1.0, np.eye(2) * match_px**2, False, True) for u in uvb]


def _points(depth, n, rng):
    c = np.array([0.15 * depth, -0.1 * depth, depth])
    return c + rng.normal(0.0, 1.0, (n, 3)) * [3.0, 3.0, 0.5]


@settings(max_examples=6, deadline=None, derandomize=True)  # statistical: the same draws every run
@given(scenario)
@example((21.260433536797095, 2.00001, 3.782293375689122, 3, 250))  # the worst draw seen
def test_estimated_motion_recovers_the_known_error_within_its_covariance(sc):
    """Draw the true motion error from the prior, project exactly, add match noise: the
    estimate's Mahalanobis distance under its stated posterior is chi-square(6) (mean 6) over
    the draws, and the posterior is never wider than the prior."""
    depth, b, ang, n, seed = sc
    rng = np.random.default_rng(seed)
    cov = _cov(rng)
    pair = _pair(depth, b, ang, cov)
    z2 = []
    for _ in range(80):
        pts = _points(depth, n, rng)
        delta = rng.multivariate_normal(np.zeros(6), cov)
        uva, matches = _observe(pair, pts, delta, 0.7, rng)
        sol = PointSet(pair, uva, matches).solution
        e = sol.delta - delta
        z2.append(float(e @ np.linalg.solve(sol.motion_cov, e)))
        assert np.all(np.linalg.eigvalsh(cov - sol.motion_cov) > -1e-12 * np.trace(cov))
        assert sol.dof == n
    # Mean of 80 chi-square(6) draws: sd sqrt(12 / 80) = 0.39, 3.5 sd = 1.4; plus 15 % of 6
    # (0.9) for the linearisation: over 200 draws the worst geometries found (3 points, 2-4 mm
    # baselines at 21 mm) give a mean of 6.5-6.6, and one 80-draw run of them 7.7. A posterior
    # overconfident by half (mean 9) or conservative by half (mean 3) still fails.
    assert 6.0 - 2.3 < np.mean(z2) < 6.0 + 2.3


@settings(max_examples=20, deadline=None)
@given(scenario)
def test_posterior_equals_the_kalman_update_with_analytic_jacobians(sc):
    """Information form of the Gauss-Newton (numeric Jacobians, whitened) vs the covariance
    form of a linear-Gaussian update: state [motion, depths] with a flat depth prior, the
    observation Jacobians from ``motion_pixel_jacobian`` and the lens's analytic one."""
    depth, b, ang, n, seed = sc
    rng = np.random.default_rng(seed)
    cov = _cov(rng)
    pair = _pair(depth, b, ang, cov)
    pts = _points(depth, n, rng)
    uva, matches = _observe(pair, pts, np.zeros(6), 1e-9, rng)
    matches = [Match(m.uv_b, 1.0, np.diag([0.5, 0.9]), False, True) for m in matches]
    sol = PointSet(pair, uva, matches).solution
    rel = pair.relative
    jm = motion_pixel_jacobian(CAM, rel, pts)  # (n, 2, 6)
    rays = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    jz = np.einsum("nij,jk,nk->ni", CAM.project_jacobian((pts - rel[:3, 3]) @ rel[:3, :3]),
                   rel[:3, :3].T, rays)  # fmt: skip
    h = np.zeros((2 * n, 6 + n))
    for i in range(n):
        h[2 * i : 2 * i + 2, :6] = jm[i]
        h[2 * i : 2 * i + 2, 6 + i] = jz[i]
    p0 = np.zeros((6 + n, 6 + n))
    p0[:6, :6] = cov
    p0[6:, 6:] = 1e8 * np.eye(n)
    s = h @ p0 @ h.T + np.kron(np.eye(n), np.diag([0.5, 0.9]))
    post = p0 - p0 @ h.T @ np.linalg.solve(s, h @ p0)
    sd = np.sqrt(np.diag(cov))
    got, want = sol.motion_cov / np.outer(sd, sd), post[:6, :6] / np.outer(sd, sd)
    assert np.allclose(got, want, atol=2e-3)
    # exact data, zero motion: the estimate is the measured pose and the fit is perfect
    assert np.allclose(sol.delta[:3], 0.0, atol=1e-6) and sol.chi2 < 1e-6


@settings(max_examples=8, deadline=None, derandomize=True)  # statistical: the same draws every run
@given(scenario, st.floats(0.5, 1.2))
def test_stated_length_uncertainty_covers_the_simulated_process(sc, tension):
    """The whole process simulated independently of the propagation: true motion error from
    the prior, the inspector's click off the feature (the matcher then follows the surface
    point under the click: a plane through the feature), match noise; the estimator's errors
    against the true length, RMS vs the stated sigma."""
    depth, b, ang, _, seed = sc
    rng = np.random.default_rng(seed)
    cov = _cov(rng) * tension**-2
    pair = _pair(depth, b, ang, cov)
    pts = _points(depth, 2, rng)
    truth = float(np.linalg.norm(pts[1] - pts[0]))
    uva, matches = _observe(pair, pts, np.zeros(6), 1e-9, rng)
    matches = [Match(m.uv_b, 1.0, np.eye(2) * 0.7**2, False, True) for m in matches]
    stated = PointSet(pair, uva, matches, mark_px=0.3).length()
    errs = []
    for _ in range(150):
        delta = rng.multivariate_normal(np.zeros(6), cov)
        clicked = CAM.project(pts) + rng.normal(0.0, 0.3, (2, 2))
        ray = CAM.unproject(clicked)
        under = ray * (pts[:, 2] / ray[:, 2])[:, None]  # the surface point under the click
        _, ms = _observe(pair, under, delta, 0.7, rng)
        ps = PointSet(pair, clicked, ms, mark_px=0.3)
        p = ps.points_cam()
        errs.append(float(np.linalg.norm(p[1] - p[0])) - truth)
    rms = float(np.sqrt(np.mean(np.square(errs))))
    if not stated.reliable:
        # Beyond the reliability limits the propagation is not linear enough to be trusted
        # (a 20 % sigma at a 1.4 mm baseline and slack tendons under-stated by 20 %): it only
        # has to say so. Reliable results (10 %, or 0.25 mm up to 40 %) must be right.
        assert stated.plus_minus > RELIABLE_REL * stated.value
        return
    # 150 draws: the RMS is known to ~6 %; under-stating is the dangerous side.
    assert 0.8 * rms <= stated.sigma <= 1.3 * rms
    parts = sum(v**2 for v in stated.budget.values())
    assert parts == pytest.approx(stated.sigma**2, rel=1e-6)


def test_chi2_quantiles_match_the_table():
    table = {1: 10.828, 2: 13.816, 3: 16.266, 6: 22.458, 10: 29.588}
    for k, q in table.items():
        assert chi2_quantile(0.999, k) == pytest.approx(q, abs=2e-3)
    assert chi2_quantile(0.95, 1) == pytest.approx(3.841, abs=2e-3)
    # the odd and even closed forms against the exponential (k=2) and the normal tail (k=1)
    assert chi2_survival(3.0, 2) == pytest.approx(math.exp(-1.5))
    assert chi2_survival(4.0, 1) == pytest.approx(math.erfc(math.sqrt(2.0)))


def test_a_pair_far_off_its_motion_model_is_flagged_inconsistent():
    """The true motion error 8 sigma of the model off: the fit's chi-square says so and the
    result is unreliable with advice naming the motion model."""
    rng = np.random.default_rng(3)
    cov = np.diag([0.02**2] * 3 + [2e-4**2] * 3)
    pair = _pair(20.0, 2.5, 0.3, cov)
    pts = _points(20.0, 3, rng)
    uva, matches = _observe(pair, pts, np.array([0.0, 0.16, 0.05, 0, 0, 0]), 0.3, rng)
    ps = PointSet(pair, uva, matches)
    assert not ps.consistent
    res = ps.length(0, 1)
    assert not res.reliable and "motion model" in res.advice
    uva, matches = _observe(pair, pts, np.array([0.0, 0.02, 0.0, 0, 0, 0]), 0.3, rng)
    assert PointSet(pair, uva, matches).consistent


def test_an_untrusted_match_does_not_move_the_motion_estimate():
    rng = np.random.default_rng(5)
    cov = np.diag([0.1**2] * 3 + [1e-3**2] * 3)
    pair = _pair(20.0, 2.5, 0.0, cov)
    pts = _points(20.0, 3, rng)
    uva, matches = _observe(pair, pts, np.array([0.0, 0.1, 0.0, 0, 0, 0]), 0.5, rng)
    base = problem_for(pair, uva[:2], matches[:2]).solve(np.zeros(6), [m.uv_b for m in matches[:2]])
    wrong = Match(matches[2].uv_b + np.array([0.0, 15.0]), 0.95, matches[2].cov_px, True, True)
    ps = PointSet(pair, uva, [*matches[:2], wrong])
    assert np.allclose(ps.solution.delta, base.delta, atol=1e-9)
    assert ps.solution.dof == 2 and np.isfinite(ps.points_cam()[2]).all()


# ---------------------------------------------------------------- the joint match on images

PLANE_Z = 20.0
PERIOD_MM = 0.30  # ~11 px at 20 mm: a rival one period across the curve


def _texture(x: np.ndarray, y: np.ndarray, left_period: float | None = None) -> np.ndarray:
    """For x > 0 random along x plus a grating along y (a match there is unique along the
    curve, periodic across it); for x < 0 random 2-D texture, or another grating."""
    rng = np.random.default_rng(42)
    out = np.zeros_like(x)
    left = x < 0
    for _ in range(24):
        w = rng.uniform(2.0, 14.0, 2) * rng.choice([-1, 1], 2)
        phase = rng.uniform(0, 6.3)
        if left_period is None:
            out += np.where(left, np.cos(w[0] * x + w[1] * y + phase), 0.0)
        else:
            out += np.where(left, 0.6 * np.cos(w[0] * x + phase), 0.0)
        out += np.where(~left, 0.6 * np.cos(w[0] * x + phase + 1.0), 0.0)
    out += np.where(~left, 3.0 * np.cos(2 * np.pi * y / PERIOD_MM), 0.0)
    if left_period is not None:
        out += np.where(left, 3.0 * np.cos(2 * np.pi * y / left_period), 0.0)
    return out


def _render(pose: np.ndarray, left_period: float | None = None) -> np.ndarray:
    """The plane z = PLANE_Z (camera-A frame) seen from ``pose`` (camera in A), ray-cast."""
    v, u = np.mgrid[0:720, 0:1280].astype(float)
    d = CAM.unproject(np.stack([u, v], -1)) @ pose[:3, :3].T
    s = (PLANE_Z - pose[2, 3]) / d[..., 2]
    p = pose[:3, 3] + s[..., None] * d
    img = 128 + 18 * _texture(p[..., 0], p[..., 1], left_period)
    out: np.ndarray = np.clip(img, 0, 255).astype(np.uint8)
    return out


def test_the_joint_match_resolves_a_mark_the_prior_band_leaves_ambiguous():
    """Baseline along x, the true move 0.17 mm off in y (~6 px across the curves): the grating
    mark alone has rivals one period away inside its prior band (ambiguous); the textured mark
    is found alone, its offset narrows the band, and the grating mark is then found at its
    true place. With one mark the joint match is the single search."""
    # x (along the baseline) is a scale error no image offset can see: kept small here
    cov = np.diag([0.03**2, 0.15**2, 0.15**2] + [1e-5**2] * 3)
    pose_b = np.eye(4)
    pose_b[:3, 3] = [2.5, 0.0, 0.0]
    true_b = pose_b.copy()
    true_b[:3, 3] += [0.0, 0.17, 0.0]
    pair = StereoPair(_render(np.eye(4)), _render(true_b), np.eye(4), pose_b, CAM, cov, 0.5)
    pts = np.array([[-2.5, 0.5, PLANE_Z], [2.5, 0.4, PLANE_Z]])
    uva = CAM.project(pts)
    want = CAM.project(pts - true_b[:3, 3])
    alone = [find_match(pair, p) for p in uva]
    assert alone[0].ok and np.linalg.norm(alone[0].uv_b - want[0]) < 1.0
    assert not alone[1].ok  # the grating: rivals in the prior band
    joint = joint_matches(pair, uva)
    assert all(m.ok for m in joint)
    assert np.linalg.norm(joint[1].uv_b - want[1]) < 1.0
    single = joint_matches(pair, uva[1:])
    assert single[0].ok == alone[1].ok and np.allclose(single[0].uv_b, alone[1].uv_b)
    res = PointSet(pair, uva, joint).length()
    assert res.reliable and abs(res.value - 5.0) < res.plus_minus


def _grating_pair(left_period: float) -> tuple[StereoPair, np.ndarray, np.ndarray]:
    cov = np.diag([0.03**2, 0.15**2, 0.15**2] + [1e-5**2] * 3)
    pose_b = np.eye(4)
    pose_b[:3, 3] = [2.5, 0.0, 0.0]
    true_b = pose_b.copy()
    true_b[:3, 3] += [0.0, 0.17, 0.0]
    img_a, img_b = _render(np.eye(4), left_period), _render(true_b, left_period)
    pair = StereoPair(img_a, img_b, np.eye(4), pose_b, CAM, cov, 0.5)
    pts = np.array([[-2.5, 0.5, PLANE_Z], [2.5, 0.4, PLANE_Z]])
    return pair, CAM.project(pts), CAM.project(pts - true_b[:3, 3])


def test_two_ambiguous_marks_are_resolved_by_the_one_consistent_hypothesis():
    """Both marks on gratings of different periods (0.47 and 0.30 mm): each alone has a rival
    in its prior band; only the true candidate of one predicts a peak of the other (a wrong
    one shifts it by 11 px where the other's peaks are 17 px apart)."""
    pair, uva, want = _grating_pair(0.47)
    assert not any(find_match(pair, p).ok for p in uva)
    joint = joint_matches(pair, uva)
    assert all(m.ok for m in joint)
    assert np.linalg.norm(np.array([m.uv_b for m in joint]) - want, axis=1).max() < 1.0


def test_two_marks_on_one_period_stay_ambiguous():
    """Both on gratings of the same period: every candidate of one predicts a peak of the
    other, so no hypothesis is the only consistent one, and no size is given."""
    pair, uva, _ = _grating_pair(PERIOD_MM)
    joint = joint_matches(pair, uva)
    assert not all(m.ok for m in joint)
    assert not PointSet(pair, uva, joint).length().reliable
