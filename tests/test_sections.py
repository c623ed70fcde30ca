"""The per-section scalar path (``devices/sim/sections.py``) against independent formulations.

Points and Jacobians against the segment chain (``frames.SegmentChain``) and the complex-step
backbone (``backbone.Backbone``), the gravity potential against the explicit homogeneous-
transform disk centres (``geometry.disk_centres``), its gradient against finite differences
and the segment chain's statics; at the straight pose too (the series branch of S and C).
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.core.config import load_config
from ppcm_gui.devices.sim.backbone import Backbone
from ppcm_gui.devices.sim.frames import SegmentChain
from ppcm_gui.devices.sim.geometry import PlantGeometry, disk_centres
from ppcm_gui.devices.sim.sections import SectionChain

CFG = load_config(use_user_file=False)
GEOM = PlantGeometry.from_config(CFG)
BB = Backbone(GEOM)
SEG = SegmentChain(BB)
SEC = SectionChain(BB)
ALL = np.arange(BB.size)

# curvatures from exactly straight through the series branch (|u| a < 0.1) to strongly bent
scales = st.sampled_from([0.0, 1e-9, 1e-5, 1e-3, 1.0, 2.0])
u_vectors = st.tuples(st.lists(st.floats(-0.03, 0.03), min_size=6, max_size=6), scales).map(
    lambda t: np.array(t[0]) * t[1]
)
fractions = st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3).map(np.array)
gravities = st.lists(st.floats(-10.0, 10.0), min_size=3, max_size=3).map(np.array)
masses = st.lists(st.floats(1e-4, 1e-2), min_size=3, max_size=3).map(np.array)


def lengths(frac: np.ndarray) -> np.ndarray:
    return GEOM.s_min_mm + frac * (GEOM.s_max_mm - GEOM.s_min_mm)


@settings(max_examples=60, deadline=None)
@given(u_vectors, fractions)
def test_points_equal_the_segment_chain_and_the_backbone(u, frac):
    s = lengths(frac)
    p = SEC.points(SEC.state(u, s), ALL)
    np.testing.assert_allclose(p, SEG.points(SEG.state(u, s, jacobian=False)), atol=1e-10)
    np.testing.assert_allclose(p, BB.points(u, s), atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(u_vectors, fractions, st.lists(st.integers(0, BB.size - 1), min_size=1, max_size=6))
def test_jacobians_equal_the_segment_chain_and_the_complex_step(u, frac, picks):
    s = lengths(frac)
    idx = np.array(picks)
    state = SEC.state(u, s)
    jac = SEC.jacobian(state, idx)
    scale = max(1.0, float(np.abs(jac).max()))
    ref = SEG.jacobian(SEG.state(u, s), idx)
    np.testing.assert_allclose(jac, ref, rtol=0, atol=1e-12 * scale)
    _, j_cs = BB.points_and_jacobian(u, s)
    np.testing.assert_allclose(jac, j_cs[idx], rtol=0, atol=1e-9 * scale)
    normals = np.random.default_rng(len(picks)).normal(size=(len(idx), 3))
    np.testing.assert_allclose(
        SEC.normal_jacobian(state, idx, normals),
        np.einsum("kj,kjl->kl", normals, jac),
        rtol=0,
        atol=1e-12 * scale,
    )


@settings(max_examples=30, deadline=None)
@given(u_vectors, fractions, st.integers(0, BB.size - 1))
def test_jacobian_matches_finite_differences(u, frac, i):
    s = lengths(frac)
    idx = np.array([i])
    jac = SEC.jacobian(SEC.state(u, s), idx)[0]
    h = 1e-6
    for ell in range(6):
        du = np.zeros(6)
        du[ell] = h
        fd = (SEC.points(SEC.state(u + du, s), idx) - SEC.points(SEC.state(u - du, s), idx))[0]
        np.testing.assert_allclose(jac[:, ell], fd / (2 * h), rtol=1e-6, atol=2e-5)


@settings(max_examples=40, deadline=None)
@given(u_vectors, fractions, masses, gravities)
def test_gravity_potential_equals_the_explicit_disk_centres(u, frac, m, g):
    s = lengths(frac)
    centres = disk_centres(GEOM, u, s)
    ref = sum(m[k] * float(np.sum(c @ g)) for k, c in enumerate(centres))
    got = SEC.gravity_potential(SEC.state(u, s), m, g)
    # the reference's (1 - cos(kappa a)) / kappa loses ~1e-16 / kappa mm to cancellation
    assert abs(got - ref) <= 1e-6 * float(np.abs(g).sum()) * float(m.sum()) * 40


@settings(max_examples=40, deadline=None)
@given(u_vectors, fractions, masses, gravities)
def test_gravity_gradient_equals_the_statics_of_the_segment_chain(u, frac, m, g):
    s = lengths(frac)
    got = SEC.gravity_gradient(SEC.state(u, s), m, g)
    ref = SEG.gravity_gradient(SEG.state(u, s), m[BB.disk_section], g)
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-10 * max(1.0, np.abs(ref).max()))


@settings(max_examples=30, deadline=None)
@given(u_vectors, fractions, masses, gravities)
def test_gravity_gradient_matches_finite_differences(u, frac, m, g):
    s = lengths(frac)
    got = SEC.gravity_gradient(SEC.state(u, s), m, g)
    h = 1e-7
    fd = np.empty(6)
    for ell in range(6):
        du = np.zeros(6)
        du[ell] = h
        e_p = SEC.gravity_potential(SEC.state(u + du, s), m, g)
        e_m = SEC.gravity_potential(SEC.state(u - du, s), m, g)
        fd[ell] = (e_p - e_m) / (2 * h)
    np.testing.assert_allclose(got, fd, rtol=1e-5, atol=1e-6 * max(1.0, np.abs(fd).max()))
