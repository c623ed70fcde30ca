"""The elastic model's scalar evaluation against its previous numpy form and finite differences.

``elastic.ElasticModel`` computes energy, gradient, exact and Gauss-Newton Hessians in scalar
Python (the Gauss-Newton product in numpy); ``elastic_reference.ReferenceElasticModel`` keeps
the numpy formulation. Random shapes, lengths, free lengths (taut and slack tendons), broken
tendons, with and without gravity + contact: equal to roundoff, and the Newton step from them
agrees.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.core.config import load_config
from ppcm_gui.devices.sim.elastic import ElasticModel
from ppcm_gui.devices.sim.elastic_reference import ReferenceElasticModel
from ppcm_gui.devices.sim.fixtures import wall_scene
from ppcm_gui.devices.sim.plant import Plant
from ppcm_gui.devices.sim.scene import Scene

CFG = load_config(use_user_file=False)
PLATE = Scene.from_dict(wall_scene(gravity_m_s2=9.81))

u_vectors = st.lists(st.floats(-0.02, 0.02), min_size=6, max_size=6).map(np.array)
fractions = st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3).map(np.array)
# a tendon exactly at zero stretch is taut in one formulation and slack in the other by
# roundoff (the kink of max(0, stretch)): keep clear of it
slacks = st.lists(st.floats(-2.0, 0.5).filter(lambda x: abs(x) > 1e-6), min_size=9, max_size=9).map(
    np.array
)
broken = st.lists(st.booleans(), min_size=9, max_size=9).map(np.array)


def _pair(scene: Scene | None) -> tuple[ElasticModel, ReferenceElasticModel]:
    plant = Plant(CFG, scene=scene) if scene is not None else Plant(CFG)
    model = plant.model
    ref = ReferenceElasticModel(model.geom, CFG)
    ref.external = model.external
    return model, ref


def _close(a: np.ndarray | float, b: np.ndarray | float, rel: float) -> None:
    scale = max(1.0, float(np.max(np.abs(b))))
    np.testing.assert_allclose(a, b, rtol=0, atol=rel * scale)


@settings(max_examples=40, deadline=None)
@given(u_vectors, fractions, slacks, broken, st.booleans())
def test_scalar_evaluation_equals_the_numpy_reference(u, frac, slack, cut, plate):
    model, ref = _pair(PLATE if plate else None)
    g = model.geom
    s = g.s_min_mm + frac * (g.s_max_mm - g.s_min_mm)
    model.set_state(s, np.ones(9), np.ones(9, dtype=bool))
    free = model.paths(u) + slack  # slack < 0: taut (stretched by -slack)
    for m in (model, ref):
        m.set_state(s, free, ~cut)
    a, b = model.evaluate(u), ref.evaluate(u)
    # tendon stretch is a difference of ~500 mm paths: roundoff ~1e-13 of the energy
    _close(a.energy, b.energy, 1e-11)
    _close(a.grad, b.grad, 1e-10)
    _close(a.hess, b.hess, 1e-10)
    _close(a.hess_gn, b.hess_gn, 1e-10)
    _close(model.energy(u), ref.energy(u), 1e-11)
    _close(model.paths(u), ref.paths(u), 1e-12)
    _close(model.tensions(u), ref.tensions(u), 1e-9)
    step, exact = model._newton_step(a)
    step_ref, exact_ref = ref._newton_step(b)
    assert exact == exact_ref
    _close(step, step_ref, 1e-7)


@settings(max_examples=25, deadline=None)
@given(u_vectors, fractions, slacks)
def test_scalar_gradient_matches_finite_differences(u, frac, slack):
    model, _ = _pair(None)
    g = model.geom
    s = g.s_min_mm + frac * (g.s_max_mm - g.s_min_mm)
    model.set_state(s, np.ones(9), np.ones(9, dtype=bool))
    model.set_state(s, model.paths(u) + slack, np.ones(9, dtype=bool))
    ev = model.evaluate(u)
    h = 1e-7
    fd = np.array(
        [(model.energy(u + h * e) - model.energy(u - h * e)) / (2 * h) for e in np.eye(6)]
    )
    np.testing.assert_allclose(ev.grad, fd, rtol=1e-5, atol=1e-4 * max(1.0, np.abs(fd).max()))
