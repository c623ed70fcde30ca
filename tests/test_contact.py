"""Gravity and contact in the plant: exact Jacobians, gradients vs finite differences, and the
plant bending against metal (tensions respond, contacts reported, penetration bounded)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from ppcm_gui.core.config import load_config
from ppcm_gui.core.station import StationFault
from ppcm_gui.devices.sim.backbone import Backbone
from ppcm_gui.devices.sim.contact import ExternalLoads
from ppcm_gui.devices.sim.elastic import ElasticModel
from ppcm_gui.devices.sim.fixtures import wall_scene
from ppcm_gui.devices.sim.geometry import PlantGeometry, disk_centres, segment_frames
from ppcm_gui.devices.sim.plant import Plant
from ppcm_gui.devices.sim.scene import Scene

CFG = load_config(use_user_file=False, overrides={"sim": {"tension_noise_std_n": 0.0}})
GEOM = PlantGeometry.from_config(CFG)
BB = Backbone(GEOM)
DT = 0.002
ALL_CLOSED = (True, True, True, True)

curv = st.floats(-0.02, 0.02)
u_vectors = st.lists(curv, min_size=6, max_size=6).map(np.array)
fractions = st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3).map(np.array)

WALL = wall_scene()  # a flat plate beside the port (devices/sim/fixtures.py)
WALL_SCENE = Scene.from_dict(WALL)


def lengths(frac: np.ndarray) -> np.ndarray:
    return GEOM.s_min_mm + frac * (GEOM.s_max_mm - GEOM.s_min_mm)


@settings(max_examples=25, deadline=None)
@given(u_vectors, fractions)
def test_backbone_samples_are_the_explicit_chain(u, frac):
    """Disk centres equal the homogeneous-transform chain; arc samples lie on the arcs."""
    s = lengths(frac)
    p = BB.points(u, s)
    # atol: the reference's (1 - cos(kappa a)) / kappa loses ~1e-16 / kappa mm to cancellation
    np.testing.assert_allclose(
        p[BB.disk_index], np.concatenate(disk_centres(GEOM, u, s)), atol=1e-6
    )
    frames = [f for sec in segment_frames(GEOM, u, s) for f in sec]
    ref = np.array([f[:3, 3] for f in frames])
    # every sample is within the arc's sagitta of the explicit frame polyline, never far off
    d = np.linalg.norm(p[:, None, :] - ref[None, :, :], axis=2).min(axis=1)
    a_max = float(GEOM.arc_lengths(GEOM.s_max_mm).max())
    assert d.max() <= 0.5 * a_max + 1e-9
    assert np.linalg.norm(np.diff(p, axis=0), axis=1).max() <= 2.5 + 1e-9


@settings(max_examples=25, deadline=None)
@given(u_vectors, fractions)
def test_backbone_jacobian_matches_finite_differences(u, frac):
    s = lengths(frac)
    _, J = BB.points_and_jacobian(u, s)
    h = 1e-6
    for ell in range(6):
        du = np.zeros(6)
        du[ell] = h
        fd = (BB.points(u + du, s) - BB.points(u - du, s)) / (2 * h)
        np.testing.assert_allclose(J[:, :, ell], fd, rtol=1e-6, atol=2e-5)


@settings(max_examples=25, deadline=None)
@given(u_vectors, fractions, st.sampled_from(["port-y", "turbine"]))
def test_gravity_gradient_matches_finite_differences(u, frac, where):
    scene = Scene.load("turbine") if where == "turbine" else None
    g = -9.81 * scene.up if scene is not None else np.array([0.0, -9.81, 0.0])
    masses = np.array([sec.section_mass_g / 1000.0 / sec.n_segments for sec in CFG.sections])
    ext = ExternalLoads(GEOM, masses, g)
    s = lengths(frac)
    _, grad, _ = ext.evaluate(u, s)
    h = 1e-7
    fd = np.array(
        [(ext.energy(u + h * e, s) - ext.energy(u - h * e, s)) / (2 * h) for e in np.eye(6)]
    )
    # central differences of an energy of ~10 N mm lose ~1e-16 E / h to rounding per entry
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-7 * max(1.0, np.abs(fd).max()))


def _pressed_u(rng: np.random.Generator) -> np.ndarray:
    u = np.zeros(6)
    u[1] = rng.uniform(0.002, 0.012)  # proximal toward +y, into the wall
    u[2:] = rng.uniform(-0.01, 0.01, 4)
    return u


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), fractions)
def test_penalty_gradient_matches_finite_differences(seed, frac):
    """Where the tube sinks into the plate, casing or both, the analytic penalty gradient is
    the derivative of the penalty energy (finite differences away from contact switches)."""
    rng = np.random.default_rng(seed)
    u = _pressed_u(rng)
    s = lengths(frac)
    ext = ExternalLoads(GEOM, np.zeros(3), np.zeros(3), WALL_SCENE, stiffness_n_per_mm=200.0)
    energy, grad, hess = ext.evaluate(u, s)
    assert energy == pytest.approx(ext.energy(u, s), rel=1e-12, abs=1e-12)
    h = 1e-7
    e0 = ext.energy(u, s)
    fwd = np.array([(ext.energy(u + h * e, s) - e0) / h for e in np.eye(6)])
    bwd = np.array([(e0 - ext.energy(u - h * e, s)) / h for e in np.eye(6)])
    # a contact switch (the closest face of an object changes) is a kink of the energy: the
    # one-sided slopes differ by far more than the curvature over h explains; skip such points
    scale = max(1.0, np.abs(fwd).max(), np.abs(bwd).max())
    assume(np.all(np.abs(fwd - bwd) <= 1e-3 * scale))
    fd = 0.5 * (fwd + bwd)
    np.testing.assert_allclose(grad, fd, rtol=1e-4, atol=1e-6 * max(1.0, np.abs(fd).max()))
    eig = np.linalg.eigvalsh(hess)
    assert eig.min() >= -1e-12 * max(1.0, eig.max())  # Gauss-Newton: positive semidefinite


def _bend_into_wall(plant: Plant, seconds: float) -> None:
    vel = np.zeros(9)
    vel[[6, 8]] = -4.0  # reel in tendons 7 and 9 (170 and 50 deg): proximal bends toward +y
    for _ in range(round(seconds / DT)):
        plant.step(DT, vel, 0.0, ALL_CLOSED)


def test_a_bending_section_bends_around_the_metal_and_tensions_respond():
    """Reeling in the proximal tendons toward the plate: the free robot swings its tip through
    where the plate is; the walled one stops short at the plate, its middle section bending
    back (the energy minimum with the penalty), with the tendons carrying the difference."""
    free = Plant(CFG)
    walled = Plant(CFG, scene=WALL_SCENE)
    assert walled.sim_contacts() == []  # straight: clear of the plate
    assert 0.0 < walled.sim_clearance().gap_mm < 1.0
    _bend_into_wall(free, 0.6)
    _bend_into_wall(walled, 0.6)
    u_free, u_wall = free.sim_curvature_vectors(), walled.sim_curvature_vectors()
    assert u_wall[0, 1] < u_free[0, 1] - 1e-3  # the proximal stops bending toward +y earlier
    assert u_wall[1, 1] < u_free[1, 1] - 1e-3  # and the middle bends back, around the plate
    # the free robot's shape would be deep inside the plate ("a ghost")
    assert WALL_SCENE.clearance(free.sim_backbone_points(), 4.0) < -1.0
    contacts = walled.sim_contacts()
    assert contacts and {c.kind for c in contacts} == {"blade"}
    assert all(c.stage == 0 and c.blade == 0 for c in contacts)
    deepest = contacts[0]
    assert 0.0 < deepest.depth_mm < 0.2  # a stiff penalty: the tube barely sinks in
    assert deepest.force_n == pytest.approx(200.0 * deepest.depth_mm)
    assert walled.sim_clearance().gap_mm == pytest.approx(-deepest.depth_mm, abs=1e-9)
    assert np.abs(walled.sim_tensions() - free.sim_tensions()).max() > 0.2  # tensions respond


def test_pushing_a_section_head_on_into_metal_stalls_the_ballscrew():
    """The edge of a plate right below the tip: pushing the proximal section (Table I row 1,
    gripper d in area I on tube 1) stops at the edge with a motor stall, barely into it."""
    across = {
        **WALL,
        "stage": [
            {
                **WALL["stage"][0],
                "stagger_deg": 80.0,
                "hub_radius_mm": 20.0,
                "tip_radius_mm": 34.0,  # the straight 160 mm robot ends at r = 40
                "chord_mm": 80.0,
                "clocking_deg": 0.0,
            }
        ],
    }
    plant = Plant(CFG, scene=Scene.from_dict(across))
    assert plant.sim_contacts() == []
    grip = (False, False, False, True)
    for _ in range(round(0.3 / DT)):
        plant.step(DT, np.zeros(9), 0.0, grip)
    s0 = plant.sim_section_lengths()[0]
    stalled = False
    for _ in range(round(1.0 / DT)):
        plant.step(DT, np.zeros(9), 10.0, grip)
        if plant.faults() & StationFault.MOTOR_STALL:
            stalled = True
            break
    assert stalled
    assert 1.0 < plant.sim_section_lengths()[0] - s0 < 2.5  # it extended up to the edge
    deepest = plant.sim_contacts()[0]
    assert deepest.kind == "blade" and deepest.section == 2
    assert deepest.depth_mm < 0.3  # stopped, not driven through


def test_gravity_is_on_in_the_scenes_and_sags_the_turbine_robot_down():
    turbine = Scene.load("turbine")
    compressor = Scene.load("compressor")
    assert turbine.gravity_m_s2 == compressor.gravity_m_s2 == pytest.approx(9.81)
    plant = Plant(CFG, scene=turbine)
    for _ in range(25):
        plant.step(DT, np.zeros(9), 0.0, ALL_CLOSED)
    tip = plant.sim_backbone_points()[-1]
    straight_tip = np.array([0.0, 0.0, GEOM.s_min_mm.sum()])
    down = -turbine.up
    assert (tip - straight_tip) @ down > 0.05  # the tilted robot sags toward the engine's down
    # the radial compressor port: gravity along the robot, no sag sideways
    vertical = Plant(CFG, scene=compressor)
    for _ in range(25):
        vertical.step(DT, np.zeros(9), 0.0, ALL_CLOSED)
    np.testing.assert_allclose(vertical.sim_curvature_vectors(), 0.0, atol=1e-9)


def test_elastic_model_without_scene_or_gravity_has_no_external_terms():
    model = ElasticModel(GEOM, CFG)
    assert not model.external.active
    e, g, h = model.external.evaluate(np.full(6, 0.01), GEOM.s_min_mm)
    assert e == 0.0 and not g.any() and not h.any()


@settings(max_examples=25, deadline=None)
@given(u_vectors, fractions)
def test_closed_form_chain_matches_the_complex_step_reference(u, frac):
    """frames.SegmentChain (the hot path) against backbone.Backbone (complex step)."""
    from ppcm_gui.devices.sim.frames import SegmentChain

    s = lengths(frac)
    chain = SegmentChain(BB)
    p_ref, j_ref = BB.points_and_jacobian(u, s)
    st = chain.state(u, s)
    np.testing.assert_allclose(chain.points(st), p_ref, atol=1e-9)
    np.testing.assert_allclose(chain.disk_points(st), p_ref[BB.disk_index], atol=1e-9)
    np.testing.assert_allclose(chain.jacobian(st, np.arange(BB.size)), j_ref, atol=1e-8)
    # the path lengths are the straight robot's z
    straight = chain.points(chain.state(np.zeros(6), s, jacobian=False))
    np.testing.assert_allclose(chain.path_lengths(s), straight[:, 2], atol=1e-9)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 10_000), fractions, st.integers(2, 12))
def test_broad_phase_energy_equals_the_brute_force_penalty(seed, frac, moves):
    """Along a random walk of shapes (the broad phase keeps its references between calls)
    the penalty energy equals the one summed over every sample and object, and the gradient
    matches finite differences of the energy."""
    from ppcm_gui.engine.clearance import contact_arrays

    rng = np.random.default_rng(seed)
    s = lengths(frac)
    ext = ExternalLoads(GEOM, np.zeros(3), np.zeros(3), WALL_SCENE, stiffness_n_per_mm=200.0)
    u = _pressed_u(rng)
    for _ in range(moves):
        u = u + rng.normal(0.0, 5e-4, 6)
        s = np.clip(s + rng.normal(0.0, 0.3, 3), GEOM.s_min_mm, GEOM.s_max_mm)
        ca = contact_arrays(WALL_SCENE, BB.points(u, s), ext.radius)
        pen = np.minimum(ca.gap_mm, 0.0)
        brute = 0.5 * ext.k * float(pen @ pen)
        assert ext.energy(u, s) == pytest.approx(brute, rel=1e-9, abs=1e-12)
    _, grad, _ = ext.evaluate(u, s)
    h = 1e-7
    fd = np.array(
        [(ext.energy(u + h * e, s) - ext.energy(u - h * e, s)) / (2 * h) for e in np.eye(6)]
    )
    np.testing.assert_allclose(grad, fd, rtol=1e-4, atol=1e-6 * max(1.0, np.abs(fd).max()))


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 10_000), fractions, st.integers(1, 10))
def test_clearance_lower_bound_never_exceeds_the_true_clearance(seed, frac, moves):
    rng = np.random.default_rng(seed)
    s = lengths(frac)
    ext = ExternalLoads(GEOM, np.zeros(3), np.zeros(3), WALL_SCENE, stiffness_n_per_mm=200.0)
    u = _pressed_u(rng) * 0.5
    ext.energy(u, s)
    for _ in range(moves):
        u = u + rng.normal(0.0, 5e-4, 6)
        s = np.clip(s + rng.normal(0.0, 0.3, 3), GEOM.s_min_mm, GEOM.s_max_mm)
        true = WALL_SCENE.clearance(BB.points(u, s), ext.radius)
        assert ext.clearance_lower_bound(u, s) <= true + 1e-9
        if rng.random() < 0.5:
            ext.energy(u, s)  # the broad phase moves some references on
