"""Engine model package: file validation, stated gaps, row passability, per-point clearance
against brute force, and the shipped examples loading without the simulator."""

from __future__ import annotations

import copy
import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.engine import EngineError, load_engine, passages, row_passage
from ppcm_gui.engine.clearance import blade_pairs, nearest, point_gaps, surface_distances
from ppcm_gui.engine.loader import engine_from_dict, read_toml

COMPRESSOR = load_engine("compressor")
TURBINE = load_engine("turbine")


def test_shipped_examples_load_as_engine_models_without_the_simulator():
    code = (
        "import sys; from ppcm_gui.engine import load_engine; load_engine('turbine'); "
        "assert not any(m.startswith('ppcm_gui.devices') for m in sys.modules), 'devices'; "
        "assert 'PySide6' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
    assert [s.name for s in TURBINE.stages] == ["NGV1", "R1", "NGV2", "R2"]


def test_one_row_per_scene_is_too_tight_on_purpose_and_says_why():
    for model, tight in ((COMPRESSOR, "S0"), (TURBINE, "NGV2")):
        rows = passages(model)
        assert [r.name for r in rows if not r.passable] == [tight]
        bad = next(r for r in rows if not r.passable)
        assert "too tight" in bad.reason and f"{bad.gap_mm:.2f} mm" in bad.reason
        assert bad.margin_mm < 0.5
        for r in rows:
            if r.passable:
                assert r.margin_mm >= 0.5 and "passable" in r.reason
    # a thinner tool passes the turbine's tight row
    assert row_passage(TURBINE, 2, tube_diameter_mm=6.0).passable


@settings(max_examples=30, deadline=None)
@given(st.sampled_from([0, 1, 2, 3]), st.sampled_from(["compressor", "turbine"]))
def test_passage_gap_is_the_distance_between_neighbouring_plates(stage, which):
    """Independent formulation: a sphere midway between two neighbouring blades at the
    evaluation radius, mid-chord, touches both when its diameter is the stated gap (within
    the flat-plate, small-pitch-angle approximation of the formula, 2 %)."""
    model = COMPRESSOR if which == "compressor" else TURBINE
    rp = row_passage(model, stage)
    st_ = model.stages[stage]
    b = model.blades
    k0 = model.blade_id(stage, 0)
    k1 = model.blade_id(stage, 1)

    # mid-chord points of blades 0 and 1 at the evaluation radius, engine frame
    def at_radius(k: int) -> np.ndarray:
        r_mid = 0.5 * (st_.hub_radius_mm + st_.tip_radius_mm)
        return b.center[k] + (rp.radius_mm - r_mid) * b.span_dir[k]

    mid = 0.5 * (at_radius(k0) + at_radius(k1))
    pe = mid[None, :]
    rho = np.hypot(pe[:, 1], pe[:, 2])
    _, ik, d, _ = blade_pairs(model, pe, rho, 50.0)
    nearest_two = np.sort(d[np.isin(ik, [k0, k1])])
    assert 2 * nearest_two[0] == pytest.approx(rp.gap_mm, rel=0.02)


def test_stated_gap_is_checked_against_the_geometry():
    _, data = read_toml("turbine")
    bad = copy.deepcopy(data)
    bad["stage"][3]["passage_gap_mm"] = 11.0
    with pytest.raises(
        EngineError, match=r"stage\[3\]\.passage_gap_mm = 11\.0: the geometry gives 10\.73"
    ):
        engine_from_dict(bad)
    bad = copy.deepcopy(data)
    bad["stage"][0]["blade_count"] = 0
    with pytest.raises(
        EngineError, match=r"stage\[0\]\.blade_count = 0: out of range, allowed \[1, 500\]"
    ):
        engine_from_dict(bad)
    bad = copy.deepcopy(data)
    bad["port"]["tilt_deg"] = 90
    with pytest.raises(
        EngineError, match=r"port\.tilt_deg = 90: out of range, allowed \[-75.0, 75.0\]"
    ):
        engine_from_dict(bad)
    bad = copy.deepcopy(data)
    bad["engine"]["colour"] = "red"
    with pytest.raises(EngineError, match=r"engine\.colour: unknown key"):
        engine_from_dict(bad)
    with pytest.raises(EngineError, match="no such built-in engine model"):
        load_engine("nacelle")


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from(["compressor", "turbine"]))
def test_point_gaps_and_nearest_match_brute_force(seed, which):
    """Per-point gaps (with a cut-off) equal the minimum over casing, hub and every blade
    without pruning; nearest() names the object at that distance."""
    model = COMPRESSOR if which == "compressor" else TURBINE
    rng = np.random.default_rng(seed)
    n = 30
    x = rng.uniform(-150, 60, n)
    rho = rng.uniform(model.hub_radius_mm - 3, model.casing_radius_mm + 1, n)
    ang = rng.uniform(-0.6, 0.6, n)
    pe = np.stack([x, rho * np.cos(ang), rho * np.sin(ang)], axis=1)
    pts = model.to_base(pe)
    d_cas, d_hub, rh = surface_distances(model, pe)
    ip, _, d_all, _ = blade_pairs(model, pe, rh, math.inf)
    brute = np.minimum(d_cas, d_hub)
    np.minimum.at(brute, ip, d_all)
    pg = point_gaps(model, pts, 4.0, cutoff_mm=20.0)
    np.testing.assert_allclose(pg.gap_mm, np.minimum(brute - 4.0, 20.0), atol=1e-9)
    near = nearest(model, pts, 4.0)
    assert near.gap_mm == pytest.approx(brute.min() - 4.0, abs=1e-9)
    assert pg.nearest.gap_mm == pytest.approx(near.gap_mm, abs=1e-9)
    q = model.to_engine(near.surface_point)
    if near.kind == "blade":  # the surface point is on that blade's mid-plane, at that distance
        dist = (
            np.linalg.norm(pe[near.point_index] - q) - 0.5 * model.stages[near.stage].thickness_mm
        )
        assert dist == pytest.approx(near.gap_mm + 4.0, abs=1e-9)
    # normals are unit where the gap is under the cut-off
    inside = pg.gap_mm < 20.0
    np.testing.assert_allclose(np.linalg.norm(pg.normal[inside], axis=1), 1.0, atol=1e-6)


def _brute_blade_distances(model, pe: np.ndarray) -> np.ndarray:
    """(N, B) surface distance of every point to every blade plate, no pruning at all."""
    b = model.blades
    rel = pe[:, None, :] - b.center[None, :, :]
    a = np.clip(np.einsum("nbj,bj->nb", rel, b.span_dir), -b.half_span, b.half_span)
    c = np.clip(np.einsum("nbj,bj->nb", rel, b.chord_dir), -b.half_chord, b.half_chord)
    off = rel - a[..., None] * b.span_dir - c[..., None] * b.chord_dir
    return np.linalg.norm(off, axis=2) - b.half_thickness


@settings(max_examples=40, deadline=None)
@given(
    st.integers(0, 10_000),
    st.integers(1, 90),
    st.floats(0.0, 70.0),
    st.floats(-180.0, 180.0),
    st.floats(0.0, 30.0),
)
def test_angular_windows_never_drop_a_blade_within_the_cut_off(seed, count, stagger, clock, cut):
    """blade_pairs' per-point angular windows against every (point, blade) distance on a
    random row, points all round the axis (also near it), any cut-off; clearance() and
    nearest() (growing cut-offs) find the brute-force minimum."""
    rng = np.random.default_rng(seed)
    data = {
        "name": "row",
        "engine": {
            "casing_radius_mm": 120.0,
            "hub_radius_mm": 20.0,
            "hub_start_mm": -50.0,
            "hub_end_mm": 50.0,
        },
        "port": {"axial_mm": 0.0, "angle_deg": 0.0, "tilt_deg": 0.0, "diameter_mm": 10.0},
        "stage": [
            {
                "name": "R",
                "kind": "rotor" if seed % 2 else "stator",
                "axial_mm": 0.0,
                "blade_count": count,
                "hub_radius_mm": 25.0,
                "tip_radius_mm": 100.0,
                "chord_mm": 20.0,
                "stagger_deg": stagger,
                "thickness_mm": 1.0,
                "clocking_deg": clock,
            }
        ],
    }
    model = engine_from_dict(data)
    n = 40
    rho = rng.uniform(0.0, 119.0, n)
    ang = rng.uniform(-math.pi, math.pi, n)
    pe = np.stack([rng.uniform(-25, 25, n), rho * np.cos(ang), rho * np.sin(ang)], axis=1)
    brute = _brute_blade_distances(model, pe)
    _, _, rh = surface_distances(model, pe)
    ip, ik, d, _ = blade_pairs(model, pe, rh, cut)
    found = np.full(brute.shape, np.inf)
    found[ip, ik] = d
    np.testing.assert_allclose(found[ip, ik], brute[ip, ik], atol=1e-9)
    within = brute <= cut
    assert np.all(np.isfinite(found[within]))  # every pair within the cut-off is there
    d_cas, d_hub, _ = surface_distances(model, pe)
    best = min(float(d_cas.min()), float(d_hub.min()), float(brute.min()))
    pts = model.to_base(pe)
    assert nearest(model, pts, 4.0).gap_mm == pytest.approx(best - 4.0, abs=1e-9)
    from ppcm_gui.engine.clearance import clearance

    assert clearance(model, pts, 4.0) == pytest.approx(best - 4.0, abs=1e-9)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from(["compressor", "turbine"]))
def test_casing_normals_are_the_gradient_of_the_casing_distance(seed, which):
    """Closed-form casing normals (annulus, port bore, port wall) against central differences
    of surface_distances, for points around the port and in the annulus."""
    from ppcm_gui.engine.surfaces import _casing_normals

    model = COMPRESSOR if which == "compressor" else TURBINE
    rng = np.random.default_rng(seed)
    n = 60
    base = np.stack(
        [rng.uniform(-12, 12, n), rng.uniform(-12, 12, n), rng.uniform(-30, 400, n)], axis=1
    )
    pe = model.to_engine(base)
    _, _, rho = surface_distances(model, pe)
    normals = _casing_normals(model, pe, rho)
    h = 1e-6
    for i in range(n):
        fd = np.array(
            [
                (
                    surface_distances(model, pe[i : i + 1] + h * e)[0][0]
                    - surface_distances(model, pe[i : i + 1] - h * e)[0][0]
                )
                / (2 * h)
                for e in np.eye(3)
            ]
        )
        if abs(np.linalg.norm(fd) - 1.0) > 1e-3:
            continue  # on a seam between pieces: no gradient to compare with
        np.testing.assert_allclose(normals[i], fd / np.linalg.norm(fd), atol=1e-5)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from(["compressor", "turbine"]))
def test_rim_normals_are_the_gradient_of_the_casing_distance_below_the_hole(seed, which):
    """Just below the port hole the casing distance runs through the point's projection on
    the casing; ``rim_normals`` (closed form) against normalised central differences."""
    from ppcm_gui.engine.surfaces import _casing_normals, rim_normals

    model = COMPRESSOR if which == "compressor" else TURBINE
    rng = np.random.default_rng(seed)
    n = 400
    s0 = model.port.standoff_mm  # the port's casing crossing along the port axis
    d = model.port.diameter_mm
    base = np.stack(
        [rng.uniform(-d, d, n), rng.uniform(-d, d, n), s0 + rng.uniform(-d, 2 * d, n)], axis=1
    )
    pe = model.to_engine(base)
    _, _, rho = surface_distances(model, pe)
    q = pe.copy()
    q[:, 1:] *= (model.casing_radius_mm / rho)[:, None]
    below = (rho <= model.casing_radius_mm) & model.in_port_hole(q)
    assert below.sum() >= 10
    pe, rho = pe[below], rho[below]
    normals = rim_normals(model, pe, rho)
    np.testing.assert_allclose(_casing_normals(model, pe, rho), normals)
    h = 1e-6
    checked = 0
    for i in range(len(pe)):
        fd = np.array(
            [
                (
                    surface_distances(model, pe[i : i + 1] + h * e)[0][0]
                    - surface_distances(model, pe[i : i + 1] - h * e)[0][0]
                )
                / (2 * h)
                for e in np.eye(3)
            ]
        )
        if np.linalg.norm(fd) < 1e-3:
            continue
        np.testing.assert_allclose(normals[i], fd / np.linalg.norm(fd), atol=1e-5)
        checked += 1
    assert checked >= 10
