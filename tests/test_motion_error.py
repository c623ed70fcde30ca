"""The kinematic motion-error model against independent formulations.

- its tendon-length -> pose Jacobian against finite differences through the controller's own
  nonlinear forward map (``ManipulatorModel.configuration``, not the inverse of ``jacobian``);
- its relative-motion covariance against Monte Carlo: tendon-length errors drawn per source
  (independent per view, common offsets, one EA error per tendon), both views' configurations
  re-measured with the forward map, the relative camera motion recomputed exactly;
- the baseline configuration against the kinematics (the camera really moves by the move).
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.core.config import load_config
from ppcm_gui.measurement.baseline_move import baseline_configuration
from ppcm_gui.measurement.motion_error import (
    KinematicMotionError,
    TendonErrorModel,
    relative_delta,
    rotation_log,
)
from ppcm_gui.measurement.stereo import perturbed_relative

CFG = load_config(use_user_file=False)
MODEL = ManipulatorModel(CFG)
S_MIN = [s.s_min_mm for s in CFG.sections]


def _config(k, phi, ds) -> np.ndarray:
    return np.array([[k[i], phi[i], S_MIN[i] + ds[i]] for i in range(3)])


configs = st.builds(
    _config,
    st.lists(st.floats(0.0005, 0.008), min_size=3, max_size=3),
    st.lists(st.floats(-math.pi, math.pi), min_size=3, max_size=3),
    st.lists(st.floats(0.0, 40.0), min_size=3, max_size=3),
)


def _mount(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    from ppcm_gui.core.camera_model import rotation_vector_matrix

    m = np.eye(4)
    m[:3, :3] = rotation_vector_matrix(rng.normal(0, 0.05, 3))
    m[:3, 3] = rng.normal(0, 1.0, 3)
    return m


def test_rotation_log_is_exact_for_tiny_and_large_angles():
    from ppcm_gui.core.camera_model import rotation_vector_matrix

    for rv in ([1e-9, 0, 0], [0, 3e-7, -1e-7], [0.3, -0.2, 0.1], [0, 0, 3.0]):
        np.testing.assert_allclose(
            rotation_log(rotation_vector_matrix(np.array(rv))), rv, atol=1e-12
        )


@settings(max_examples=15, deadline=None)
@given(c=configs, seed=st.integers(0, 1000))
def test_pose_from_lengths_jacobian_matches_the_forward_map(c, seed):
    me = KinematicMotionError(MODEL, TendonErrorModel.from_config(CFG), _mount(seed))
    jac = me.pose_jacobian(c) @ me.config_from_lengths_jacobian(c)
    lengths = MODEL.tendon_lengths(c)
    p0 = me.camera_pose(c)
    h = 1e-5
    fd = np.zeros((6, 9))
    for i in range(9):
        d = np.zeros(9)
        d[i] = h
        pp = me.camera_pose(MODEL.configuration(lengths + d, phi_hint=c[:, 1]))
        pm = me.camera_pose(MODEL.configuration(lengths - d, phi_hint=c[:, 1]))
        fd[:3, i] = (pp[:3, 3] - pm[:3, 3]) / (2 * h)
        fd[3:, i] = (
            rotation_log(pp[:3, :3] @ p0[:3, :3].T) - rotation_log(pm[:3, :3] @ p0[:3, :3].T)
        ) / (2 * h)
    np.testing.assert_allclose(jac, fd, atol=1e-4 * max(1.0, np.abs(fd).max()))


def test_relative_delta_inverts_the_stereo_perturbation():
    rng = np.random.default_rng(1)
    me = KinematicMotionError(MODEL, TendonErrorModel.from_config(CFG))
    c = _config([0.002, 0.003, 0.005], [0.3, 1.0, -2.0], [5, 10, 2])
    rel = me.relative_true(c, c + np.array([[0.0003, 0, 0], [0, 0.05, 0], [0.0002, 0, 0]]))
    delta = np.concatenate([rng.normal(0, 0.1, 3), rng.normal(0, 0.01, 3)])
    r, t = perturbed_relative(rel, delta)
    true = np.eye(4)
    true[:3, :3], true[:3, 3] = r, t
    np.testing.assert_allclose(relative_delta(true, rel), delta, atol=1e-12)


@settings(max_examples=4, deadline=None)
@given(c=configs, seed=st.integers(0, 1000), slack=st.floats(0.3, 1.3))
def test_covariance_matches_monte_carlo_through_the_forward_map(c, seed, slack):
    rng = np.random.default_rng(seed)
    tendons = TendonErrorModel.from_config(CFG)
    me = KinematicMotionError(MODEL, tendons, _mount(seed))
    pose = me.camera_pose(c)
    move = pose[:3, :3] @ np.array([math.cos(seed), math.sin(seed), 0.0]) * 2.0
    try:
        cb = baseline_configuration(MODEL, c, move, mount=me.mount)
    except ValueError:  # a move this pose cannot make (refused with its reason): not the case
        assume(False)
    ta = CFG.control.tension_ref_n * slack * (1 + rng.uniform(0, 0.5, 9))
    tb = ta + rng.uniform(-0.5, 0.5, 9)
    rate = rng.normal(0, 0.2, 9)
    n = 25
    cov = me.covariance(c, cb, ta, tb, rate_a=rate, rate_b=-rate, n_samples=n)
    # Monte Carlo with the sources drawn as the docstring describes them.
    la, lb = MODEL.tendon_lengths(c), MODEL.tendon_lengths(cb)
    va = tendons.independent_var(ta, rate, n, la)
    vb = tendons.independent_var(tb, -rate, n, lb)
    off_a, ea_a = tendons.common_sigma(ta, la)
    off_b, ea_b = tendons.common_sigma(tb, lb)
    rel0 = me.relative_true(c, cb)
    draws = []
    for _ in range(1500):
        o = rng.normal(0, 1, 9)  # one offset per load cell (N), scaled by each view's path
        e = rng.normal(0, 1, 9)  # one EA error per tendon
        ca = MODEL.configuration(la + rng.normal(0, np.sqrt(va)) + o * off_a + e * ea_a, c[:, 1])
        cbb = MODEL.configuration(lb + rng.normal(0, np.sqrt(vb)) + o * off_b + e * ea_b, cb[:, 1])
        draws.append(relative_delta(me.relative_true(ca, cbb), rel0))
    mc = np.cov(np.array(draws).T)
    sd_lin, sd_mc = np.sqrt(np.diag(cov)), np.sqrt(np.diag(mc))
    # 1500 draws: the sample sigma is good to ~2 % (1 sigma). A small component (roll beside
    # large tilts) also gets second-order terms (products of the tilts): an absolute tolerance
    # of 2 % of its block's largest sigma.
    for blk in (slice(0, 3), slice(3, 6)):
        atol = 0.02 * sd_mc[blk].max()
        np.testing.assert_allclose(sd_lin[blk], sd_mc[blk], rtol=0.1, atol=atol)


def test_the_baseline_grows_the_common_part_and_slack_grows_everything():
    tendons = TendonErrorModel.from_config(CFG)
    me = KinematicMotionError(MODEL, tendons)
    c = _config([0.002, 0.004, 0.006], [0.3, 1.2, -0.5], [20, 10, 5])
    pose = me.camera_pose(c)
    t = np.full(9, CFG.control.tension_ref_n)

    def sd(move_mm: float, tension: np.ndarray) -> np.ndarray:
        cb = baseline_configuration(MODEL, c, pose[:3, :3] @ np.array([move_mm, 0, 0]))
        return np.sqrt(np.diag(me.covariance(c, cb, tension, tension, n_samples=50)))

    # Common errors (offsets, EA) cancel in a zero move and grow with it.
    off_small = tendons.common_sigma(t, MODEL.tendon_lengths(c))
    assert np.all(off_small[0] > 0)
    assert np.all(sd(4.0, t)[:3] >= sd(1.0, t)[:3] - 1e-9)
    assert np.all(sd(2.0, 0.4 * t) > sd(2.0, t))


@settings(max_examples=12, deadline=None)
@given(c=configs, angle=st.floats(0, 2 * math.pi), length=st.floats(0.5, 5.0))
def test_baseline_configuration_moves_the_camera_by_the_move(c, angle, length):
    pose = MODEL.tip_pose(c)
    move = pose[:3, :3] @ np.array([math.cos(angle), math.sin(angle), 0.0]) * length
    try:
        cb = baseline_configuration(MODEL, c, move)
    except ValueError as exc:
        assert "not reachable" in str(exc) or "turns the camera" in str(exc)
        return
    got = MODEL.tip_pose(cb)
    assert np.linalg.norm(got[:3, 3] - pose[:3, 3] - move) <= 0.1 * length
    np.testing.assert_allclose(cb[:, 2], c[:, 2])  # lengths untouched: no push-pull
    # Small curvature changes: the arm does not swing to make a millimetre move.
    assert np.abs(cb[:, 0] - c[:, 0]).max() < 0.004
