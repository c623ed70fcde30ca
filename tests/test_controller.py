"""Controller (Algorithm 1 + limits + compensation) against a kinematic fake station."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fakes import FakeStation, kinematic_config, model_for, straight
from hypothesis import example, given, settings
from hypothesis import strategies as st

from ppcm_gui.control.controller import GROUP_OF_SECTION, Controller, wrap_angle
from ppcm_gui.core.config import ConfigError

DT = 0.002


def make(drive: dict | None = None, **control):
    control.setdefault("compliance_feedforward_gain", 0.0)
    cfg = kinematic_config(**control)
    if drive:
        from ppcm_gui.core.config import load_config

        cfg = load_config(use_user_file=False, overrides={"control": control, "drive": drive})
    station = FakeStation(cfg, auto=False)
    ctl = Controller(cfg, station.model)
    ctl.calibrate(station.positions)
    return cfg, station, ctl


def run(station: FakeStation, ctl: Controller, seconds: float, **kw) -> None:
    for _ in range(round(seconds / DT)):
        fb = station.latest()
        out = ctl.step(DT, fb.tendon_position_mm, fb.tendon_tension_n, **kw)
        station.send_tendon_velocities(out.tendon_velocity_mm_s)
        station.advance(DT)


def test_calibration_makes_the_estimate_straight_at_s_min():
    cfg, station, ctl = make()
    lengths = ctl.estimate_lengths(station.positions, station.tensions)
    np.testing.assert_allclose(lengths, station.model.tendon_lengths(straight(cfg)), atol=1e-9)


def test_elastic_length_estimate_removes_the_stretch():
    """At 40 N the stretch (~9 mm) dwarfs a bend: the estimate must still be the geometry."""
    cfg, station, ctl = make()
    c = np.array([[0.01, 0.4, 50.0], [0.015, -1.0, 60.0], [0.008, 2.0, 100.0]])
    station.tensions = np.linspace(5.0, 40.0, 9)
    station.set_configuration(c)
    stretch = station.free0 * station.tensions / cfg.tendon.axial_stiffness_n
    assert stretch.max() > 5.0  # the effect is large, so the test can fail
    ctl.measure(station.positions, station.tensions)
    np.testing.assert_allclose(ctl.measured, c, atol=1e-9)


@settings(max_examples=25, deadline=None)
@given(
    section=st.integers(0, 2),
    kappa=st.floats(0.003, 0.015),
    phi=st.floats(-math.pi, math.pi),
    rate=st.floats(-0.01, 0.01),
    col=st.sampled_from([0, 1]),
)
@example(section=0, kappa=0.00390625, phi=3.1415926535897927, rate=0.0, col=1)  # wraps at pi
def test_one_tick_velocity_equals_finite_difference_of_lengths(section, kappa, phi, rate, col):
    """v dt (1 + T/EA) = L(C_cmd after the tick) - L(C): independent of the Jacobian."""
    cfg, station, ctl = make(config_loop_gain_per_s=0.0)
    ctl.set_compensation(False)
    c = straight(cfg, np.array([60.0, 70.0, 110.0]))
    c[:, 0] = 0.004
    c[section] = (kappa, phi, c[section, 2])
    station.set_configuration(c)
    ctl.measure(station.positions, station.tensions)
    ctl._cmd = ctl.measured.copy()
    cdot = np.zeros((3, 3))
    cdot[section, col] = rate * (1 if col == 0 else 30)
    ctl.set_velocity(cdot)
    out = ctl.step(DT, station.positions, station.tensions)
    m = station.model
    # the tick moves the tendons by exactly the length change of the commanded step
    expected = (m.tendon_lengths(ctl.commanded) - m.tendon_lengths(c)) / DT
    step = ctl.commanded[section, col] - c[section, col]
    if col == 1:
        step = wrap_angle(step)  # phi is kept in (-pi, pi]: a step across pi wraps
    assert step == pytest.approx(cdot[section, col] * DT)
    stretch = 1 + station.tensions / cfg.tendon.axial_stiffness_n
    scale = max(float(np.max(np.abs(expected))), 1e-9)
    np.testing.assert_allclose(
        out.tendon_velocity_mm_s * stretch, expected, atol=1e-4 * scale + 1e-8
    )


@pytest.mark.parametrize("section", [0, 1, 2])
def test_bending_one_section_leaves_the_others_straight(section):
    _cfg, station, ctl = make()
    cdot = np.zeros((3, 3))
    cdot[section, 0] = 0.004
    ctl.set_velocity(cdot)
    run(station, ctl, 2.0)
    true = station.true_configuration()
    assert true[section, 0] == pytest.approx(0.008, rel=0.05)
    others = [k for k in range(3) if k != section]
    assert np.all(true[others, 0] < 1e-6)
    # only tendons through the bent section moved
    untouched = [i for i in range(9) if i not in range(9)[: 9 - 3 * section]]
    assert np.all(np.abs(station.positions[untouched]) < 1e-9)


@settings(max_examples=4, deadline=None)
@given(section=st.integers(0, 2), phi=st.floats(-3.0, 3.0).filter(lambda x: abs(x) > 0.05))
def test_bending_from_straight_goes_into_the_commanded_plane(section, phi):
    """At straight phi is undefined: rotating sets the plane, the bend then goes there."""
    _cfg, station, ctl = make()
    cdot = np.zeros((3, 3))
    cdot[section, 1] = phi / 4.0  # within the phi rate limit
    ctl.set_velocity(cdot)
    run(station, ctl, 4.0)
    assert np.all(np.abs(station.positions) < 1e-9)  # rotating a straight section moves nothing
    cdot[:] = 0.0
    cdot[section, 0] = 0.005
    ctl.set_velocity(cdot)
    run(station, ctl, 1.0)
    true = station.true_configuration()
    assert true[section, 0] == pytest.approx(0.005, rel=0.05)
    assert abs(wrap_angle(true[section, 1] - phi)) < 1e-3


def test_curvature_stops_at_its_bound_while_the_other_section_keeps_moving():
    cfg, station, ctl = make()
    cdot = np.zeros((3, 3))
    cdot[0, 0] = 0.01
    cdot[2, 0] = 0.002
    ctl.set_velocity(cdot)
    run(station, ctl, 3.0)
    m = station.model
    arc = m.s_min - np.array([s.n_segments for s in cfg.sections]) * cfg.geometry.disk_height_mm
    bound = min(m.kappa_max[0], m.bend_max[0] / arc[0])
    assert ctl.commanded[0, 0] == pytest.approx(bound, abs=1e-12)
    assert station.true_configuration()[0, 0] <= bound * (1 + 1e-3)
    assert ctl.commanded[2, 0] == pytest.approx(0.006, rel=1e-6)  # not stopped by section 0


def test_curvature_never_negative_and_length_clamped():
    cfg, station, ctl = make()
    cdot = np.zeros((3, 3))
    cdot[1, 0] = -0.01
    ctl.set_velocity(cdot)
    run(station, ctl, 0.5)
    assert ctl.commanded[1, 0] == 0.0
    out = ctl.step(DT, station.positions, station.tensions, moving_section=1, s_dot_mm_s=-5.0)
    assert ctl.commanded[1, 2] == cfg.sections.middle.s_min_mm  # at s_min: pulling stops
    assert out.cdot[1, 2] == 0.0


def test_push_pull_pays_tendons_out_through_the_s_column():
    cfg, station, ctl = make(config_loop_gain_per_s=0.0)
    ctl.set_compensation(False)
    out = ctl.step(DT, station.positions, station.tensions, moving_section=0, s_dot_mm_s=5.0)
    jac = station.model.jacobian(straight(cfg))
    stretch = 1 + station.tensions / cfg.tendon.axial_stiffness_n
    np.testing.assert_allclose(out.tendon_velocity_mm_s, jac[:, 2] * 5.0 / stretch, rtol=1e-6)
    assert np.all(out.tendon_velocity_mm_s > 0)  # every tendon crosses the proximal section
    assert ctl.commanded[0, 2] == pytest.approx(cfg.sections.proximal.s_min_mm + 5.0 * DT)


def test_saturation_scales_the_whole_vector_and_keeps_its_direction():
    cfg, station, ctl = make({"tendon_speed_max_mm_s": 0.05}, config_loop_gain_per_s=0.0)
    _, _, free = make(config_loop_gain_per_s=0.0)
    ctl.set_compensation(False)
    free.set_compensation(False)
    cdot = np.array([[0.01, 0.3, 0.0], [0.0, 0.0, 0.0], [0.008, -0.2, 0.0]])
    for c in (ctl, free):
        c.set_velocity(cdot)
    a = ctl.step(DT, station.positions, station.tensions)
    b = free.step(DT, station.positions, station.tensions)
    assert a.saturation < 1.0 and b.saturation == 1.0
    assert np.max(np.abs(a.tendon_velocity_mm_s)) == pytest.approx(0.05)
    np.testing.assert_allclose(a.tendon_velocity_mm_s, b.tendon_velocity_mm_s * a.saturation)
    # the commanded configuration advanced by the same fraction (shape preserved)
    assert ctl.commanded[0, 0] == pytest.approx(0.01 * DT * a.saturation)
    assert ctl.commanded[2, 0] == pytest.approx(0.008 * DT * a.saturation)
    np.testing.assert_allclose(a.cdot, b.cdot * a.saturation)
    # push-pull travel is a measurement: saturation slows the tendons, not the tube
    out = ctl.step(DT, station.positions, station.tensions, moving_section=1, s_dot_mm_s=30.0)
    assert out.saturation < 1.0
    assert ctl.commanded[1, 2] == pytest.approx(cfg.sections.middle.s_min_mm + 30.0 * DT)


def test_per_tendon_pid_pulls_every_tension_to_f_ref():
    cfg, station, ctl = make(compensation_mode="per_tendon", config_loop_gain_per_s=0.0)
    tensions = np.array([5.0, 8.0, 3.0, 5.0, 5.0, 5.0, 12.0, 4.0, 5.0])
    out = ctl.step(DT, station.positions, tensions)
    kp = cfg.control.kp_mm_s_per_n
    np.testing.assert_allclose(out.compensation_mm_s, kp * (tensions - 5.0))


def test_group_compensation_is_common_mode_on_the_group_minimum():
    cfg, station, ctl = make(config_loop_gain_per_s=0.0)
    tensions = np.array([5.0, 8.0, 6.0, 7.0, 9.0, 7.5, 12.0, 4.0, 5.0])
    out = ctl.step(DT, station.positions, tensions)
    kp = cfg.control.kp_mm_s_per_n
    for group in GROUP_OF_SECTION:
        v = out.compensation_mm_s[list(group)]
        assert np.all(v == v[0])  # common mode: changes tension, not kappa/phi
        assert v[0] == pytest.approx(kp * (tensions[list(group)].min() - 5.0))
    # a taut bend (min at F_ref) is left alone: the differential tension survives
    tensions = np.array([5.0, 20.0, 9.0] * 3)
    ctl.reset_pid()
    out = ctl.step(DT, station.positions, tensions)
    np.testing.assert_allclose(out.compensation_mm_s, 0.0, atol=1e-12)


def test_common_mode_does_not_change_the_configuration():
    """Why group mode is right: equal pay-out on a group leaves phi and (nearly) kappa alone,
    while the same pay-out on one tendon of the group bends the section."""
    _cfg, station, _ctl = make()
    c = np.array([[0.012, 0.5, 60.0], [0.01, -1.0, 70.0], [0.008, 2.0, 100.0]])
    m = station.model
    lengths = m.tendon_lengths(c)
    delta = 0.1
    for k, group in enumerate(GROUP_OF_SECTION):
        common = lengths.copy()
        common[list(group)] += delta
        one = lengths.copy()
        one[group[0]] += delta
        cc, c1 = m.configuration(common), m.configuration(one)
        assert abs(wrap_angle(cc[k, 1] - c[k, 1])) < 1e-9
        assert abs(cc[k, 0] - c[k, 0]) < 0.1 * abs(c1[k, 0] - c[k, 0])
        assert cc[k, 2] - c[k, 2] == pytest.approx(delta, rel=0.02)  # an axial change
        np.testing.assert_allclose(cc[:k], c[:k], atol=1e-9)  # sections nearer the port


def test_integral_is_clamped_and_frozen_when_saturated():
    cfg, station, ctl = make(compensation_mode="per_tendon", config_loop_gain_per_s=0.0)
    tensions = np.full(9, 2.0)  # 3 N below F_ref for a long time
    for _ in range(1000):  # the clamp (4 mm/s at 3 N error) binds after ~0.9 s
        out = ctl.step(DT, station.positions, tensions)
    ki = cfg.control.ki_mm_s_per_n_s
    assert np.all(np.abs(ki * ctl._integral) <= cfg.control.integral_limit_mm_s + 1e-12)
    kp = cfg.control.kp_mm_s_per_n
    expected = kp * -3.0 - cfg.control.integral_limit_mm_s
    np.testing.assert_allclose(out.compensation_mm_s, expected, rtol=1e-6)


def test_derivative_is_filtered():
    cfg, station, ctl = make(compensation_mode="per_tendon", kd_mm_per_n=0.1, ki_mm_s_per_n_s=0.0)
    t = np.full(9, 5.0)
    ctl.step(DT, station.positions, t)
    out = ctl.step(DT, station.positions, t + 1.0)  # 1 N step: raw derivative 500 N/s
    raw = 0.1 * 1.0 / DT
    d = out.compensation_mm_s - cfg.control.kp_mm_s_per_n * 1.0
    wc = 2 * math.pi * cfg.control.derivative_filter_hz
    assert d[0] == pytest.approx(raw * DT * wc / (1 + DT * wc))
    assert d[0] < raw / 4  # a 20 Hz filter passes ~1/5 of a one-tick step


@settings(max_examples=30, deadline=None)
@given(
    tensions=st.lists(st.floats(0.0, 30.0), min_size=9, max_size=9),
    cdot=st.lists(st.floats(-0.01, 0.01), min_size=3, max_size=3),
    mode=st.sampled_from(["group", "per_tendon"]),
)
def test_a_slack_tendon_is_never_paid_out(tensions, cdot, mode):
    cfg, station, ctl = make(compensation_mode=mode)
    c = np.array([[0.01, 0.3, 60.0], [0.008, -1.0, 70.0], [0.006, 2.0, 100.0]])
    station.set_configuration(c)
    ctl.measure(station.positions, station.tensions)
    ctl._cmd = ctl.measured.copy()
    v = np.zeros((3, 3))
    v[:, 0] = cdot
    ctl.set_velocity(v)
    t = np.array(tensions)
    out = ctl.step(DT, station.positions, t)
    slack = t < cfg.control.slack_threshold_n
    assert np.all(out.tendon_velocity_mm_s[slack] <= 0.0)
    # and no pay-out that would reach the threshold within 50 ms even if the path stood still
    free = station.positions + station.free0
    drop = cfg.tendon.axial_stiffness_n * np.maximum(out.tendon_velocity_mm_s, 0) * 0.05 / free
    paying = out.tendon_velocity_mm_s > 0
    assert np.all(t[paying] - drop[paying] >= cfg.control.slack_threshold_n - 1e-9)
    assert np.all(np.abs(out.tendon_velocity_mm_s) <= cfg.drive.tendon_speed_max_mm_s + 1e-12)


def test_configuration_loop_removes_a_disturbance():
    cfg, station, ctl = make()
    c = straight(cfg)
    c[1] = (0.004, 1.0, c[1, 2])  # someone bent the middle section by hand
    station.set_configuration(c)
    run(station, ctl, 1.0)
    assert station.true_configuration()[1, 0] < 0.0004
    ctl2 = make(config_loop_gain_per_s=0.0)
    _cfg2, station2, ctl2 = ctl2
    station2.set_configuration(c)
    run(station2, ctl2, 1.0)
    assert station2.true_configuration()[1, 0] == pytest.approx(0.004, rel=1e-3)  # open loop


def test_limit_fault_reports_the_section_and_value():
    cfg, station, ctl = make()
    c = straight(cfg, np.array([40.0, 44.0, 78.0]))
    c[2, 0] = cfg.sections.distal.kappa_max_per_mm * 1.3
    station.set_configuration(c)
    out = ctl.step(DT, station.positions, station.tensions)
    assert out.limit_fault is not None and "distal" in out.limit_fault


def test_update_params_validates_and_keeps_the_old_values():
    cfg, station, ctl = make()
    with pytest.raises(ConfigError, match=r"kp_mm_s_per_n = -1.*allowed"):
        ctl.update_params({"kp_mm_s_per_n": -1.0})
    with pytest.raises(ConfigError, match="unknown key"):
        ctl.update_params({"kp": 1.0})
    with pytest.raises(ConfigError, match="compensation_mode"):
        ctl.update_params({"compensation_mode": "magic"})
    assert ctl.config.control.kp_mm_s_per_n == cfg.control.kp_mm_s_per_n
    new = ctl.update_params({"kp_mm_s_per_n": 1.25, "compensation_mode": "per_tendon"})
    assert new.control.kp_mm_s_per_n == 1.25 and ctl.config is new
    out = ctl.step(DT, station.positions, np.full(9, 6.0))
    np.testing.assert_allclose(out.compensation_mm_s, 1.25)


def test_operator_velocity_is_validated_and_clamped():
    cfg, station, ctl = make()
    with pytest.raises(ValueError, match="finite 3x3"):
        ctl.set_velocity(np.full((3, 3), np.nan))
    msgs = ctl.set_velocity(np.array([[1.0, 0, 0], [0, 0, 0], [0, 0, 0]]))
    assert msgs and "clamped" in msgs[0]
    run(station, ctl, 0.1)
    assert ctl.commanded[0, 0] == pytest.approx(cfg.control.kappa_rate_max_per_mm_s * 0.1)


def test_straighten_goes_home_within_the_rate_limits():
    _cfg, station, ctl = make()
    ctl.set_velocity(np.array([[0.005, 0, 0], [0.004, 0, 0], [0.003, 0, 0]]))
    run(station, ctl, 1.0)
    ctl.straighten()
    run(station, ctl, 2.0)
    assert not ctl.goal_active
    assert np.all(ctl.commanded[:, 0] < 1e-12)
    assert np.all(station.true_configuration()[:, 0] < 2e-4)


def test_uncalibrated_controller_refuses_to_estimate():
    cfg = kinematic_config()
    ctl = Controller(cfg, model_for(cfg))
    with pytest.raises(RuntimeError, match="not calibrated"):
        ctl.step(DT, np.zeros(9), np.full(9, 5.0))


def test_plane_of_a_straight_section_turns_at_once_but_a_bent_one_is_rate_limited():
    cfg, station, ctl = make()
    fast = np.zeros((3, 3))
    fast[2, 1] = math.pi  # 180 deg/s, four times the plain phi limit
    assert ctl.set_velocity(fast) == []  # straight: kappa * phi_dot is tiny, nothing to clamp
    run(station, ctl, 0.5)
    assert abs(wrap_angle(ctl.commanded[2, 1] - math.pi / 2)) < 0.05
    bent = np.zeros((3, 3))
    bent[2, 0] = cfg.control.kappa_rate_max_per_mm_s
    ctl.set_velocity(bent)
    run(station, ctl, 1.5)
    assert ctl.commanded[2, 0] > 0.01
    msgs = ctl.set_velocity(fast)
    assert msgs and "clamped" in msgs[0]
    phi0 = ctl.commanded[2, 1]
    run(station, ctl, 0.2)
    turned = abs(wrap_angle(ctl.commanded[2, 1] - phi0))
    assert turned <= math.radians(cfg.control.phi_rate_max_deg_s) * 0.2 * 1.05
