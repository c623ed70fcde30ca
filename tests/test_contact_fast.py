"""The plant's contact fast paths give the results of the reference formulation.

``contact.ExternalLoads`` keeps the frames and penetrating pairs of the last energy evaluation
(the line search's trial) for the gradient at the same shape, queries each candidate once
(with normals), and bounds the samples' motion by per-sample weights kept between calls while
the section lengths stay put. None of it may change the physics: energies, gradients and
Hessians equal a brute-force evaluation (a fresh model: every sample queried), the fast bound
equals the general one, and whole plant trajectories equal those with the fast paths off.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.core.config import load_config
from ppcm_gui.devices.sim.contact import ExternalLoads, ReferenceExternalLoads
from ppcm_gui.devices.sim.geometry import PlantGeometry
from ppcm_gui.devices.sim.plant import Plant
from ppcm_gui.devices.sim.scene import Scene
from tests.test_contact import WALL_SCENE, lengths

CFG = load_config(use_user_file=False, overrides={"sim": {"tension_noise_std_n": 0.0}})
GEOM = PlantGeometry.from_config(CFG)
TURBINE = Scene.load("turbine")
GRAVITY = np.array([0.0, -9.81, 0.0])
MASSES = np.array([0.004, 0.003, 0.002])
fractions = st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3).map(np.array)


_Reference = ReferenceExternalLoads  # the fast paths off


def _loads(scene: Scene) -> ExternalLoads:
    return ExternalLoads(GEOM, MASSES, GRAVITY, scene, stiffness_n_per_mm=200.0)


def _brute(scene: Scene, u: np.ndarray, s: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """A fresh model has no references: every sample is queried exactly."""
    return _loads(scene).evaluate(u, s)


def _pressed(rng: np.random.Generator) -> np.ndarray:
    u = np.zeros(6)
    u[1] = rng.uniform(0.002, 0.012)  # proximal toward +y: into the plate
    u[2:] = rng.uniform(-0.01, 0.01, 4)
    return u


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), fractions, st.integers(3, 15), st.booleans())
def test_fast_paths_equal_the_brute_force_evaluation(seed, frac, moves, turbine):
    """A random walk of shapes (small steps, sometimes a push-pull step, sometimes the same
    shape twice, energy before gradient as in the line search or the gradient alone): every
    energy, gradient and Hessian equals the brute-force one."""
    scene = TURBINE if turbine else WALL_SCENE
    rng = np.random.default_rng(seed)
    s = lengths(frac)
    u = _pressed(rng) * (0.3 if turbine else 1.0)
    ext = _loads(scene)
    for _ in range(moves):
        if rng.random() < 0.8:
            u = u + rng.normal(0.0, 3e-4, 6)
        if rng.random() < 0.2:
            s = np.clip(s + rng.normal(0.0, 0.5, 3), GEOM.s_min_mm, GEOM.s_max_mm)
        e_ref, g_ref, h_ref = _brute(scene, u, s)
        if rng.random() < 0.7:
            assert abs(ext.energy(u, s) - e_ref) <= 1e-9 * max(1.0, abs(e_ref))
        e, g, h = ext.evaluate(u, s)
        assert abs(e - e_ref) <= 1e-9 * max(1.0, abs(e_ref))
        np.testing.assert_allclose(g, g_ref, rtol=1e-9, atol=1e-9 * max(1.0, np.abs(g_ref).max()))
        np.testing.assert_allclose(h, h_ref, rtol=1e-9, atol=1e-9 * max(1.0, np.abs(h_ref).max()))


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), fractions, st.integers(1, 8))
def test_fast_bound_equals_the_general_bound_at_common_lengths(seed, frac, moves):
    rng = np.random.default_rng(seed)
    s = lengths(frac)
    ext = _loads(WALL_SCENE)
    u = _pressed(rng) * 0.5
    ext.energy(u, s)  # every sample referenced at s
    for _ in range(moves):
        u = u + rng.normal(0.0, 5e-4, 6)
        assert ext._ref_s_common is not None
        fast = ext._moved_bound(u, s)
        np.testing.assert_allclose(fast, ext._moved_bound_general(u, s), rtol=1e-12, atol=1e-12)
        ext.energy(u, s)  # moves some references on


def test_after_push_pull_the_bound_returns_to_its_fast_path():
    ext = _loads(WALL_SCENE)
    s = GEOM.s_min_mm + 5.0
    u = np.zeros(6)
    u[1] = 0.004
    ext.energy(u, s)
    assert ext._ref_s_common is not None
    s2 = s + np.array([0.5, 0.0, 0.0])
    ext.energy(u + 1e-3, s2)  # only the candidates move their references to s2
    if ext._ref_s_common is None:
        for _ in range(40):
            ext.energy(u + 1e-3, s2)
    assert ext._ref_s_common is not None and np.array_equal(ext._ref_s_common, s2)


def _run(plant: Plant, steps: int, vel: np.ndarray, ballscrew: float, grip: tuple) -> None:
    for _ in range(steps):
        plant.step(0.002, vel, ballscrew, grip)


def test_plant_trajectories_equal_those_with_the_fast_paths_off():
    """Pressed on the plate with tendons moving, then pushing the proximal tube (push-pull,
    lengths change), then idle: the fast plant follows the reference plant step by step."""
    fast = Plant(CFG, scene=WALL_SCENE)
    ref = Plant(CFG, scene=WALL_SCENE)
    ref.model.external.__class__ = _Reference
    press = np.zeros(9)
    press[[6, 8]] = -4.0
    row1 = (False, False, False, True)
    phases = [
        (250, press, 0.0, (True,) * 4),
        (100, np.zeros(9), 0.0, row1),
        (200, np.zeros(9), 3.0, row1),
        (100, -press, 0.0, (True,) * 4),
    ]
    for steps, vel, bs, grip in phases:
        for _ in range(steps // 25):
            _run(fast, 25, vel, bs, grip)
            _run(ref, 25, vel, bs, grip)
            np.testing.assert_allclose(
                fast.sim_curvature_vectors(), ref.sim_curvature_vectors(), rtol=0, atol=1e-10
            )
            np.testing.assert_allclose(
                fast.sim_section_lengths(), ref.sim_section_lengths(), rtol=0, atol=1e-10
            )
            np.testing.assert_allclose(fast.sim_tensions(), ref.sim_tensions(), atol=1e-8)
            assert fast.faults() == ref.faults()
    assert ref.sim_contacts() or fast.model.external.refreshes > 0


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(-0.03, 0.03), min_size=6, max_size=6).map(np.array),
    fractions,
    st.lists(st.integers(0, 10_000), min_size=1, max_size=8),
)
def test_few_sample_points_and_jacobians_equal_the_vectorised_rows(u, frac, picks):
    """The scalar arc path for a few samples (the contact candidates) against the rows of the
    all-samples evaluation (the vectorised arc path)."""
    ext = _loads(WALL_SCENE)
    chain = ext.chain
    s = lengths(frac)
    state = chain.state(u, s)
    idx = np.array(picks) % ext.backbone.size
    every = chain.points(state)
    np.testing.assert_allclose(chain.points(state, idx), every[idx], rtol=0, atol=1e-12)
    full = chain.jacobian(state, np.arange(ext.backbone.size))
    np.testing.assert_allclose(chain.jacobian(state, idx), full[idx], rtol=0, atol=1e-11)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(-0.03, 0.03), min_size=6, max_size=6).map(np.array),
    fractions,
    st.lists(st.floats(-10.0, 10.0), min_size=3, max_size=3).map(np.array),
)
def test_gravity_gradient_by_statics_equals_the_sum_of_disk_jacobians(u, frac, g):
    """The statics form (per-arc forces and moments) against J_j^T m_j g summed over disks."""
    ext = ExternalLoads(GEOM, MASSES, g)
    chain = ext.chain
    state = chain.state(u, lengths(frac))
    jd = chain.jacobian(state, ext.backbone.disk_index)
    summed = np.einsum("dj,djl->l", ext.mass[:, None] * g[None, :], jd)
    statics = chain.gravity_gradient(state, ext.mass, g)
    np.testing.assert_allclose(
        statics, summed, rtol=1e-10, atol=1e-10 * max(1.0, np.abs(summed).max())
    )


@settings(max_examples=40, deadline=None)
@given(
    st.integers(0, 10_000),
    fractions,
    st.booleans(),
    st.lists(st.integers(0, 10_000), min_size=1, max_size=24),
)
def test_scalar_query_of_a_few_candidates_equals_the_vectorised_query(seed, frac, turbine, picks):
    """``_query_few`` (section frames, ``contact_small.small_pairs``) against ``_query``
    (segment frames, ``clearance.contact_arrays``): the same lowest gaps and penetrating
    pairs, in the same order, with the same normals and surface points."""
    scene = TURBINE if turbine else WALL_SCENE
    rng = np.random.default_rng(seed)
    s = lengths(frac)
    u = _pressed(rng) * (0.3 if turbine else 1.0)
    ext = _loads(scene)
    cand = np.unique(np.array(picks) % ext.backbone.size)
    lowest, found = ext._query_few(ext._frames(u, s), cand)
    ref_lowest, ref_found = ext._query(u, s, ext.chain.state(u, s, jacobian=False), cand)
    np.testing.assert_allclose(lowest, ref_lowest, rtol=0, atol=1e-9)
    assert (found is None) == (ref_found is None)
    if found is None or ref_found is None:
        return
    np.testing.assert_array_equal(found[0], ref_found[0])
    for name in ("point_index", "kind", "stage", "blade"):
        np.testing.assert_array_equal(getattr(found[1], name), getattr(ref_found[1], name))
    for name in ("gap_mm", "surface_point", "normal"):
        np.testing.assert_allclose(
            getattr(found[1], name), getattr(ref_found[1], name), rtol=0, atol=1e-9
        )
