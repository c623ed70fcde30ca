"""Teleoperation modes: camera steering, platform mode, follow-the-leader retraction.

Checked in a kinematic integration loop (C += Cdot dt, clamped at kappa = 0 like the controller)
against the model's own frames, and the Jacobians against finite differences.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from ppcm_gui.console import bounded_solve, jacobians, modes, rates, retraction
from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.core.config import load_config

CFG = load_config(use_user_file=False)
MODEL = ManipulatorModel(CFG)
LIMITS = rates.RateLimits.from_control(CFG.control)
DT = rates.POLL_DT_S
NH = np.array([sec.disk_length for sec in MODEL.sections])


def _config(draw_kappa_frac, phis, s_frac) -> np.ndarray:
    s = MODEL.s_min + np.asarray(s_frac) * (MODEL.s_max - MODEL.s_min)
    kmax = np.minimum(MODEL.kappa_max, MODEL.bend_max / (s - NH))
    return np.column_stack([np.asarray(draw_kappa_frac) * kmax, phis, s])


fracs = st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3)
angles = st.lists(st.floats(-math.pi, math.pi), min_size=3, max_size=3)
configs = st.builds(_config, st.lists(st.floats(0.1, 0.9), min_size=3, max_size=3), angles, fracs)


def step(C: np.ndarray, cdot: np.ndarray, dt: float = DT) -> np.ndarray:
    """One integration step as the controller does it: kappa clamped at 0 (phi left unwrapped)."""
    out = C + cdot * dt
    out[:, 0] = np.maximum(out[:, 0], 0.0)
    return out


def assert_within_limits(C: np.ndarray) -> None:
    tol = 1e-9
    assert np.all(C[:, 0] <= MODEL.kappa_max * (1 + tol)), C
    assert np.all(MODEL.bend_angles(C) <= MODEL.bend_max * (1 + tol)), C
    assert np.all(C[:, 2] >= MODEL.s_min - tol) and np.all(C[:, 2] <= MODEL.s_max + tol), C


def assert_rate_limited(cdot: np.ndarray) -> None:
    assert np.all(np.abs(cdot) <= LIMITS.array * (1 + 1e-12)), cdot
    assert np.count_nonzero(cdot[:, 2]) <= 1, cdot


# --------------------------------------------------------------------------- jacobians


def _rotation_fd(C: np.ndarray, k: int, j: int) -> np.ndarray:
    """World angular velocity per unit (ux, uy, s)[j] of section k, by central differences."""
    q = np.column_stack([rates.curvature_vectors(C), C[:, 2]])
    h = 1e-3 if j == 2 else 1e-7

    def rot(dq: float) -> np.ndarray:
        p = q.copy()
        p[k, j] += dq
        return MODEL.tip_pose(rates.configuration_from_u(p[:, :2], p[:, 2], C[:, 1]))[:3, :3]

    w = (rot(h) - rot(-h)) / (2 * h) @ rot(0.0).T
    return np.array([w[2, 1], w[0, 2], w[1, 0]])


@settings(max_examples=25, deadline=None)
@given(C=configs)
def test_tip_angular_jacobian_matches_finite_differences(C):
    jac = jacobians.tip_angular_jacobian(MODEL, C)
    for k in range(3):
        for j in range(3):
            scale = max(1.0, float(np.abs(jac[:, 3 * k + j]).max()))
            np.testing.assert_allclose(jac[:, 3 * k + j], _rotation_fd(C, k, j), atol=1e-5 * scale)


def test_tip_angular_jacobian_is_regular_at_the_straight_pose():
    C = _config([0, 0, 0], [0.0, 1.0, -2.0], [0.5, 0.5, 0.5])
    jac = jacobians.tip_angular_jacobian(MODEL, C)
    for k in range(3):
        np.testing.assert_allclose(jac[:, 3 * k], _rotation_fd(C, k, 0), atol=1e-5)
        assert np.linalg.matrix_rank(jac[:2, 3 * k : 3 * k + 2]) == 2


@settings(max_examples=15, deadline=None)
@given(C=configs)
def test_position_jacobian_predicts_the_frame_motion(C):
    """Independent check: a small step along the Jacobian's columns, through the frames."""
    jac = jacobians.section_tip_position_jacobian(MODEL, C, tip=2)
    rng = np.random.default_rng(0)
    dq = rng.normal(size=9) * np.tile([1e-5, 1e-5, 1e-2], 3)
    dq[6:] = 0.0
    q = np.column_stack([rates.curvature_vectors(C), C[:, 2]]) + dq.reshape(3, 3)
    moved = MODEL.section_frames(rates.configuration_from_u(q[:, :2], q[:, 2], C[:, 1]))[2]
    actual = moved[:3, 3] - MODEL.section_frames(C)[2][:3, 3]
    np.testing.assert_allclose(jac @ dq, actual, atol=1e-3 * np.linalg.norm(actual) + 1e-9)


# --------------------------------------------------------------------------- building blocks


@settings(max_examples=200, deadline=None)
@given(
    C=configs,
    udot=st.lists(st.floats(-0.05, 0.05), min_size=6, max_size=6),
)
def test_rates_from_udot_realise_a_scaled_udot_away_from_straight(C, udot):
    udot = np.array(udot).reshape(3, 2)
    assume(np.abs(udot).max() > 1e-6)  # below that the finite difference is all rounding
    C = C.copy()
    C[:, 0] = np.maximum(C[:, 0], 2 * LIMITS.straight_kappa)
    cdot = rates.rates_from_udot(C, udot, np.zeros(3), LIMITS)
    assert np.all(np.abs(cdot) <= LIMITS.array * (1 + 1e-12))
    h = 1e-6
    realised = (rates.curvature_vectors(C + h * cdot) - rates.curvature_vectors(C - h * cdot)) / (
        2 * h
    )
    factor = float(np.sum(realised * udot) / max(np.sum(udot * udot), 1e-300))
    # the central difference rounds at ~1e-9 relative (found by hypothesis); the shape check
    # below allows 1e-7 of the largest rate, so the factor gets the same slack
    assert 0.0 < factor <= 1.0 + 1e-7
    np.testing.assert_allclose(realised, factor * udot, atol=1e-7 * np.abs(udot).max() + 1e-15)


@settings(max_examples=200, deadline=None)
@given(
    phi=st.floats(-math.pi, math.pi),
    kappa=st.floats(0.0, 0.999) | st.just(0.0),
    direction=st.floats(-math.pi, math.pi),
)
def test_near_straight_motion_never_goes_against_the_wanted_one(phi, kappa, direction):
    """Below straight_kappa the plane turns first; the curvature change is never backwards."""
    C = np.array([[0.0, 0.0, 100.0], [0.0, 0.0, 100.0], [kappa * LIMITS.straight_kappa, phi, 120]])
    udot = np.zeros((3, 2))
    udot[2] = 0.005 * np.array([math.cos(direction), math.sin(direction)])
    cdot = rates.rates_from_udot(C, udot, np.zeros(3), LIMITS)
    after = step(C, cdot, 1e-3)
    du = rates.curvature_vectors(after)[2] - rates.curvature_vectors(C)[2]
    assert float(du @ udot[2]) >= -1e-12
    delta = math.remainder(direction - phi, 2 * math.pi)
    if abs(delta) > 1e-6:
        assert math.copysign(1.0, cdot[2, 1]) == math.copysign(1.0, delta)


@settings(max_examples=100, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_tight=st.integers(0, 3),
)
def test_bounded_dls_never_pushes_through_a_bound(seed, n_tight):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(2, 4))
    v = rng.normal(size=2)
    G = rng.normal(size=(3, 4))
    slack = rng.uniform(0.0, 0.01, size=3)
    slack[:n_tight] = 0.0
    x = bounded_solve.solve_with_bounds(A, v, G, slack, DT)
    assert np.all(G @ x <= slack / DT + 1e-9)
    if n_tight == 0 and np.all(G @ bounded_solve.dls(A, v) <= slack / DT):
        np.testing.assert_allclose(x, bounded_solve.dls(A, v))
    if n_tight == 0:
        # Free problem: x is the DLS solution, possibly shortened by one common factor.
        free = bounded_solve.dls(A, v)
        assert abs(np.dot(x, free)) == pytest.approx(np.linalg.norm(x) * np.linalg.norm(free))


def test_dls_is_least_squares_with_small_damping():
    rng = np.random.default_rng(3)
    A, v = rng.normal(size=(3, 6)), rng.normal(size=3)
    x = bounded_solve.dls(A, v, damping=1e-6)
    np.testing.assert_allclose(A @ x, v, atol=1e-8)
    np.testing.assert_allclose(x, np.linalg.pinv(A) @ v, atol=1e-8)


def test_steering_configuration_takes_the_commanded_plane_only_near_straight():
    measured = np.array([[0.0005, 2.0, 50.0], [0.01, 1.0, 60.0], [0.0, -3.0, 90.0]])
    commanded = np.array([[0.0, -1.0, 51.0], [0.012, 0.5, 61.0], [0.0002, 0.7, 91.0]])
    out = rates.steering_configuration(measured, commanded, LIMITS.straight_kappa)
    np.testing.assert_array_equal(out[:, 1], [-1.0, 1.0, 0.7])
    np.testing.assert_array_equal(out[:, [0, 2]], measured[:, [0, 2]])
    with pytest.raises(ValueError, match="configuration"):
        rates.steering_configuration(measured, np.full((3, 3), np.nan), 0.001)


# --------------------------------------------------------------------------- camera steering


def _turn(C: np.ndarray, cam: modes.CameraSteering, up: float, right: float, angle: float):
    """Push the stick until the view turned by ``angle``; the final z in the start camera frame."""
    R0 = MODEL.tip_pose(C)[:3, :3]
    for _ in range(2000):
        cdot = cam.velocity(C, up, right)
        assert_rate_limited(cdot)
        assert not np.any(cdot[:, 2])
        C = step(C, cdot)
        assert_within_limits(C)
        z = R0.T @ MODEL.tip_pose(C)[:3, 2]
        if math.acos(min(1.0, z[2])) >= angle:
            return z, C
    raise AssertionError(f"view did not turn by {angle} rad, z = {z}")


@settings(max_examples=12, deadline=None)
@given(
    C=configs,
    straight=st.booleans(),
    both=st.booleans(),
    stick=st.sampled_from([(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)]),
)
def test_camera_stick_moves_the_view_its_way_for_any_roll(C, straight, both, stick):
    C = C.copy()
    if straight:
        C[:, 0] = 0.0
    else:
        C[:, 0] = np.minimum(C[:, 0], 0.4 * MODEL.kappa_max)  # room to turn either way
    cam = modes.CameraSteering(MODEL, CFG.control, (1, 2) if both else (2,))
    z, _ = _turn(C, cam, *stick, angle=0.15)
    up, right = stick
    # Image up = camera -y, image right = camera +x (the endoscope renderer's convention).
    wanted = np.array([right, -up])
    along, across = float(z[:2] @ wanted), float(z[:2] @ wanted[::-1])
    assert along > 0.14
    assert abs(across) < 0.15 * along, z


def test_camera_turn_rate_follows_the_stick():
    C = _config([0.3, 0.3, 0.3], [0.2, 1.0, -1.0], [0.5, 0.5, 0.5])
    cam = modes.CameraSteering(MODEL, CFG.control, (1, 2))
    rates = []
    for up in (0.25, 0.5):
        cdot = cam.velocity(C, up, 0.0)
        h = 1e-4
        r0 = MODEL.tip_pose(C)[:3, :3]
        r1 = MODEL.tip_pose(C + h * cdot)[:3, :3]
        rates.append(math.acos(min(1.0, (np.trace(r0.T @ r1) - 1) / 2)) / h)
    assert rates[1] == pytest.approx(2 * rates[0], rel=1e-3)
    assert rates[1] == pytest.approx(0.5 * cam.rate, rel=0.05)


def test_camera_limits_hold_and_the_middle_takes_over():
    C = _config([0.5, 0.5, 0.8], [0.0, 0.0, -math.pi / 2], [0.3, 0.3, 0.3])
    for sections in ((2,), (1, 2)):
        cam = modes.CameraSteering(MODEL, CFG.control, sections)
        c = C.copy()
        for _ in range(800):  # 8 s of full "up": far beyond what the distal alone can do
            cdot = cam.velocity(c, 1.0, 0.0)
            assert_rate_limited(cdot)
            c = step(c, cdot)
            assert_within_limits(c)
        bend = MODEL.bend_angles(c)
        at_limit = np.minimum(MODEL.kappa_max * (c[:, 2] - NH), MODEL.bend_max)
        assert bend[2] == pytest.approx(at_limit[2], rel=1e-3)
        if sections == (2,):
            np.testing.assert_array_equal(c[:2], C[:2])
        else:
            assert bend[1] > MODEL.bend_angles(C)[1] + 0.2


def test_camera_mode_refuses_bad_input():
    with pytest.raises(ValueError, match="sections"):
        modes.CameraSteering(MODEL, CFG.control, (3,))
    with pytest.raises(ValueError, match="sections"):
        modes.CameraSteering(MODEL, CFG.control, ())
    cam = modes.CameraSteering(MODEL, CFG.control)
    C = _config([0.5] * 3, [0] * 3, [0.5] * 3)
    with pytest.raises(ValueError, match=r"up = 1.5: out of range, allowed \[-1, 1\]"):
        cam.velocity(C, 1.5, 0.0)
    with pytest.raises(ValueError, match="forward = nan"):
        modes.PlatformMode(MODEL, CFG.control).velocity(C, 0.0, 0.0, math.nan)
    with pytest.raises(ValueError, match="configuration"):
        cam.velocity(np.zeros((2, 3)), 1.0, 0.0)
    assert not np.any(cam.velocity(_config([0.5] * 3, [0] * 3, [0.5] * 3), 0.0, 0.0))


# --------------------------------------------------------------------------- platform mode


@settings(max_examples=10, deadline=None)
@given(
    C=configs,
    axis=st.sampled_from(["right", "up", "forward", "back"]),
)
def test_platform_moves_the_distal_base_and_keeps_the_distal_shape(C, axis):
    C = C.copy()
    C[:2, 0] = np.minimum(C[:2, 0], 0.5 * MODEL.kappa_max[:2])
    C[:2, 2] = np.clip(C[:2, 2], MODEL.s_min[:2] + 20, MODEL.s_max[:2] - 20)
    stick = {"right": (1, 0, 0), "up": (0, 1, 0), "forward": (0, 0, 1), "back": (0, 0, -1)}[axis]
    wanted = {"right": (1, 0, 0), "up": (0, -1, 0), "forward": (0, 0, 1), "back": (0, 0, -1)}
    plat = modes.PlatformMode(MODEL, CFG.control)
    R0, p0 = MODEL.tip_pose(C)[:3, :3], MODEL.section_frames(C)[2][:3, 3]
    c = C.copy()
    for _ in range(50):  # 0.5 s
        cdot = plat.velocity(c, *stick)
        assert_rate_limited(cdot)
        assert not np.any(cdot[2])
        c = step(c, cdot)
        assert_within_limits(c)
    np.testing.assert_array_equal(c[2], C[2])
    moved = R0.T @ (MODEL.section_frames(c)[2][:3, 3] - p0)
    along = float(moved @ np.array(wanted[axis]))
    assert along > 0.5, moved  # mm in 0.5 s
    assert np.linalg.norm(moved - along * np.array(wanted[axis])) < 0.3 * along, moved


def test_platform_pushes_the_proximal_when_the_middle_is_at_its_length_bound():
    C = _config([0.2, 0.2, 0.2], [0.0, 0.0, 0.0], [0.5, 1.0, 0.5])
    cdot = modes.PlatformMode(MODEL, CFG.control).velocity(C, 0.0, 0.0, 1.0)
    assert cdot[1, 2] == 0.0 and cdot[0, 2] > 0.0
    back = modes.PlatformMode(MODEL, CFG.control).velocity(C, 0.0, 0.0, -1.0)
    assert back[1, 2] < 0.0 and back[0, 2] == 0.0
    sideways = modes.PlatformMode(MODEL, CFG.control).velocity(C, 1.0, 0.0, 0.0)
    pushed = sideways[:, 2][sideways[:, 2] != 0.0]
    assert np.all(np.abs(pushed) >= rates.S_DEADBAND * LIMITS.s)  # no negligible push-pull


# --------------------------------------------------------------------------- retraction


@settings(max_examples=100, deadline=None)
@given(
    steps=st.lists(st.floats(0.0, 5.0), min_size=1, max_size=300),
    max_points=st.integers(4, 40),
)
def test_recorder_keeps_the_start_spacing_and_bounded_memory(steps, max_points):
    rec = retraction.PathRecorder(spacing=1.0, max_points=max_points)
    C = _config([0, 0, 0], [0, 0, 0], [0, 0, 0])
    first = C.copy()
    rec.add(C)
    for ds in steps:
        C = C.copy()
        C[0, 2] += ds * 0.1
        rec.add(C)
        assert len(rec) < max_points
    np.testing.assert_array_equal(rec.points[0], first)
    for a, b in zip(rec.points, rec.points[1:], strict=False):
        assert retraction.path_distance(a, b) >= 1.0 - 1e-12


def test_recorder_refuses_bad_settings():
    with pytest.raises(ValueError, match="spacing"):
        retraction.PathRecorder(spacing=0.0)
    with pytest.raises(ValueError, match="max_points"):
        retraction.PathRecorder(max_points=2)


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), max_points=st.sampled_from([16, 4096]))
def test_retraction_retraces_a_random_path_to_its_start(seed, max_points):
    rng = np.random.default_rng(seed)
    C = _config(rng.uniform(0, 0.3, 3), rng.uniform(-math.pi, math.pi, 3), rng.uniform(0, 0.3, 3))
    start = C.copy()
    rec = retraction.PathRecorder(spacing=1.0, max_points=max_points)
    rec.add(C)
    for _ in range(40):  # 40 random 0.1 s insertion moves
        cdot = rng.uniform(-1, 1, (3, 3)) * LIMITS.array
        cdot[:, 2] = 0.0
        cdot[rng.integers(3), 2] = rng.uniform(0, 1) * LIMITS.s
        for _ in range(10):
            c = step(C, cdot)
            c[:, 2] = np.clip(c[:, 2], MODEL.s_min, MODEL.s_max)
            kmax = np.minimum(MODEL.kappa_max, MODEL.bend_max / (c[:, 2] - NH))
            c[:, 0] = np.minimum(c[:, 0], kmax)
            C = c
            rec.add(C)
    retract = retraction.Retraction(rec, CFG.control)
    worst = 0.0
    path_u = np.array([rates.curvature_vectors(p) for p in rec.points])  # (n, 3, 2)
    path_s = np.array([p[:, 2] for p in rec.points])  # (n, 3)

    def off_path(c: np.ndarray) -> float:
        du = (path_u - rates.curvature_vectors(c)) * retraction.CURVATURE_SCALE_MM2
        ds = path_s - c[:, 2]
        return float(np.sqrt((du**2).sum(axis=(1, 2)) + (ds**2).sum(axis=1)).min())

    for _ in range(20000):
        cdot = retract.velocity(C, 1.0)
        if retract.done:
            break
        assert_rate_limited(cdot)
        C = step(C, cdot)
        assert_within_limits(C)
        worst = max(worst, off_path(C))
    assert retract.done
    assert retraction.path_distance(C, start) < retract.tolerance * 1.01
    assert worst < 5.0 * rec.spacing  # stays on the recorded path
    assert not np.any(retract.velocity(C, 1.0))


def test_retraction_speed_follows_the_operator_and_stops_at_zero():
    rec = retraction.PathRecorder()
    a = _config([0.2, 0.2, 0.2], [0, 0, 0], [0.2, 0.2, 0.2])
    b = _config([0.6, 0.6, 0.6], [0, 0, 0], [0.2, 0.2, 0.2])
    rec.add(a)
    rec.add(b)
    rec.add(a)  # back again: the path is a -> b -> a
    retract = retraction.Retraction(rec, CFG.control)
    assert len(rec) == 3
    full = retract.velocity(a, 1.0)  # at the newest point: popped, heads for b
    assert len(rec) == 2 and full[0, 0] > 0.0
    np.testing.assert_allclose(retract.velocity(a, 0.5), 0.5 * full)
    assert not np.any(retract.velocity(a, 0.0))
    with pytest.raises(ValueError, match=r"speed = -0.5: out of range, allowed \[0, 1\]"):
        retract.velocity(a, -0.5)


# --------------------------------------------------------------------------- with the controller


def test_camera_mode_through_the_real_controller_and_worker():
    """Closed loop at the real rates: 100 Hz mode commands into the 500 Hz worker + controller.

    Checks the coordination with the controller's near-straight handling (commanded plane): from
    straight the view turns the asked way, then "up" from the bent pose that left.
    """
    from fakes import FakeStation

    from ppcm_gui.control.worker import ControlWorker
    from ppcm_gui.core.commands import SetConfigurationVelocity

    clock = [100.0]
    station = FakeStation(CFG, auto=False, clock=lambda: clock[0])
    worker = ControlWorker(CFG, station, backend="fake", model=station.model)
    cam = modes.CameraSteering(MODEL, CFG.control, (1, 2))
    period = 1.0 / CFG.control.rate_hz
    per_poll = round(DT / period)

    def drive(up: float, right: float, seconds: float) -> None:
        for i in range(round(seconds / period)):
            if i % per_poll == 0:
                c = rates.steering_configuration(
                    worker.controller.measured,
                    worker.controller.commanded,
                    CFG.control.straight_kappa_per_mm,
                )
                cdot = cam.velocity(c, up, right)
                worker.send(SetConfigurationVelocity(tuple(map(tuple, cdot.tolist()))))
            worker.tick(clock[0])
            station.advance(period)
            clock[0] += period

    def view_change(R0: np.ndarray) -> np.ndarray:
        return R0.T @ MODEL.tip_pose(station.true_configuration())[:3, 2]

    drive(0.0, 0.0, 0.1)
    R0 = MODEL.tip_pose(station.true_configuration())[:3, :3]
    drive(0.0, 1.0, 1.0)
    z = view_change(R0)
    assert z[0] > 0.1 and abs(z[1]) < 0.15 * z[0], z  # right = camera +x
    R1 = MODEL.tip_pose(station.true_configuration())[:3, :3]
    drive(1.0, 0.0, 0.6)
    z = view_change(R1)
    assert -z[1] > 0.1 and abs(z[0]) < 0.15 * -z[1], z  # up = camera -y
    messages = [m for s in worker.drain_snapshots() for m in s.messages]
    assert not [m for m in messages if "refused" in m or "clamped" in m], messages
    assert worker.safe_stop is None
