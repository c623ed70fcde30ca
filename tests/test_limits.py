"""The one curvature/bend limit: array and scalar forms agree, and the limit is the bend bound."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from ppcm_gui.core import limits

lengths = st.floats(0.0, 200.0)
positive = st.floats(1e-4, 1.0)


@given(s=lengths, kmax=positive, bend=st.floats(0.01, math.pi), nh=st.floats(0.0, 50.0))
def test_scalar_limit_equals_the_array_limit(s: float, kmax: float, bend: float, nh: float) -> None:
    array = limits.curvature_limit(np.array([s]), np.array([kmax]), np.array([bend]), nh)[0]
    assert limits.curvature_limit_scalar(s, kmax, bend, nh) == float(array)


@given(s=st.floats(1.0, 200.0), kmax=positive, bend=st.floats(0.01, math.pi), nh=st.floats(0, 0.9))
def test_at_the_limit_neither_bound_is_exceeded_and_one_binds(
    s: float, kmax: float, bend: float, nh: float
) -> None:
    k = limits.curvature_limit_scalar(s, kmax, bend, nh)
    theta = limits.bend_angle(k, s, nh)
    assert k <= kmax and theta <= bend * (1 + 1e-12)
    assert math.isclose(k, kmax) or math.isclose(theta, bend, rel_tol=1e-9)
