"""The band search around the epipolar curve: its half-width model (motion error projected
to pixels) against independent formulations, and the search on rendered views whose true
pose differs from the measured one."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.core.camera_model import FisheyeCamera, pose_inverse, rotation_vector_matrix
from ppcm_gui.devices.sim.endoscope import look_at
from ppcm_gui.measurement.measure import PointSet
from ppcm_gui.measurement.stereo import (
    StereoPair,
    band_sigma_px,
    epipolar_samples,
    find_match,
    motion_pixel_jacobian,
    perturbed_relative,
    reversed_motion_cov,
)
from tests.test_measurement_stereo import _compressor

CAM = FisheyeCamera.borescope(1280, 720)

vec3 = st.tuples(*[st.floats(-1.0, 1.0)] * 3).map(np.array)


def _rel(rv: np.ndarray, t: np.ndarray) -> np.ndarray:
    rel = np.eye(4)
    rel[:3, :3] = rotation_vector_matrix(0.1 * rv)
    rel[:3, 3] = 4.0 * t
    return rel


def _project_b(rel: np.ndarray, delta: np.ndarray, x_a: np.ndarray) -> np.ndarray:
    r, t = perturbed_relative(rel, delta)
    return CAM.project(((x_a - t) @ r)[None])[0]


@settings(max_examples=40, deadline=None)
@given(vec3, vec3, vec3, st.floats(8.0, 60.0))
def test_motion_pixel_jacobian_matches_finite_differences(rv, t, ray, depth):
    """Analytic chain (x_b's derivative, camera Jacobian) vs central differences of the
    projection through ``perturbed_relative`` (the rotation-vector exponential)."""
    rel = _rel(rv, t)
    d = np.array([0.5 * ray[0], 0.5 * ray[1], 1.0])
    x_a = depth * d / np.linalg.norm(d)
    jac = motion_pixel_jacobian(CAM, rel, x_a[None])[0]
    fd = np.zeros((2, 6))
    for i in range(6):
        h = np.zeros(6)
        h[i] = 1e-5 if i < 3 else 1e-6
        fd[:, i] = (_project_b(rel, h, x_a) - _project_b(rel, -h, x_a)) / (2 * h[i])
    assert np.allclose(jac, fd, rtol=1e-3, atol=1e-2 * np.abs(fd).max())


@settings(max_examples=30, deadline=None)
@given(vec3, vec3, vec3, st.integers(0, 2**31 - 1))
def test_reversed_motion_cov_matches_the_exact_inverse(rv, t, sig, seed):
    """The reversed pair's covariance vs Monte Carlo of the exact inverse of the perturbed
    relative pose (small errors: first order holds)."""
    rel = _rel(rv, t)
    s = np.concatenate([0.05 + 0.05 * np.abs(sig), 1e-3 * (1 + np.abs(sig))])
    cov = np.diag(s**2)
    rng = np.random.default_rng(seed)
    inv = pose_inverse(rel)
    out = []
    for delta in rng.multivariate_normal(np.zeros(6), cov, 3000):
        r, tt = perturbed_relative(rel, delta)
        p = np.eye(4)
        p[:3, :3], p[:3, 3] = r, tt
        q = pose_inverse(p)
        dr = q[:3, :3] @ inv[:3, :3].T
        angle = math.acos(np.clip((np.trace(dr) - 1) / 2, -1, 1))
        axis = np.array([dr[2, 1] - dr[1, 2], dr[0, 2] - dr[2, 0], dr[1, 0] - dr[0, 1]])
        rvec = axis * (0.5 * angle / math.sin(angle)) if angle > 1e-12 else 0.5 * axis
        out.append(np.concatenate([q[:3, 3] - inv[:3, 3], rvec]))
    mc = np.cov(np.array(out).T)
    want = reversed_motion_cov(rel, cov)
    sd = np.sqrt(np.diag(want))
    assert np.allclose(mc / np.outer(sd, sd), want / np.outer(sd, sd), atol=0.12)


@settings(max_examples=15, deadline=None)
@given(vec3, st.floats(12.0, 40.0), st.integers(0, 2**31 - 1))
def test_band_sigma_matches_monte_carlo_of_the_distance_off_the_curve(ray, depth, seed):
    """Predicted 1-sigma across the curve vs the spread of the true point's signed distance
    from the curve of the measured poses, motion errors drawn from the covariance."""
    pose_b = np.eye(4)
    pose_b[:3, 3] = [2.5, 0.0, 0.0]
    cov = np.diag([0.1**2] * 3 + [1e-3**2] * 3)
    img = np.zeros((720, 1280), np.uint8)
    pair = StereoPair(img, img, np.eye(4), pose_b, CAM, cov)
    d = np.array([0.4 * ray[0], 0.4 * ray[1], 1.0])
    uv_a = CAM.project((depth * d)[None])[0]
    curve, depths = epipolar_samples(pair, uv_a, (3.0, 200.0), step_px=0.2, margin=0)
    k = int(np.argmin(np.abs(depths - depth * np.linalg.norm(d))))
    sig = band_sigma_px(pair, uv_a, curve, depths)[k]
    tangent = curve[min(k + 1, len(curve) - 1)] - curve[max(k - 1, 0)]
    normal = np.array([-tangent[1], tangent[0]]) / np.linalg.norm(tangent)
    rng = np.random.default_rng(seed)
    x_a = depth * d
    dist = [
        (_project_b(pair.relative, delta, x_a) - curve[k]) @ normal
        for delta in rng.multivariate_normal(np.zeros(6), cov, 2000)
    ]
    assert abs(np.std(dist) / sig - 1) < 0.15


def _offset_pair(error_mm: float, cov: np.ndarray):
    """18 mm from a crack end, 2 mm baseline; view B rendered 'error_mm' off the measured
    pose across the baseline (camera y): the true match is off the measured curve."""
    scene, r = _compressor()
    d = scene.defects[1]
    target = scene.blade_point(d.stage, d.blade, d.span, 0.1)
    n = scene.T_base_engine[:3, :3] @ scene.blades.normal[scene.blade_id(d.stage, d.blade)]
    side = 1.0 if scene.clearance((target + 18 * n)[None], 1.0) > 0 else -1.0
    pose_a = look_at(target + 18.0 * side * n, target)
    pose_b = pose_a.copy()
    pose_b[:3, 3] += 2.0 * pose_a[:3, 0]
    true_b = pose_b.copy()
    true_b[:3, 3] += error_mm * pose_a[:3, 1]
    pair = StereoPair(
        r.render(pose_a, index=0), r.render(true_b, index=1), pose_a, pose_b, r.camera, cov
    )
    uv_a = r.project(((target - pose_a[:3, 3]) @ pose_a[:3, :3])[None])[0]
    want = r.project(((target - true_b[:3, 3]) @ true_b[:3, :3])[None])[0]
    return pair, uv_a, want, target


def test_band_search_finds_a_match_the_motion_error_moved_off_the_curve():
    """0.3 mm off at 18 mm (~12 px off the curve), motion sigma 0.15 mm: found within 1.5 px,
    its offset reported; the joint fit finds the pair consistent with its motion model and
    the point within its stated error."""
    cov = np.diag([0.15**2] * 3 + [1e-3**2] * 3)
    pair, uv_a, want, target = _offset_pair(0.3, cov)
    m = find_match(pair, uv_a)
    assert m.ok and np.linalg.norm(m.uv_b - want) < 1.5
    assert 8.0 < m.offset_px < 16.0 and m.band_sigma_px > 4.0
    ps = PointSet(pair, uv_a[None], [m])
    assert ps.consistent
    err = np.linalg.norm(ps.points_base()[0] - target)
    assert ps.point_sigma_mm().shape == (1,)
    assert err < 3 * ps.point_sigma_mm()[0]


def test_a_match_outside_a_narrow_band_is_not_returned_as_found():
    """The same view with a model that claims 10 um: the band is ~2 px wide, the true match
    12 px off: no gross error comes back as a good match."""
    cov = np.diag([0.01**2] * 3 + [1e-5**2] * 3)
    pair, uv_a, want, _ = _offset_pair(0.3, cov)
    m = find_match(pair, uv_a)
    assert not m.ok or np.linalg.norm(m.uv_b - want) < 1.5


@settings(max_examples=40, deadline=None)
@given(st.floats(4.0, 14.0), st.floats(1.5, 5.0), st.floats(0.0, math.pi))
def test_separate_lobes_against_the_two_gaussian_valley(dist, width, angle):
    """Two equal Gaussian lobes ``dist`` apart: separate exactly when the sum's value midway
    (the valley of two equal lobes, analytic) is below AMBIGUOUS of the peak value."""
    from ppcm_gui.measurement.stereo import AMBIGUOUS, _separate

    yy, xx = np.mgrid[0:64, 0:64].astype(float)
    a = np.array([32.0, 32.0])
    b = np.rint(a + dist * np.array([math.cos(angle), math.sin(angle)]))
    dist = float(np.linalg.norm(b - a))

    def g(c: np.ndarray) -> np.ndarray:
        return np.exp(-((xx - c[0]) ** 2 + (yy - c[1]) ** 2) / (2 * width**2))

    res = (g(a) + g(b)).astype(np.float32)
    peak = 1.0 + math.exp(-(dist**2) / (2 * width**2))
    mid = 2.0 * math.exp(-(dist**2) / (8 * width**2))
    margin = abs(mid - AMBIGUOUS * peak)
    if margin < 0.03:  # too close to call on a pixel grid
        return
    got = _separate(res, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])))
    assert got == (mid < AMBIGUOUS * peak)
