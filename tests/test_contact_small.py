"""The scalar contact query for a handful of points (``engine/contact_small.py``) gives the
vectorised query's pairs, gaps, surface points and normals, in the same order."""

from __future__ import annotations

import importlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.devices.sim.scene import Scene
from ppcm_gui.engine.contact_small import SMALL_MAX
from tests.test_contact import WALL_SCENE

clearance = importlib.import_module("ppcm_gui.engine.clearance")
SCENES = {"turbine": Scene.load("turbine"), "compressor": Scene.load("compressor")}
SCENES["plate"] = WALL_SCENE


def _points(model, rng: np.random.Generator, n: int) -> np.ndarray:
    """Points where every piece of the query matters: in and around the port bore (base
    frame), on the far side of blade surfaces, near the hub and casing (engine frame)."""
    out = []
    for _ in range(n):
        kind = rng.integers(0, 4)
        if kind == 0:  # along the robot's reach from the port
            out.append(rng.uniform([-12, -12, -20], [12, 12, 220]))
        elif kind == 1 and model.stages:  # near a blade plate
            si = int(rng.integers(len(model.stages)))
            bl = int(rng.integers(model.stages[si].blade_count))
            p = model.blade_point(si, bl, rng.uniform(-0.1, 1.1), rng.uniform(-0.1, 1.1))
            out.append(p + rng.normal(0.0, 3.0, 3))
        elif kind == 2:  # around the port's rim and bore (the casing's pieces)
            out.append(rng.uniform([-8, -8, -6], [8, 8, 6]))
        else:  # near the hub drum (engine frame), or anywhere inside the casing
            r = rng.uniform(0.5, 1.2) * max(model.hub_radius_mm, 20.0)
            a = rng.uniform(-np.pi, np.pi)
            x = rng.uniform(model.hub_extent_mm[0] - 15, model.hub_extent_mm[1] + 15)
            out.append(model.to_base(np.array([x, r * np.cos(a), r * np.sin(a)])))
    return np.array(out)


@settings(max_examples=80, deadline=None)
@given(
    st.sampled_from(sorted(SCENES)),
    st.integers(0, 100_000),
    st.integers(1, SMALL_MAX),
    st.floats(0.5, 12.0),
    st.booleans(),
)
def test_scalar_query_equals_the_vectorised_query(name, seed, n, radius, normals):
    model = SCENES[name]
    p = _points(model, np.random.default_rng(seed), n)
    fast = clearance.contact_arrays(model, p, radius, with_normals=normals)
    ref = clearance.vector_contact_arrays(model, p, radius, normals)
    np.testing.assert_array_equal(fast.point_index, ref.point_index)
    np.testing.assert_array_equal(fast.kind, ref.kind)
    np.testing.assert_array_equal(fast.stage, ref.stage)
    np.testing.assert_array_equal(fast.blade, ref.blade)
    np.testing.assert_allclose(fast.gap_mm, ref.gap_mm, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.surface_point, ref.surface_point, rtol=0, atol=1e-9)
    if normals:
        np.testing.assert_allclose(fast.normal, ref.normal, rtol=0, atol=1e-7)
    else:
        assert fast.normal is None and ref.normal is None


def test_the_scalar_path_finds_contact_with_each_kind_of_object():
    """Not vacuous: with a generous radius the scenes give casing, hub and blade pairs."""
    rng = np.random.default_rng(3)
    kinds = set()
    for model in SCENES.values():
        for _ in range(200):
            ca = clearance.contact_arrays(model, _points(model, rng, SMALL_MAX), 12.0)
            kinds.update(int(k) for k in ca.kind)
    assert kinds == {0, 1, 2}


def test_bad_points_still_get_the_clear_error():
    with pytest.raises(ValueError, match="points"):
        clearance.contact_arrays(SCENES["turbine"], np.array([[np.nan, 0.0, 0.0]]), 4.0)
