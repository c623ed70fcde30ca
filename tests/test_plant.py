"""The simulator's physical plant: geometry, equilibrium, tubes and grippers, faults, sensors.

Reference values come from independent formulations: explicit 3D hole points for the tendon
paths, finite differences for gradients and Hessians, a direct force balance for the target
equilibrium, and the config's raw numbers for stiffnesses and timings.
"""

from __future__ import annotations

import copy
import functools
import itertools
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from ppcm_gui.core.config import load_config
from ppcm_gui.core.station import GripperState, StationFault
from ppcm_gui.devices.sim.geometry import (
    PlantGeometry,
    disk_centres,
    sinc_q,
    tendon_paths,
    tendon_paths_3d,
)
from ppcm_gui.devices.sim.plant import (
    VALID_COMBINATIONS,
    ElasticModel,
    Plant,
    PlantFault,
    is_valid_combination,
)

CFG = load_config(use_user_file=False)
GEOM = PlantGeometry.from_config(CFG)
DT = 0.002
ZERO = np.zeros(9)
ALL_CLOSED = (True, True, True, True)
EA = CFG.tendon.test_load_n / (CFG.tendon.test_elongation_percent / 100.0)

curv = st.floats(-0.02, 0.02)
u_vectors = st.lists(curv, min_size=6, max_size=6).map(np.array)
fractions = st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3).map(np.array)


def lengths(frac: np.ndarray) -> np.ndarray:
    return GEOM.s_min_mm + frac * (GEOM.s_max_mm - GEOM.s_min_mm)


def quiet_config(**sim):
    return load_config(use_user_file=False, overrides={"sim": sim} if sim else None)


def run(plant: Plant, seconds: float, vel=ZERO, bs: float = 0.0, grip=ALL_CLOSED) -> None:
    for _ in range(round(seconds / DT)):
        plant.step(DT, vel, bs, grip)


def bending_coefficients(s: np.ndarray) -> np.ndarray:
    """EI * arc length per section, straight from Table II's tubes (independent of the plant)."""
    inertia = [
        math.pi / 64 * (sec.tube_outer_diameter_mm**4 - sec.tube_inner_diameter_mm**4)
        for sec in CFG.sections
    ]
    tubes = {0: (0, 1, 2), 1: (1, 2), 2: (2,)}
    e = CFG.backbone.youngs_modulus_gpa * 1000.0
    out = []
    for k, sec in enumerate(CFG.sections):
        ei = e * sum(inertia[j] for j in tubes[k]) + CFG.backbone.spring_bending_stiffness_nmm2
        out.append(ei * (s[k] - sec.n_segments * CFG.geometry.disk_height_mm))
    return np.repeat(out, 2)


# -- geometry --------------------------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(u_vectors, fractions)
def test_closed_form_paths_match_explicit_3d_hole_points(u, frac):
    s = lengths(frac)
    np.testing.assert_allclose(tendon_paths(GEOM, u, s), tendon_paths_3d(GEOM, u, s), atol=1e-9)


def test_straight_paths_are_the_section_lengths():
    s = lengths(np.array([0.3, 0.5, 0.9]))
    paths = tendon_paths(GEOM, np.zeros(6), s)
    np.testing.assert_allclose(paths[:3], s.sum())
    np.testing.assert_allclose(paths[3:6], s[:2].sum())
    np.testing.assert_allclose(paths[6:], s[0])


@settings(max_examples=60, deadline=None)
@given(st.floats(2e-4, 4.0))
def test_sinc_q_and_its_derivatives(q):
    r = math.sqrt(q)
    s0, s1, s2 = sinc_q(q)
    assert s0 == pytest.approx(math.sin(r) / r, abs=1e-13)
    h = 1e-4
    lo, hi = sinc_q(q - h), sinc_q(q + h)
    assert s1 == pytest.approx((hi[0] - lo[0]) / (2 * h), abs=1e-8)
    assert s2 == pytest.approx((hi[1] - lo[1]) / (2 * h), abs=1e-8)


def test_sinc_q_limits_at_the_straight_pose():
    assert sinc_q(0.0) == (1.0, -1.0 / 6.0, 1.0 / 60.0)


# -- energy model ----------------------------------------------------------------------------
def model_at(u_target: np.ndarray, s: np.ndarray, slack_mm: np.ndarray) -> ElasticModel:
    """A model whose free lengths are the target paths minus ``slack_mm`` (negative = slack)."""
    model = ElasticModel(GEOM, CFG)
    model.set_state(s, np.ones(9), np.ones(9, dtype=bool))
    free = model.paths(u_target) - slack_mm
    model.set_state(s, free, np.ones(9, dtype=bool))
    return model


stretch = st.lists(st.floats(-2.0, 3.0), min_size=9, max_size=9).map(np.array)


@settings(max_examples=40, deadline=None)
@given(u_vectors, u_vectors, fractions, stretch)
def test_gradient_and_hessian_match_finite_differences(u_free, u, frac, slack):
    model = model_at(u_free, lengths(frac), slack)
    ext = model.paths(u) - model.free
    assume(np.all(np.abs(ext) > 1e-3))  # keep away from the slack/taut kink
    ev = model.evaluate(u)
    h = 1e-7
    fd_grad = np.array(
        [(model.energy(u + h * e) - model.energy(u - h * e)) / (2 * h) for e in np.eye(6)]
    )
    np.testing.assert_allclose(ev.grad, fd_grad, rtol=1e-5, atol=1e-4)
    fd_hess = np.array(
        [
            (model.evaluate(u + h * e).grad - model.evaluate(u - h * e).grad) / (2 * h)
            for e in np.eye(6)
        ]
    )
    np.testing.assert_allclose(ev.hess, fd_hess, rtol=1e-4, atol=1e-1)
    assert ev.energy == pytest.approx(model.energy(u))


@settings(max_examples=30, deadline=None)
@given(u_vectors, fractions, stretch)
def test_axial_force_is_the_energy_derivative_in_s(u, frac, slack):
    s = lengths(0.05 + 0.9 * frac)
    model = model_at(u, s, slack)
    free = model.free.copy()
    force = model.axial_forces(u)
    h = 1e-5
    for k in range(3):
        ds = np.zeros(3)
        ds[k] = h
        energies = []
        for sign in (1, -1):
            model.set_state(s + sign * ds, free, np.ones(9, dtype=bool))
            energies.append(model.energy(u))
        assert force[k] == pytest.approx((energies[0] - energies[1]) / (2 * h), rel=1e-4, abs=1e-3)


@settings(max_examples=25, deadline=None)
@given(u_vectors, fractions, stretch, u_vectors)
def test_equilibrium_is_a_minimum(u_free, frac, slack, start):
    model = model_at(u_free, lengths(frac), slack)
    u, converged = model.solve(0.5 * start, 200)
    assert converged
    e0 = model.energy(u)
    ev = model.evaluate(u)
    # stationarity, measured as the curvature error it implies (grad / Hessian scale) [1/mm];
    # the finite difference carries an O(h) error where a tendon is exactly at its slack point
    h = 1e-7
    fd_grad = np.array(
        [(model.energy(u + h * e) - model.energy(u - h * e)) / (2 * h) for e in np.eye(6)]
    )
    stiffness = np.linalg.norm(ev.hess_gn, 2)
    assert np.linalg.norm(ev.grad) / stiffness < 1e-7
    assert np.linalg.norm(fd_grad) / stiffness < 1e-6
    rng = np.random.default_rng(0)
    for _ in range(20):
        assert model.energy(u + rng.normal(0.0, 2e-4, 6)) > e0


def equilibrium_free_lengths(u: np.ndarray, s: np.ndarray, base_tension: float) -> np.ndarray:
    """Free lengths that hold configuration u: a force balance built from the 3D geometry.

    Tensions solve B u + dP/du^T t = 0 (dP/du by finite differences of the 3D hole-point paths)
    around ``base_tension``; free length = path / (1 + t / EA).
    """
    h = 1e-7
    jac = np.column_stack(
        [
            (tendon_paths_3d(GEOM, u + h * e, s) - tendon_paths_3d(GEOM, u - h * e, s)) / (2 * h)
            for e in np.eye(6)
        ]
    )
    t0 = np.full(9, base_tension)
    rhs = -bending_coefficients(s) * u - jac.T @ t0
    t = t0 + np.linalg.lstsq(jac.T, rhs, rcond=None)[0]
    assert np.all(t > 0.5), t  # all taut, so the geometry is fully determined
    paths = CFG.tendon.drive_path_length_mm + tendon_paths_3d(GEOM, u, s)
    return paths / (1.0 + t / EA)


@settings(max_examples=15, deadline=None)
@given(st.lists(st.floats(-0.008, 0.008), min_size=6, max_size=6).map(np.array), fractions)
def test_taut_tendons_reach_the_geometry_of_the_applied_lengths(u_target, frac):
    s = lengths(frac)
    free = equilibrium_free_lengths(u_target, s, base_tension=30.0)
    model = ElasticModel(GEOM, CFG)
    model.set_state(s, free, np.ones(9, dtype=bool))
    u, converged = model.solve(np.zeros(6), 200)
    assert converged
    np.testing.assert_allclose(u, u_target, atol=2e-6)


# -- plant: start-up, tensions, slack --------------------------------------------------------
def test_calibrated_start_is_straight_at_s_min_with_reference_tension():
    plant = Plant(CFG)
    cfg = plant.sim_configuration()
    np.testing.assert_allclose(cfg[:, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(cfg[:, 2], GEOM.s_min_mm)
    np.testing.assert_allclose(plant.sim_tensions(), CFG.control.tension_ref_n, rtol=1e-9)
    np.testing.assert_array_equal(plant.read_tendon_positions(), ZERO)
    assert plant.read_grippers() == (GripperState.CLOSED,) * 4


def test_power_up_is_slack_by_half_to_three_mm():
    plant = Plant(CFG, calibrated=False, seed=7)
    np.testing.assert_array_equal(plant.sim_tensions(), ZERO)
    slack = plant.sim_free_lengths() - plant.model.paths(np.zeros(6))
    assert np.all((slack >= 0.5) & (slack <= 3.0))
    np.testing.assert_allclose(plant.sim_configuration()[:, 0], 0.0, atol=1e-15)


def test_equal_tensions_keep_the_backbone_straight():
    plant = Plant(CFG)
    run(plant, 0.2, vel=np.full(9, -1.0))  # reel every tendon in alike
    # the three tendons of each group share one tension; the backbone stays straight
    t = plant.sim_tensions()
    for group in (t[0:3], t[3:6], t[6:9]):
        np.testing.assert_allclose(group, group[0], rtol=1e-6)
    np.testing.assert_allclose(plant.sim_configuration()[:, 0], 0.0, atol=1e-9)
    assert t.min() > CFG.control.tension_ref_n


def test_paying_out_makes_a_tendon_exactly_slack():
    plant = Plant(CFG)
    vel = ZERO.copy()
    vel[4] = 5.0
    run(plant, 0.5, vel=vel)
    assert plant.sim_tensions()[4] == 0.0
    assert np.all(plant.sim_tensions() >= 0.0)


def test_reeling_in_tendon_one_bends_the_distal_section_towards_it():
    plant = Plant(CFG)
    vel = ZERO.copy()
    vel[0] = -2.0
    run(plant, 0.5, vel=vel)
    kappa, phi, _ = plant.sim_configuration()[2]
    assert kappa > 1e-3
    assert phi == pytest.approx(math.radians(CFG.geometry.hole_angles_deg[0]), abs=1e-6)


def test_motor_follows_velocity_with_speed_and_acceleration_limits():
    plant = Plant(CFG)
    vel = np.full(9, 1e3)  # far above the speed limit
    plant.step(DT, vel, 0.0, ALL_CLOSED)
    a = CFG.drive.tendon_accel_max_mm_s2
    np.testing.assert_allclose(plant.read_tendon_positions(), a * DT * DT)
    run(plant, 0.2, vel=vel)
    p0 = plant.read_tendon_positions()
    plant.step(DT, vel, 0.0, ALL_CLOSED)
    np.testing.assert_allclose(
        plant.read_tendon_positions() - p0, CFG.drive.tendon_speed_max_mm_s * DT
    )


# -- tubes, ballscrew and Table I ------------------------------------------------------------
FAST_SCREW = load_config(
    use_user_file=False,
    overrides={"drive": {"ballscrew_speed_max_mm_s": 400.0, "ballscrew_accel_max_mm_s2": 2e4}},
)


@functools.cache
def _plant_in_area(area: int) -> Plant:
    """A calibrated plant, all closed, d in the middle of ``area`` (fast screw; built once)."""
    plant = Plant(FAST_SCREW)
    run(plant, 0.3, grip=(True, True, True, False))
    b = FAST_SCREW.drive.area_bounds_mm
    target = 0.5 * (b[area - 1] + b[area])
    for _ in range(5000):
        err = target - plant.read_ballscrew_position()
        if abs(err) < 0.05:
            break
        plant.step(DT, ZERO, float(np.clip(20 * err, -400, 400)), (True, True, True, False))
    run(plant, 0.2)  # stop and close all
    assert plant.d_area() == area
    return plant


def plant_in_area(area: int) -> Plant:
    return copy.deepcopy(_plant_in_area(area))


ROWS = {1: (False, False, False), 2: (True, False, False), 3: (True, True, False)}


@pytest.mark.parametrize("area", [1, 2, 3])
def test_each_table_row_pushes_only_its_section(area):
    plant = plant_in_area(area)
    grip = (*ROWS[area], True)
    run(plant, 0.3, grip=grip)
    assert plant.faults() == StationFault.NONE
    s0 = plant.sim_section_lengths()
    tension0 = plant.sim_tensions()
    x0 = plant.read_ballscrew_position()
    run(plant, 0.5, bs=5.0, grip=grip)
    ds = plant.sim_section_lengths() - s0
    assert ds[area - 1] > 1.0
    assert ds[area - 1] == pytest.approx(plant.read_ballscrew_position() - x0, abs=1e-9)
    np.testing.assert_allclose(np.delete(ds, area - 1), 0.0, atol=1e-12)
    # tendons held: every tendon through the pushed section gets tighter, the others do not
    rises = plant.sim_tensions() - tension0
    through = GEOM.crosses[:, area - 1]
    assert np.all(rises[through] > 1.0)
    np.testing.assert_allclose(rises[~through], 0.0, atol=1e-6)


def test_all_closed_row_holds_every_tube_and_refuses_the_ballscrew():
    plant = Plant(CFG)
    s0 = plant.sim_section_lengths()
    plant.step(DT, ZERO, 5.0, ALL_CLOSED)
    assert StationFault.INVALID_GRIPPER_COMBINATION in plant.faults()
    run(plant, 0.2, bs=5.0)
    assert plant.read_ballscrew_position() == 0.0
    np.testing.assert_array_equal(plant.sim_section_lengths(), s0)


def test_table_one_has_six_valid_combinations_of_twenty_four():
    combos = list(itertools.product((False, True), repeat=3))
    valid = [(c, area) for c in combos for area in (1, 2, 3) if is_valid_combination(c, area)]
    assert len(combos) * 3 == 24
    assert sorted(valid) == sorted((c, a) for c, areas in VALID_COMBINATIONS.items() for a in areas)
    assert len(valid) == 6


@pytest.mark.parametrize(
    "abc,area",
    [
        (c, a)
        for c in itertools.product((False, True), repeat=3)
        for a in (1, 2, 3)
        if not is_valid_combination(c, a)
    ],
)
def test_invalid_combinations_are_refused_and_the_previous_command_kept(abc, area):
    plant = plant_in_area(area)
    before = plant.read_grippers()
    for _ in range(100):
        plant.step(DT, ZERO, 0.0, (*abc, True))
        assert StationFault.INVALID_GRIPPER_COMBINATION in plant.faults()
    assert plant.read_grippers() == before == (GripperState.CLOSED,) * 4
    plant.step(DT, ZERO, 0.0, ALL_CLOSED)  # a valid command clears the condition
    assert StationFault.INVALID_GRIPPER_COMBINATION not in plant.faults()


def test_d_open_is_accepted_only_with_a_b_c_closed_or_all_open():
    """Table I (devices/table_i.py): d open needs a, b, c closed (re-grip) or all open
    (calibration); the other 6 patterns hold a tube by nothing and are refused."""
    accepted = []
    for abc in itertools.product((False, True), repeat=3):
        plant = Plant(CFG)
        plant.step(DT, ZERO, 0.0, (*abc, False))
        if StationFault.INVALID_GRIPPER_COMBINATION not in plant.faults():
            accepted.append(abc)
    assert accepted == [(False, False, False), (True, True, True)]


def test_a_tube_held_by_nothing_does_not_slide():
    """The issue's case: middle bent, a closed, b, c, d open: refused, every tube stays held."""
    plant = plant_in_area(2)
    run(plant, 0.3, grip=(True, False, False, True))
    run(
        plant,
        0.5,
        vel=np.array([0, 0, 0, -4.0, 2.0, 2.0, 0, 0, 0]),
        grip=(True, False, False, True),
    )
    run(plant, 0.3, grip=ALL_CLOSED)
    s0 = plant.sim_section_lengths()
    run(plant, 1.0, grip=(True, False, False, False))
    assert StationFault.INVALID_GRIPPER_COMBINATION in plant.faults()
    assert plant.read_grippers() == (GripperState.CLOSED,) * 4
    np.testing.assert_allclose(plant.sim_section_lengths(), s0, atol=1e-9)


def test_the_plant_the_station_and_the_sequencer_share_one_table_i():
    from ppcm_gui.control import grippers
    from ppcm_gui.core import table_i
    from ppcm_gui.devices.sim.station_node import table_i_allows

    assert grippers._TABLE_I is table_i.TABLE_I
    for combo in itertools.product((False, True), repeat=4):
        for area in (1, 2, 3):
            plant = plant_in_area(area)
            plant.step(DT, ZERO, 0.0, combo)
            ok = StationFault.INVALID_GRIPPER_COMBINATION not in plant.faults()
            assert ok is table_i_allows(combo, area), (combo, area)


def test_gripper_timing():
    plant = Plant(CFG)
    t_open, t_close = CFG.drive.gripper_open_time_s, CFG.drive.gripper_close_time_s
    opened = (True, True, True, False)
    n_open = round(t_open / DT)
    for _ in range(n_open - 1):
        plant.step(DT, ZERO, 0.0, opened)
        assert plant.read_grippers()[3] == GripperState.MOVING
    plant.step(DT, ZERO, 0.0, opened)
    assert plant.read_grippers()[3] == GripperState.OPEN
    for _ in range(round(t_close / DT) - 1):
        plant.step(DT, ZERO, 0.0, ALL_CLOSED)
        assert plant.read_grippers()[3] == GripperState.MOVING
    plant.step(DT, ZERO, 0.0, ALL_CLOSED)
    assert plant.read_grippers()[3] == GripperState.CLOSED


def test_d_open_moves_the_ballscrew_freely_across_areas():
    plant = Plant(FAST_SCREW)
    s0 = plant.sim_section_lengths()
    run(plant, 0.3, grip=(True, True, True, False))
    run(plant, 0.4, bs=400.0, grip=(True, True, True, False))
    assert plant.d_area() == 2
    np.testing.assert_array_equal(plant.sim_section_lengths(), s0)


def test_stroke_limit_stalls_the_ballscrew_and_flags_it():
    short = load_config(
        use_user_file=False, overrides={"sections": {"proximal": {"s_max_mm": 60.0}}}
    )
    plant = Plant(short)
    grip = (False, False, False, True)
    run(plant, 0.3, grip=grip)
    run(plant, 3.0, vel=np.full(9, 8.0), bs=10.0, grip=grip)  # 22 mm of room, 30 mm asked
    assert plant.sim_section_lengths()[0] == 60.0
    assert plant.read_ballscrew_position() == pytest.approx(22.0, abs=1e-9)
    assert StationFault.BALLSCREW_LIMIT in plant.faults()
    run(plant, 0.1, bs=-5.0, grip=grip)  # backing off is allowed
    assert StationFault.BALLSCREW_LIMIT not in plant.faults()
    assert plant.sim_section_lengths()[0] < 60.0


def test_d_cannot_leave_its_area_while_closed():
    plant = Plant(FAST_SCREW)
    run(plant, 0.3, grip=(False, False, False, True))
    run(plant, 0.5, vel=np.full(9, 20.0), bs=400.0, grip=(False, False, False, True))
    assert plant.d_area() == 1
    assert plant.read_ballscrew_position() == pytest.approx(CFG.drive.area_bounds_mm[1], abs=1e-5)
    assert StationFault.BALLSCREW_LIMIT in plant.faults()


# -- faults ----------------------------------------------------------------------------------
def test_tendon_break_carries_no_tension_from_then_on():
    plant = Plant(CFG)
    plant.inject(PlantFault.TENDON_BREAK, tendon=2)
    vel = ZERO.copy()
    vel[2] = -10.0
    run(plant, 0.3, vel=vel)
    assert plant.sim_tensions()[2] == 0.0
    assert abs(plant.read_tensions()[2]) < 0.5  # offset + noise only
    plant.clear_fault(PlantFault.TENDON_BREAK, tendon=2)
    plant.step(DT, ZERO, 0.0, ALL_CLOSED)
    assert plant.sim_tensions()[2] > CFG.control.tension_ref_n


def test_sensor_stuck_freezes_the_reading_and_is_detected():
    plant = Plant(CFG)
    plant.inject(PlantFault.SENSOR_STUCK, tendon=5)
    frozen = plant.read_tensions()[5]
    vel = ZERO.copy()
    vel[5] = -5.0
    for _ in range(40):
        plant.step(DT, vel, 0.0, ALL_CLOSED)
        assert plant.read_tensions()[5] == frozen
    assert plant.sim_tensions()[5] > frozen + 1.0
    assert StationFault.TENSION_SENSOR in plant.faults()
    plant.clear_fault(PlantFault.SENSOR_STUCK)
    run(plant, 0.01)
    assert StationFault.TENSION_SENSOR not in plant.faults()


def test_sensor_dropped_reads_zero_and_is_flagged():
    plant = Plant(CFG)
    plant.inject(PlantFault.SENSOR_DROPPED, tendon=0)
    plant.step(DT, ZERO, 0.0, ALL_CLOSED)
    assert plant.read_tensions()[0] == 0.0
    assert plant.sim_tensions()[0] > 1.0
    assert StationFault.TENSION_SENSOR in plant.faults()


def test_pressure_loss_decays_and_the_grippers_report_a_fault():
    plant = Plant(CFG)
    plant.inject(PlantFault.PRESSURE_LOSS)
    supply, decay = CFG.drive.supply_pressure_mpa, CFG.sim.pressure_decay_time_s
    run(plant, 0.1)
    assert plant.read_pressure() == pytest.approx(supply * (1 - 0.1 / decay), abs=1e-9)
    run(plant, decay - 0.1 + 0.01)
    assert plant.read_pressure() == 0.0
    assert StationFault.PRESSURE_LOW in plant.faults()
    assert plant.read_grippers() == (GripperState.FAULT,) * 4
    plant.clear_fault(PlantFault.PRESSURE_LOSS)
    run(plant, decay + 0.01)
    assert plant.read_pressure() == supply
    assert plant.faults() == StationFault.NONE
    assert plant.read_grippers() == (GripperState.CLOSED,) * 4


def test_slipping_tube_is_pushed_back_by_tension():
    plant = Plant(CFG)
    grip = (False, False, False, True)
    run(plant, 0.3, grip=grip)
    run(plant, 2.0, bs=10.0, vel=np.full(9, 3.0), grip=grip)  # lengthen the proximal section
    run(plant, 0.3, grip=ALL_CLOSED)
    run(plant, 0.3, vel=np.full(9, -10.0))  # now pull hard: tension far above the friction
    s_before = plant.sim_section_lengths()[0]
    assert s_before > GEOM.s_min_mm[0] + 5
    plant.inject(PlantFault.PRESSURE_LOSS)
    run(plant, 1.0)
    assert plant.sim_section_lengths()[0] < s_before - 0.5


@pytest.mark.parametrize("friction", [10.0, 40.0, 1e4])
def test_free_tubes_slide_by_the_friction_law(friction):
    plant = Plant(quiet_config(tube_friction_n=friction, tension_noise_std_n=0.0))
    row1 = (False, False, False, True)
    run(plant, 0.3, grip=row1)
    run(plant, 0.5, bs=10.0, grip=row1)  # lengthen the proximal section, tendons held
    run(plant, 0.2, grip=(False, False, False, False))  # let go of everything
    s0 = plant.sim_section_lengths()
    force = plant.model.axial_forces(plant.sim_curvature_vectors().ravel())
    plant.step(DT, ZERO, 0.0, (False, False, False, False))
    rate = np.maximum(force - friction, 0.0) / CFG.sim.tube_slip_damping_n_s_per_mm
    expected = np.maximum(-rate * DT, GEOM.s_min_mm - s0)  # each slides inside its outer tube
    np.testing.assert_allclose(plant.sim_section_lengths() - s0, expected, atol=1e-12)


def test_motor_stall_stops_that_motor_and_is_flagged():
    plant = Plant(CFG)
    plant.inject(PlantFault.MOTOR_STALL, tendon=3)
    vel = np.full(9, 1.0)
    run(plant, 0.1, vel=vel)
    pos = plant.read_tendon_positions()
    assert pos[3] == 0.0 and np.all(np.delete(pos, 3) > 0.0)
    assert StationFault.MOTOR_STALL in plant.faults()
    run(plant, 0.01)  # not commanded: nothing to detect
    assert StationFault.MOTOR_STALL not in plant.faults()


def test_ballscrew_motor_stall():
    plant = Plant(CFG)
    plant.inject(PlantFault.MOTOR_STALL)  # tendon=None: the ballscrew motor
    run(plant, 0.3, grip=(True, True, True, False))
    run(plant, 0.2, bs=5.0, grip=(True, True, True, False))
    assert plant.read_ballscrew_position() == 0.0
    assert StationFault.MOTOR_STALL in plant.faults()


def test_hold_stops_motors_and_closes_grippers_until_released():
    plant = Plant(CFG)
    run(plant, 0.3, vel=np.full(9, 2.0), grip=(False, False, False, True))
    plant.hold()
    pos = plant.read_tendon_positions()
    run(plant, 0.3, vel=np.full(9, 2.0), grip=(False, False, False, True))
    np.testing.assert_array_equal(plant.read_tendon_positions(), pos)
    assert plant.read_grippers() == (GripperState.CLOSED,) * 4
    plant.release_hold()
    run(plant, 0.1, vel=np.full(9, 2.0), grip=(False, False, False, True))
    assert np.all(plant.read_tendon_positions() > pos)


@pytest.mark.parametrize(
    "call,match",
    [
        (lambda p: p.inject(PlantFault.TENDON_BREAK), "tendon = 0..8"),
        (lambda p: p.inject(PlantFault.TENDON_BREAK, tendon=9), "tendon = 9"),
        (lambda p: p.inject(PlantFault.PRESSURE_LOSS, tendon=1), "not per tendon"),
        (lambda p: p.inject(PlantFault.SENSOR_DROPPED, tendon=1, value=3.0), "value"),
        (lambda p: p.inject("TENDON_BREAK", tendon=1), "PlantFault"),
        (lambda p: p.step(0.0, ZERO, 0.0, ALL_CLOSED), "dt = 0.0"),
        (lambda p: p.step(DT, np.zeros(8), 0.0, ALL_CLOSED), "9 finite"),
        (lambda p: p.step(DT, np.full(9, np.nan), 0.0, ALL_CLOSED), "9 finite"),
        (lambda p: p.step(DT, ZERO, math.inf, ALL_CLOSED), "ballscrew_velocity"),
        (lambda p: p.step(DT, ZERO, 0.0, (True, True, True)), "4 booleans"),
    ],
)
def test_bad_input_is_refused_with_a_clear_message(call, match):
    plant = Plant(CFG)
    with pytest.raises(ValueError, match=match):
        call(plant)


# -- sensors, options, determinism ------------------------------------------------------------
def test_sensor_noise_and_offset_statistics():
    plant = Plant(CFG, seed=11)
    samples = []
    for _ in range(400):
        plant.step(DT, ZERO, 0.0, ALL_CLOSED)
        samples.append(plant.read_tensions() - plant.sim_tensions())
    samples = np.array(samples)
    std = CFG.sim.tension_noise_std_n
    np.testing.assert_allclose(samples.std(axis=0), std, rtol=0.2)
    offsets = samples.mean(axis=0)
    assert np.all(np.abs(offsets) <= CFG.sim.tension_offset_max_n + 4 * std / 20)
    assert np.ptp(offsets) > 0.01  # per-sensor, not one shared value


def test_capstan_friction_reads_higher_reeling_in_than_paying_out():
    plant = Plant(quiet_config(capstan_mu=0.1, tension_noise_std_n=0.0, tension_offset_max_n=0.0))
    run(plant, 0.2, vel=np.full(9, -0.5))
    ratio_in = plant.read_tensions()[0] / plant.sim_tensions()[0]
    run(plant, 0.2, vel=np.full(9, 0.5))
    ratio_out = plant.read_tensions()[0] / plant.sim_tensions()[0]
    run(plant, 0.05)  # stopped: the last direction holds (hysteresis)
    ratio_hold = plant.read_tensions()[0] / plant.sim_tensions()[0]
    wrap = 0.1 * math.radians(CFG.sim.capstan_wrap_angle_deg)
    assert ratio_in == pytest.approx(math.exp(wrap))
    assert ratio_out == pytest.approx(math.exp(-wrap))
    assert ratio_hold == pytest.approx(ratio_out)


def tip_height(plant: Plant) -> float:
    centres = disk_centres(GEOM, plant.sim_curvature_vectors(), plant.sim_section_lengths())
    return float(centres[-1][-1, 1])


@settings(max_examples=20, deadline=None)
@given(u_vectors, fractions)
def test_gravity_energy_matches_the_3d_disk_centres(u, frac):
    config = quiet_config(gravity_m_s2=9.81)
    model = ElasticModel(GEOM, config)
    s = lengths(frac)
    model.set_state(s, np.full(9, 1e3), np.ones(9, dtype=bool))
    centres = disk_centres(GEOM, u, s)
    expected = sum(
        sec.section_mass_g / 1000.0 / len(c) * 9.81 * c[:, 1].sum()
        for sec, c in zip(config.sections, centres, strict=True)
    )
    # two formulations (backbone samples vs disk centres) sum in different orders: rounding only
    assert model.gravity_energy(u) == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_gravity_sags_the_robot_downwards():
    plant = Plant(quiet_config(gravity_m_s2=9.81))
    run(plant, 0.05)
    u = plant.sim_curvature_vectors()
    assert u[0, 1] < -1e-5  # the proximal section carries the most weight and sags towards -y
    np.testing.assert_allclose(u[:, 0], 0.0, atol=1e-9)  # nothing pulls sideways
    assert tip_height(plant) < -0.1
    assert tip_height(Plant(CFG)) == pytest.approx(0.0, abs=1e-9)


def commands(seed: int, n: int) -> list[tuple]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        vel = rng.uniform(-20, 20, 9) * (rng.random(9) < 0.5)
        grip = tuple(bool(x) for x in rng.random(4) < 0.5)
        out.append((vel, float(rng.uniform(-10, 10)), grip))
    return out


def test_deterministic_for_a_seed():
    runs = []
    for seed in (3, 3, 4):
        plant = Plant(CFG, seed=seed, calibrated=False)
        trace = []
        for vel, bs, grip in commands(0, 150):
            plant.step(DT, vel, bs, grip)
            trace.append(np.concatenate([plant.read_tensions(), plant.sim_free_lengths()]))
        runs.append(np.array(trace))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])


@settings(max_examples=12, deadline=None)
@given(st.integers(0, 2**31 - 1), st.booleans(), st.sampled_from([0.0005, 0.002, 0.01]))
def test_no_nan_across_random_commands(seed, calibrated, dt):
    plant = Plant(CFG, seed=seed, calibrated=calibrated)
    for vel, bs, grip in commands(seed, 120):
        plant.step(dt, vel, bs, grip)
        values = np.concatenate(
            [
                plant.read_tensions(),
                plant.read_tendon_positions(),
                plant.sim_tensions(),
                plant.sim_configuration().ravel(),
                plant.sim_free_lengths(),
                [plant.read_ballscrew_position(), plant.read_pressure(), plant.sim_energy()],
            ]
        )
        assert np.all(np.isfinite(values))
        assert np.all(plant.sim_tensions() >= 0.0)
        s = plant.sim_section_lengths()
        assert np.all((s >= GEOM.s_min_mm) & (s <= GEOM.s_max_mm))
        assert 0.0 <= plant.read_ballscrew_position() <= CFG.drive.ballscrew_travel_mm
