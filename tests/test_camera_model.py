"""The fisheye lens model against OpenCV's own implementation (cv2.fisheye) and geometry."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.core.camera_model import (
    BORESCOPE_D,
    FisheyeCamera,
    MountedCamera,
    pose_inverse,
    rotation_vector_matrix,
)

lenses = st.builds(
    lambda f, ar, cx, cy, k1, k2: FisheyeCamera(
        np.array([[f, 0, cx], [0, f * ar, cy], [0, 0, 1.0]]),
        np.array([k1, k2, -0.001, 0.0001]),
        640,
        480,
    ),
    st.floats(200.0, 900.0),
    st.floats(0.95, 1.05),
    st.floats(280.0, 360.0),
    st.floats(200.0, 280.0),
    st.floats(-0.06, 0.06),
    st.floats(-0.01, 0.01),
)


def _points(seed: int, n: int = 50, max_theta: float = 1.2) -> np.ndarray:
    rng = np.random.default_rng(seed)
    th = rng.uniform(0.0, max_theta, n)
    ph = rng.uniform(-math.pi, math.pi, n)
    r = rng.uniform(1.0, 200.0, n)
    return r[:, None] * np.stack(
        [np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=1
    )


@settings(max_examples=40, deadline=None)
@given(cam=lenses, seed=st.integers(0, 10_000))
def test_projection_is_cv2_fisheye(cam, seed):
    p = _points(seed)
    want, _ = cv2.fisheye.projectPoints(p[:, None, :], np.zeros(3), np.zeros(3), cam.K, cam.D)
    np.testing.assert_allclose(cam.project(p), want[:, 0], atol=1e-6)


@settings(max_examples=40, deadline=None)
@given(cam=lenses, seed=st.integers(0, 10_000))
def test_unprojection_inverts_projection_and_matches_cv2(cam, seed):
    p = _points(seed)
    uv = cam.project(p)
    rays = cam.unproject(uv)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(rays, p / np.linalg.norm(p, axis=1)[:, None], atol=1e-9)
    und = cv2.fisheye.undistortPoints(uv[:, None, :], cam.K, cam.D)[:, 0]
    np.testing.assert_allclose(und, rays[:, :2] / rays[:, 2:], atol=1e-5)


@settings(max_examples=25, deadline=None)
@given(cam=lenses, seed=st.integers(0, 10_000))
def test_jacobian_matches_a_perturbed_projection(cam, seed):
    """Against central differences (error O(h^2)); the first version compared a random
    first-order step with atol 1e-6 px, which its own second-order term (f |dp|^2 / z^3, up to
    ~7e-6 px for points 1 mm deep) exceeded on some draws."""
    p = _points(seed, 10, 1.0)
    j = cam.project_jacobian(p)
    h = 1e-5
    for axis in range(3):
        e = np.zeros(3)
        e[axis] = h
        fd = (cam.project(p + e) - cam.project(p - e)) / (2 * h)
        np.testing.assert_allclose(j[:, :, axis], fd, rtol=1e-5, atol=1e-3)


def test_borescope_lens_has_its_diagonal_field_and_a_monotonic_polynomial():
    cam = FisheyeCamera.borescope(1280, 720, 120.0)
    assert np.allclose(cam.D, BORESCOPE_D)
    assert cam.distort_derivative(np.linspace(0, math.pi, 200)).min() > 0.5
    # The nominal centre's corner ray is 60 deg off axis; the real principal point is offset.
    assert 59.0 < math.degrees(cam.field_angle_max()) < 62.0
    assert cam.K[0, 2] != 639.5 and cam.K[1, 2] != 359.5


def test_scaled_lens_follows_the_resize_pixel_convention():
    """A dot drawn at a projected position on a small image lands, after cv2.resize, where the
    full-size lens projects the same point."""
    cam = FisheyeCamera.borescope(1280, 720)
    small = cam.scaled(320, 180)
    p = np.array([[3.0, -2.0, 10.0]])
    u, v = small.project(p)[0]
    img = np.zeros((180, 320), np.float32)
    yy, xx = np.mgrid[0:180, 0:320]
    img[:] = np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * 2.0**2))
    big = cv2.resize(img, (1280, 720), interpolation=cv2.INTER_LINEAR)
    m = cv2.moments(big)
    np.testing.assert_allclose(
        [m["m10"] / m["m00"], m["m01"] / m["m00"]], cam.project(p)[0], atol=0.05
    )


def test_bad_lenses_are_refused_and_dicts_round_trip():
    with pytest.raises(ValueError, match="fx, fy"):
        FisheyeCamera(np.diag([0.0, 1.0, 1.0]), np.zeros(4), 10, 10)
    with pytest.raises(ValueError, match="finite"):
        FisheyeCamera(np.eye(3), [np.nan, 0, 0, 0], 10, 10)
    cam = FisheyeCamera.borescope(640, 480)
    back = FisheyeCamera.from_dict(cam.to_dict())
    np.testing.assert_array_equal(back.K, cam.K)
    np.testing.assert_array_equal(back.D, cam.D)


@settings(max_examples=30, deadline=None)
@given(rv=st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3))
def test_rotation_vector_matches_cv2_rodrigues_and_poses_invert(rv):
    r = rotation_vector_matrix(np.array(rv))
    np.testing.assert_allclose(r, cv2.Rodrigues(np.array(rv))[0], atol=1e-9)
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = r, [1.0, -2.0, 3.0]
    np.testing.assert_allclose(pose_inverse(t) @ t, np.eye(4), atol=1e-12)
    mc = MountedCamera(FisheyeCamera.borescope(64, 48), t)
    np.testing.assert_allclose(mc.camera_pose(np.eye(4)), t)
