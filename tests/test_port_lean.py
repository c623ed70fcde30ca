"""The port's circumferential lean (``[port] lean_deg``): the base frame, the bore and the rim
normals with a leaning port, against independent geometry and finite differences."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.engine import EngineError
from ppcm_gui.engine.loader import engine_from_dict, read_toml
from ppcm_gui.engine.surfaces import _casing_normals, rim_normals, surface_distances

_, TURBINE_DATA = read_toml("turbine")


def _model(tilt: float, lean: float, angle: float = 0.0, axial: float = 0.0):
    data = copy.deepcopy(TURBINE_DATA)
    data["port"].update(tilt_deg=tilt, lean_deg=lean, angle_deg=angle, axial_mm=axial)
    return engine_from_dict(data)


def _axis_independent(tilt: float, lean: float, angle: float) -> np.ndarray:
    """The port axis as two rotations of the inward normal: tilt about e_theta toward +X_E,
    then lean about the tilted plane's normal toward +e_theta (engine frame)."""
    psi, tau, lam = (math.radians(v) for v in (angle, tilt, lean))
    er = np.array([0.0, math.cos(psi), math.sin(psi)])
    et = np.array([0.0, -math.sin(psi), math.cos(psi)])

    def rot(axis: np.ndarray, a: float, v: np.ndarray) -> np.ndarray:  # Rodrigues
        k = axis / np.linalg.norm(axis)
        return v * math.cos(a) + np.cross(k, v) * math.sin(a) + k * (k @ v) * (1 - math.cos(a))

    tilted = rot(et, tau, -er)  # -e_r about e_theta goes toward +e_x for tau > 0
    return rot(np.cross(tilted, et), lam, tilted) if lam else tilted


LEANS = st.floats(-60.0, 60.0)
TILTS = st.floats(-55.0, 55.0)
ANGLES = st.floats(-180.0, 180.0)


@settings(max_examples=60, deadline=None)
@given(TILTS, LEANS, ANGLES)
def test_the_base_frame_stays_orthonormal_and_its_z_is_the_port_axis(tilt, lean, angle):
    m = _model(tilt, lean, angle)
    R = m.T_engine_base[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(R[:, 2], _axis_independent(tilt, lean, angle), atol=1e-12)
    # x is the engine axis projected normal to z: in the plane of e_x and z, toward aft
    ex = np.array([1.0, 0.0, 0.0])
    assert abs(np.linalg.det(np.stack([R[:, 0], R[:, 2], ex]))) < 1e-12
    assert R[:, 0] @ ex > 0
    # the inclination from the casing normal is the angle of z from -e_r
    psi = math.radians(angle)
    er = np.array([0.0, math.cos(psi), math.sin(psi)])
    assert m.port.inclination_deg == pytest.approx(
        math.degrees(math.acos(min(1.0, -er @ R[:, 2]))), abs=1e-5
    )


@settings(max_examples=40, deadline=None)
@given(TILTS, LEANS, ANGLES, st.floats(0.0, 1.0))
def test_the_bore_axis_is_the_port_axis_and_ends_at_the_port_centre(tilt, lean, angle, frac):
    m = _model(tilt, lean, angle, axial=-20.0)
    s0 = m.port.standoff_mm
    centre = m.to_engine(np.array([[0.0, 0.0, s0]]))[0]
    psi = math.radians(angle)
    np.testing.assert_allclose(
        centre,
        [-20.0, m.casing_radius_mm * math.cos(psi), m.casing_radius_mm * math.sin(psi)],
        atol=1e-9,
    )
    # on the axis, outside the casing: the bore wall is half a diameter away all round
    on_axis = m.to_engine(np.array([[0.0, 0.0, 0.9 * frac * s0]]))
    d_cas, _, rho = surface_distances(m, on_axis)
    if rho[0] > m.casing_radius_mm + 1.0:
        assert d_cas[0] == pytest.approx(0.5 * m.port.diameter_mm)
    # a point 1 mm off the axis (any direction normal to it) is 1 mm nearer the wall
    off = m.to_engine(np.array([[math.cos(7 * frac), math.sin(7 * frac), 0.5 * s0]]))
    d_off, _, rho_off = surface_distances(m, off)
    if rho_off[0] > m.casing_radius_mm + 1.0:
        assert d_off[0] == pytest.approx(0.5 * m.port.diameter_mm - 1.0)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.floats(-50.0, -20.0), st.floats(-45.0, 45.0))
def test_rim_normals_match_finite_differences_with_a_lean(seed, tilt, lean):
    m = _model(tilt, lean)
    rng = np.random.default_rng(seed)
    n = 400
    s0, d = m.port.standoff_mm, m.port.diameter_mm
    base = np.stack(
        [rng.uniform(-d, d, n), rng.uniform(-d, d, n), s0 + rng.uniform(-d, 2 * d, n)], axis=1
    )
    pe = m.to_engine(base)
    _, _, rho = surface_distances(m, pe)
    q = pe.copy()
    q[:, 1:] *= (m.casing_radius_mm / rho)[:, None]
    below = (rho <= m.casing_radius_mm) & m.in_port_hole(q)
    pe, rho = pe[below], rho[below]
    normals = rim_normals(m, pe, rho)
    np.testing.assert_allclose(_casing_normals(m, pe, rho), normals)
    h, checked = 1e-6, 0
    for i in range(len(pe)):
        fd = np.array(
            [
                (
                    surface_distances(m, pe[i : i + 1] + h * e)[0][0]
                    - surface_distances(m, pe[i : i + 1] - h * e)[0][0]
                )
                / (2 * h)
                for e in np.eye(3)
            ]
        )
        if np.linalg.norm(fd) < 1e-3:
            continue
        np.testing.assert_allclose(normals[i], fd / np.linalg.norm(fd), atol=1e-5)
        checked += 1
    assert checked >= 5


def test_lean_defaults_to_zero_and_bad_values_name_key_value_and_range():
    data = copy.deepcopy(TURBINE_DATA)
    data["port"].pop("lean_deg", None)
    plain = engine_from_dict(data)
    assert plain.port.lean_deg == 0.0
    zero = _model(
        data["port"]["tilt_deg"], 0.0, data["port"]["angle_deg"], data["port"]["axial_mm"]
    )
    np.testing.assert_array_equal(plain.T_engine_base, zero.T_engine_base)
    data["port"]["lean_deg"] = 61.0
    with pytest.raises(EngineError, match=r"port\.lean_deg = 61\.0: out of range, allowed \[-60"):
        engine_from_dict(data)
    data["port"]["lean_deg"] = "30"
    with pytest.raises(EngineError, match=r"port\.lean_deg = '30': expected a number"):
        engine_from_dict(data)
    data["port"].update(lean_deg=60.0, tilt_deg=75.0)
    with pytest.raises(EngineError, match=r"port\.lean_deg = 60\.0: .* from the casing normal"):
        engine_from_dict(data)
