"""Kinematics core: round trips, exact Jacobian, decoupling, limits, 3D geometry, paper eqs."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from ppcm_gui.control import kinematics as kin
from ppcm_gui.control.kinematics import (
    ANCHORED,
    TENDONS_THROUGH,
    InfeasibleLengthsError,
    ManipulatorModel,
    SectionGeometry,
)
from ppcm_gui.core.config import load_config

MODEL = ManipulatorModel()
CFG = load_config(use_user_file=False)
D, H = MODEL.sections[0].d, MODEL.sections[0].h
NS = [g.n for g in MODEL.sections]
FAST = settings(max_examples=100, deadline=None)
SLOW = settings(max_examples=25, deadline=None)

phi_any = st.floats(-3 * math.pi, 3 * math.pi, allow_nan=False)


@st.composite
def working_configuration(draw: st.DrawFn) -> np.ndarray:
    """Any C in the working range: s in [s_min, s_max], kappa in [0, kappa_max], any phi."""
    rows = []
    for k in range(3):
        kappa = draw(st.floats(0.0, float(MODEL.kappa_max[k])))
        s = draw(st.floats(float(MODEL.s_min[k]), float(MODEL.s_max[k])))
        rows.append([kappa, draw(phi_any), s])
    return np.array(rows)


@st.composite
def feasible_configuration(draw: st.DrawFn) -> np.ndarray:
    """Beyond the working range: kappa a up to 0.9 pi, kappa d up to 0.95, s from n h to 2 s_max.

    At kappa a = pi the Jacobian is singular (dL/ds = 0), so the round trip loses digits there.
    """
    rows = []
    for k, g in enumerate(MODEL.sections):
        s = draw(st.floats(g.disk_length + 1e-3, 2 * float(MODEL.s_max[k])))
        kmax = min(0.95 / g.d, 0.9 * g.n * math.pi / (s - g.disk_length))
        rows.append([draw(st.floats(0.0, kmax)), draw(phi_any), s])
    return np.array(rows)


def planar(c: np.ndarray) -> np.ndarray:
    """(kappa cos phi, kappa sin phi, s): the chart in which straight sections are regular."""
    return np.column_stack([c[:, 0] * np.cos(c[:, 1]), c[:, 0] * np.sin(c[:, 1]), c[:, 2]])


def numeric_jacobian(c: np.ndarray) -> np.ndarray:
    steps = np.tile([1e-7, 1e-6, 1e-5], 3)
    out = np.empty((9, 9))
    for col in range(9):
        dc = np.zeros(9)
        dc[col] = steps[col]
        plus = MODEL.tendon_lengths(c + dc.reshape(3, 3))
        minus = MODEL.tendon_lengths(c - dc.reshape(3, 3))
        out[:, col] = (plus - minus) / (2 * steps[col])
    return out


# ------------------------------------------------------------------------------ contract


def test_model_reads_the_config() -> None:
    assert [g.n for g in MODEL.sections] == [s.n_segments for s in CFG.sections]
    assert all(g.d == CFG.geometry.tendon_pitch_radius_mm for g in MODEL.sections)
    assert all(g.h == CFG.geometry.disk_height_mm for g in MODEL.sections)
    np.testing.assert_allclose(np.degrees(MODEL.hole_angles), CFG.geometry.hole_angles_deg)
    np.testing.assert_allclose(MODEL.s_min, [s.s_min_mm for s in CFG.sections])
    np.testing.assert_allclose(MODEL.s_max, [s.s_max_mm for s in CFG.sections])
    np.testing.assert_allclose(MODEL.kappa_max, [s.kappa_max_per_mm for s in CFG.sections])
    np.testing.assert_allclose(
        MODEL.bend_max, np.radians([s.bend_capability_deg for s in CFG.sections])
    )
    assert MODEL.hole_angles.shape == (9,)
    for arr in (MODEL.hole_angles, MODEL.s_min, MODEL.s_max, MODEL.kappa_max, MODEL.bend_max):
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = 1.0
    with pytest.raises(AttributeError, match="immutable"):
        MODEL.sections = ()  # type: ignore[misc]


def test_section_geometry_rejects_bad_values() -> None:
    assert SectionGeometry(8, 3.0, 3.0).disk_length == 24.0
    for bad in [(0, 3.0, 3.0), (2.5, 3.0, 3.0), (8, -1.0, 3.0), (8, 3.0, math.nan)]:
        with pytest.raises(ValueError, match="SectionGeometry"):
            SectionGeometry(*bad)


def test_duplicate_hole_is_refused() -> None:
    angles = list(CFG.geometry.hole_angles_deg)
    angles[4] = angles[0] + 0.5
    cfg = load_config(use_user_file=False, overrides={"geometry": {"hole_angles_deg": angles}})
    with pytest.raises(ValueError, match=r"tendons 1 and 5"):
        ManipulatorModel(cfg)


# --------------------------------------------------------------------------- round trips


@FAST
@given(working_configuration())
def test_round_trip_configuration_lengths_configuration(c: np.ndarray) -> None:
    back = MODEL.configuration(MODEL.tendon_lengths(c))
    assert np.all(back[:, 0] >= 0.0)
    assert np.all((back[:, 1] > -math.pi) & (back[:, 1] <= math.pi))
    np.testing.assert_allclose(planar(back), planar(c), rtol=0, atol=1e-11)
    for k in range(3):
        if c[k, 0] > 1e-6:  # phi is meaningful: it must match modulo 2 pi
            assert abs(math.remainder(back[k, 1] - c[k, 1], 2 * math.pi)) < 1e-8


@FAST
@given(feasible_configuration())
def test_round_trip_beyond_working_range(c: np.ndarray) -> None:
    lengths = MODEL.tendon_lengths(c)
    back = MODEL.configuration(lengths)
    # Curvature is read from length differences of order d kappa (s - n h): with almost no arc
    # left (s -> n h) its resolution is a few ulps of the lengths over d (s - n h).
    arc = c[:, 2] - np.array([g.disk_length for g in MODEL.sections])
    ulps = 64 * np.finfo(float).eps * float(np.max(lengths))
    kappa_tol = 1e-10 + ulps / (MODEL.sections[0].d * arc)
    err = np.abs(planar(back) - planar(c))
    assert np.all(err[:, :2] <= kappa_tol[:, None] + 1e-9 * np.abs(planar(c)[:, :2])), err
    np.testing.assert_allclose(back[:, 2], c[:, 2], rtol=1e-9, atol=1e-10)


@FAST
@given(
    working_configuration(),
    st.lists(st.floats(-3.0, 3.0), min_size=9, max_size=9),
)
def test_round_trip_lengths_configuration_lengths(c: np.ndarray, noise: list[float]) -> None:
    lengths = MODEL.tendon_lengths(c) + np.array(noise)
    try:
        back = MODEL.configuration(lengths)
    except InfeasibleLengthsError:
        assume(False)
    np.testing.assert_allclose(MODEL.tendon_lengths(back), lengths, rtol=0, atol=1e-9)


def test_bend_of_pi_per_segment_survives_the_round_trip() -> None:
    n, nh = MODEL.sections[2].n, MODEL.sections[2].disk_length
    s = 160.0  # long enough that kappa = n pi / (s - n h) still has kappa d < 1
    c = np.array([[0.0, 0.0, 50.0], [0.0, 0.0, 50.0], [n * math.pi / (s - nh), 1.0, s]])
    back = MODEL.configuration(MODEL.tendon_lengths(c))
    np.testing.assert_allclose(back, c, rtol=1e-9, atol=1e-9)


# ------------------------------------------------------------------------------ Jacobian


@FAST
@given(working_configuration())
def test_jacobian_matches_central_differences(c: np.ndarray) -> None:
    exact, numeric = MODEL.jacobian(c), numeric_jacobian(c)
    scale = np.abs(numeric).max(axis=0) + 1.0
    assert np.all(np.abs(exact - numeric) <= 2e-6 * scale)


@FAST
@given(feasible_configuration())
def test_jacobian_matches_central_differences_beyond_working_range(c: np.ndarray) -> None:
    exact, numeric = MODEL.jacobian(c), numeric_jacobian(c)
    scale = np.abs(numeric).max(axis=0) + 1.0
    assert np.all(np.abs(exact - numeric) <= 1e-5 * scale)


def test_jacobian_is_continuous_where_its_series_takes_over() -> None:
    # u = kappa (s - n h) / (2 n) = 0.1 is where d/dkappa switches to its series.
    g, s = MODEL.sections[0], 150.0
    kappa = 0.1 * 2 * g.n / (s - g.disk_length)
    rows = [[kappa * (1 + e), 0.7, s] for e in (-1e-9, 1e-9)]
    below, above = (MODEL.jacobian([r, [0.01, 0.0, 60.0], [0.01, 0.0, 90.0]]) for r in rows)
    np.testing.assert_allclose(below[:, 0], above[:, 0], rtol=1e-7)


# ---------------------------------------------------------------------------- decoupling


@FAST
@given(working_configuration(), working_configuration())
def test_sections_move_only_the_tendons_through_them(c: np.ndarray, other: np.ndarray) -> None:
    base = MODEL.tendon_lengths(c)
    for k in range(3):
        moved = c.copy()
        moved[k] = other[k]
        changed = MODEL.tendon_lengths(moved) != base
        assert not changed[TENDONS_THROUGH[k] :].any()
    jac = MODEL.jacobian(c)
    for k in range(3):
        assert not jac[TENDONS_THROUGH[k] :, 3 * k : 3 * k + 3].any()


@FAST
@given(working_configuration(), st.floats(-0.5, 0.5), st.integers(0, 8))
def test_forward_map_is_decoupled(c: np.ndarray, delta: float, tendon: int) -> None:
    lengths = MODEL.tendon_lengths(c)
    before = MODEL.configuration(lengths)
    lengths[tendon] += delta
    try:
        after = MODEL.configuration(lengths)
    except InfeasibleLengthsError:
        assume(False)
    own = next(k for k in range(3) if tendon in ANCHORED[k])
    # Changing a tendon anchored in section `own` leaves the more proximal sections unchanged.
    np.testing.assert_array_equal(after[:own], before[:own])


# ------------------------------------------------------------------ straight, near straight


@pytest.mark.parametrize("kappa", [0.0, 1e-300, 1e-12, 1e-8])
def test_near_straight_is_finite_and_continuous(kappa: float) -> None:
    c = np.array([[kappa, 0.4, 100.0], [kappa, -2.0, 90.0], [kappa, 3.0, 120.0]])
    straight = c.copy()
    straight[:, 0] = 0.0
    lengths = MODEL.tendon_lengths(c)
    jac = MODEL.jacobian(c)
    back = MODEL.configuration(lengths, phi_hint=c[:, 1])
    for arr in (lengths, jac, back, MODEL.tip_pose(c), MODEL.backbone_points(c)):
        assert np.all(np.isfinite(arr))
    # Lipschitz in kappa with the constants d s (lengths) and s^2 (Jacobian): no jump at 0.
    np.testing.assert_allclose(lengths, MODEL.tendon_lengths(straight), rtol=0, atol=1e3 * kappa)
    np.testing.assert_allclose(jac, MODEL.jacobian(straight), rtol=0, atol=1e5 * kappa)
    np.testing.assert_allclose(planar(back), planar(c), rtol=0, atol=1e-13)
    assert np.all(back[:, 0] >= 0.0)


def test_straight_keeps_the_phi_hint_and_is_exactly_straight() -> None:
    c = np.array([[0.0, 0.0, 100.0], [0.02, 1.0, 90.0], [0.0, 0.0, 120.0]])
    lengths = MODEL.tendon_lengths(c)
    back = MODEL.configuration(lengths, phi_hint=[0.3, -1.0, 7.0])
    assert back[0, 0] == 0.0 and back[2, 0] == 0.0
    assert back[0, 1] == 0.3
    assert back[2, 1] == pytest.approx(7.0 - 2 * math.pi, abs=1e-15)
    assert back[1, 1] == pytest.approx(1.0, abs=1e-10)  # a bent section ignores the hint
    assert np.array_equal(MODEL.configuration(lengths)[[0, 2], 1], [0.0, 0.0])
    np.testing.assert_allclose(back[:, 2], c[:, 2], rtol=1e-14)


@FAST
@given(working_configuration())
def test_negative_kappa_is_phi_plus_pi(c: np.ndarray) -> None:
    flipped = c.copy()
    flipped[:, 0] *= -1
    turned = c.copy()
    turned[:, 1] += math.pi
    np.testing.assert_allclose(
        MODEL.tendon_lengths(flipped), MODEL.tendon_lengths(turned), rtol=0, atol=1e-10
    )
    sign = np.tile([-1.0, 1.0, 1.0], 3)  # d/dkappa flips with kappa, the rest is the same
    np.testing.assert_allclose(
        MODEL.jacobian(flipped) * sign, MODEL.jacobian(turned), rtol=0, atol=1e-8
    )
    np.testing.assert_allclose(MODEL.tip_pose(flipped), MODEL.tip_pose(turned), atol=1e-10)


# ------------------------------------------------------------------------------- Table II


def test_table_two_length_to_diameter_ratio() -> None:
    od = CFG.geometry.disk_outer_diameter_mm
    assert MODEL.s_min.sum() / od == pytest.approx(20.0)
    assert MODEL.s_max.sum() / od == pytest.approx(62.75)
    for k, (lo, hi) in enumerate([(4.75, 20.25), (5.50, 19.75), (9.75, 22.75)]):
        assert MODEL.s_min[k] / od == pytest.approx(lo)
        assert MODEL.s_max[k] / od == pytest.approx(hi)


@pytest.mark.parametrize("k", [0, 1, 2])
def test_each_section_reaches_its_bending_capability(k: int) -> None:
    g = MODEL.sections[k]
    assert MODEL.s_min[k] > g.disk_length
    # Shortest s at which kappa_max bends the section by its capability, inside the length range.
    s = g.disk_length + MODEL.bend_max[k] / MODEL.kappa_max[k]
    assert MODEL.s_min[k] <= s <= MODEL.s_max[k]
    c = np.array([[0.0, 0.0, float(MODEL.s_min[i])] for i in range(3)])
    c[k] = [MODEL.kappa_max[k], 0.5, s]
    assert MODEL.bend_angles(c)[k] == pytest.approx(MODEL.bend_max[k], rel=1e-12)
    back = MODEL.configuration(MODEL.tendon_lengths(c))
    np.testing.assert_allclose(back[k], c[k], rtol=1e-10)


# ------------------------------------------------------------------- independent 3D model


def _rot_z(a: float) -> np.ndarray:
    out = np.eye(4)
    out[:2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
    return out


def _move_z(z: float) -> np.ndarray:
    out = np.eye(4)
    out[2, 3] = z
    return out


def _arc(kappa: float, phi: float, a: float) -> np.ndarray:
    """Textbook constant-curvature arc in the plane phi (1/kappa form, kappa != 0 only)."""
    if abs(kappa) < sys.float_info.min:  # subnormal: sin(kappa a) / kappa rounds to garbage
        return _move_z(a)
    t = kappa * a
    bend = np.eye(4)
    bend[:3, :3] = [[math.cos(t), 0, math.sin(t)], [0, 1, 0], [-math.sin(t), 0, math.cos(t)]]
    bend[:3, 3] = [2 * math.sin(t / 2) ** 2 / kappa, 0.0, math.sin(t) / kappa]  # no 1 - cos
    return _rot_z(phi) @ bend @ _rot_z(-phi)


def _reference(c: np.ndarray) -> tuple[list[list[np.ndarray]], np.ndarray]:
    """Disk frames by chaining matrices; tendon lengths as sums of 3D hole-to-hole distances."""
    frame, disks, lengths = np.eye(4), [], np.zeros(9)
    for k, g in enumerate(MODEL.sections):
        kappa, phi, s = c[k]
        a = (s - g.disk_length) / g.n
        section = [frame]
        for _ in range(g.n):
            nxt = frame @ _move_z(g.h / 2) @ _arc(kappa, phi, a) @ _move_z(g.h / 2)
            for j in range(TENDONS_THROUGH[k]):
                t = MODEL.hole_angles[j]
                hole = np.array([g.d * math.cos(t), g.d * math.sin(t), 0.0, 1.0])
                exit_ = frame @ _move_z(g.h / 2) @ hole
                entry = nxt @ _move_z(-g.h / 2) @ hole
                lengths[j] += g.h + np.linalg.norm(exit_[:3] - entry[:3])
            frame = nxt
            section.append(frame)
        disks.append(section)
    return disks, lengths


@SLOW
@given(working_configuration())
def test_independent_3d_geometry(c: np.ndarray) -> None:
    disks, lengths = _reference(c)
    np.testing.assert_allclose(MODEL.tendon_lengths(c), lengths, rtol=0, atol=1e-9)
    for k, frames in enumerate(MODEL.disk_frames(c)):
        np.testing.assert_allclose(frames, np.array(disks[k]), rtol=0, atol=1e-9)
    sections = MODEL.section_frames(c)
    np.testing.assert_allclose(sections[1:], [d[-1] for d in disks], rtol=0, atol=1e-9)
    tip = MODEL.tip_pose(c)
    np.testing.assert_allclose(tip, disks[2][-1], rtol=0, atol=1e-9)
    np.testing.assert_allclose(tip[:3, :3] @ tip[:3, :3].T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(MODEL.backbone_points(c)[2, -1], tip[:3, 3], rtol=0, atol=1e-9)


@SLOW
@given(working_configuration())
def test_backbone_passes_through_every_disk_centre_and_has_length_s(c: np.ndarray) -> None:
    disks = MODEL.disk_frames(c)
    for per in {g.n + 1 for g in MODEL.sections}:  # samples exactly at the disk centres
        points = MODEL.backbone_points(c, per_section=per)
        for k, g in enumerate(MODEL.sections):
            if g.n + 1 == per:
                np.testing.assert_allclose(points[k], disks[k][:, :3, 3], rtol=0, atol=1e-9)
    fine = MODEL.backbone_points(c, per_section=4000)
    for k in range(3):
        length = np.linalg.norm(np.diff(fine[k], axis=0), axis=1).sum()
        assert c[k, 2] * (1 - 1e-6) <= length <= c[k, 2] * (1 + 1e-9)
        if k:
            np.testing.assert_allclose(fine[k, 0], fine[k - 1, -1], atol=1e-9)


@FAST
@given(working_configuration())
def test_bend_angle_is_the_turn_of_the_tangent(c: np.ndarray) -> None:
    # The tip tangent in the section's base frame is (sin t cos phi, sin t sin phi, cos t); this
    # also holds past t = pi, which the working range reaches (0.025 /mm over 138 mm).
    frames = MODEL.section_frames(c)
    for k, theta in enumerate(MODEL.bend_angles(c)):
        tangent = frames[k][:3, :3].T @ frames[k + 1][:3, 2]
        phi = c[k, 1]
        expected = [
            math.sin(theta) * math.cos(phi),
            math.sin(theta) * math.sin(phi),
            math.cos(theta),
        ]
        np.testing.assert_allclose(tangent, expected, rtol=0, atol=1e-9)


# ------------------------------------------------------------- the paper's construction


def f_inv(kappa: float, phi: float, s: float, n: int) -> np.ndarray:
    """Eq. (2) corrected: + n h, and tendon 3's phase sin(phi - 60 deg) with a + sign."""
    k_ = 2 * n * math.sin(kappa * (s - n * H) / (2 * n))
    r = math.radians
    return n * H + k_ / kappa * np.array(
        [
            1 - D * kappa * math.sin(phi),
            1 + D * kappa * math.sin(phi + r(60)),
            1 + D * kappa * math.sin(phi - r(60)),
        ]
    )


def paper_lengths(c: np.ndarray) -> np.ndarray:
    """Eq. (4): per-section phi from the section's own group; g2 = f^-1(phi + 40 deg), g1 = +80."""
    r = math.radians
    (kp, pp, sp), (km, pm, sm), (kd, pd, sd) = c
    np_, nm, nd = NS
    p_in, p_mid = pp - r(80), pm - r(40)  # groups C (7-9) and B (4-6) sit 80 / 40 deg ccw of A
    g1 = f_inv(kp, p_in + r(80), sp, np_)
    g2_in = f_inv(kp, p_in + r(40), sp, np_)
    g2_mid = f_inv(km, p_mid + r(40), sm, nm)
    return np.concatenate(
        [
            g1 + g2_mid + f_inv(kd, pd, sd, nd),
            g2_in + f_inv(km, p_mid, sm, nm),
            f_inv(kp, p_in, sp, np_),
        ]
    )


def paper_forward(lengths: np.ndarray, n: int) -> tuple[float, float, float]:
    """Eq. (1) with + n h on s and the quadrant-safe atan2 (kappa from l_m / l_c as printed)."""
    l1, l2, l3 = lengths
    lm = math.sqrt(l1**2 + l2**2 + l3**2 - l1 * l2 - l2 * l3 - l1 * l3)
    lc = l1 + l2 + l3 - 3 * n * H
    phi = math.atan2(l3 + l2 - 2 * l1, math.sqrt(3) * (l2 - l3))
    return 2 * lm / (D * lc), phi, n * D * lc / lm * math.asin(lm / (3 * n * D)) + n * H


def test_config_has_the_paper_hole_layout() -> None:
    deg = np.degrees(MODEL.hole_angles)
    np.testing.assert_allclose(deg[:3], [90, 210, 330])
    np.testing.assert_allclose(deg[3:6], (deg[:3] + 40) % 360)
    np.testing.assert_allclose(deg[6:], (deg[:3] + 80) % 360)


@FAST
@given(working_configuration().filter(lambda c: bool(np.all(c[:, 0] > 1e-5))))
def test_general_formula_equals_the_papers_construction(c: np.ndarray) -> None:
    np.testing.assert_allclose(MODEL.tendon_lengths(c), paper_lengths(c), rtol=0, atol=1e-9)


@FAST
@given(working_configuration().filter(lambda c: bool(np.all(c[:, 0] > 1e-5))))
def test_corrected_eq1_agrees_with_the_forward_map(c: np.ndarray) -> None:
    back = MODEL.configuration(MODEL.tendon_lengths(c))
    kappa, phi, s = paper_forward(MODEL.tendon_lengths_by_section(c)[2, :3], NS[2])
    assert kappa == pytest.approx(back[2, 0], rel=1e-7)
    assert s == pytest.approx(back[2, 2], rel=1e-10)
    assert abs(math.remainder(phi - back[2, 1], 2 * math.pi)) < 1e-6


def test_printed_equations_fail_the_round_trip() -> None:
    """As printed, eq. (1) after eq. (2) does not return C; corrected, it does."""
    n, r = NS[2], math.radians
    kappa, phi, s = 0.015, r(150.0), 120.0
    k_ = 2 * n * math.sin(kappa * (s - n * H) / (2 * n))
    printed = (
        k_
        / kappa
        * np.array(
            [
                1 - D * kappa * math.sin(phi),
                1 + D * kappa * math.sin(phi + r(60)),
                1 - D * kappa * math.sin(phi - r(30)),
            ]
        )
    )
    l1, l2, l3 = printed
    lm = math.sqrt(l1**2 + l2**2 + l3**2 - l1 * l2 - l2 * l3 - l1 * l3)
    lc = l1 + l2 + l3 - 3 * n * H
    p_kappa = 2 * lm / (D * lc)
    p_phi = math.atan((l3 + l2 - 2 * l1) / (math.sqrt(3) * (l2 - l3)))
    assert abs(p_kappa - kappa) > 0.1 * kappa
    assert abs(math.remainder(p_phi - phi, 2 * math.pi)) > r(10)
    fixed = paper_forward(f_inv(kappa, phi, s, n), n)
    np.testing.assert_allclose(fixed, (kappa, phi, s), rtol=1e-12)
    # Even with correct lengths, the printed s lacks the n h of the disks and arctan the quadrant.
    assert fixed[2] - n * H == pytest.approx(s - n * H)
    assert abs(math.atan(math.tan(phi)) - phi) == pytest.approx(math.pi)


# ------------------------------------------------------------------------------ bad input


GOOD = np.array([[0.01, 0.0, 100.0], [0.01, 0.0, 90.0], [0.01, 0.0, 120.0]])


def bump(c: np.ndarray, row: int, col: int, delta: float) -> np.ndarray:
    out = c.copy()
    out[row, col] += delta
    return out


@pytest.mark.parametrize(
    ("mutate", "pattern"),
    [
        (lambda c: c[:2], r"shape \(2, 3\)"),
        (lambda c: c.ravel(), r"shape \(9,\)"),
        (lambda c: "abc", "not a numeric"),
        (
            lambda c: np.where(np.arange(9).reshape(3, 3) == 4, np.nan, c),
            r"C\[1\] middle phi = nan",
        ),
        (lambda c: np.where(np.arange(9).reshape(3, 3) == 8, np.inf, c), r"C\[2\] distal s = inf"),
        (lambda c: bump(c, 1, 2, -70.0), r"middle s = 20.0 mm.*s >= 24"),
        (lambda c: bump(c, 0, 0, 0.4), r"proximal kappa .* 1/d"),
        (lambda c: bump(bump(c, 2, 0, 0.3), 2, 2, 60.0), r"distal .* allowed <= pi"),
    ],
)
def test_bad_configuration_is_refused_by_every_method(mutate, pattern: str) -> None:
    bad = mutate(GOOD.copy())
    for method in (
        MODEL.tendon_lengths,
        MODEL.tendon_lengths_by_section,
        MODEL.jacobian,
        MODEL.tip_pose,
        MODEL.section_frames,
        MODEL.disk_frames,
        MODEL.backbone_points,
        MODEL.bend_angles,
    ):
        with pytest.raises(ValueError, match=pattern):
            method(bad)


def test_bad_lengths_and_hints_are_refused() -> None:
    lengths = MODEL.tendon_lengths(GOOD)
    with pytest.raises(ValueError, match=r"L has shape \(8,\)"):
        MODEL.configuration(lengths[:8])
    with pytest.raises(ValueError, match=r"L\[3\] = nan"):
        MODEL.configuration(np.where(np.arange(9) == 3, np.nan, lengths))
    with pytest.raises(ValueError, match=r"phi_hint has shape \(2,\)"):
        MODEL.configuration(lengths, phi_hint=[0.0, 0.0])
    with pytest.raises(ValueError, match="per_section"):
        MODEL.backbone_points(GOOD, per_section=1)


@pytest.mark.parametrize(
    ("tendons", "delta", "section", "pattern"),
    [
        ([6, 7, 8], -100.0, 0, "proximal section: tendons 7-9 .* mean free length"),
        ([3], -70.0, 1, "middle section: tendons 4-6 .* kappa d"),
        ([0], -90.0, 2, "distal section: tendons 1-3 .* kappa d"),
    ],
)
def test_infeasible_lengths_name_the_section(
    tendons: list[int], delta: float, section: int, pattern: str
) -> None:
    lengths = MODEL.tendon_lengths(GOOD)
    lengths[tendons] += delta
    with pytest.raises(InfeasibleLengthsError, match=pattern) as info:
        MODEL.configuration(lengths)
    assert info.value.section == section


@pytest.mark.parametrize("sin_u", [1.1, 1.0 + 1e-9])
def test_segment_bend_beyond_pi_is_infeasible(sin_u: float) -> None:
    # kappa d < 1 but sin(kappa a / 2) > 1: one segment would have to turn more than pi.
    g = MODEL.sections[2]
    lengths = MODEL.tendon_lengths(GOOD)
    t = MODEL.hole_angles[:3]
    p, q = 500.0, 2 * sin_u * g.n * g.d  # free length and bending vector |Q| = 2 n d sin(u)
    own = g.disk_length + p - q * np.cos(t - 0.3)
    lengths[:3] = MODEL.tendon_lengths_by_section(GOOD)[:2, :3].sum(axis=0) + own
    with pytest.raises(InfeasibleLengthsError, match=r"distal .* allowed <= 1"):
        MODEL.configuration(lengths)


def test_q_series_and_closed_form_agree_with_a_long_series() -> None:
    def long_series(u: float) -> float:  # sum_k (-1)^k 2k u^(2k-1) / (2k+1)!, 15 terms
        return sum(
            (-1) ** k * 2 * k * u ** (2 * k - 1) / math.factorial(2 * k + 1) for k in range(1, 16)
        )

    for u in np.concatenate([np.linspace(-1.5, 1.5, 301), [1e-300, 1e-8, 0.0999999, 0.1000001]]):
        assert kin._q(float(u)) == pytest.approx(long_series(float(u)), rel=1e-13, abs=1e-300)


def test_phi_is_wrapped_to_the_half_open_interval() -> None:
    straight = np.array([[0.0, 0.0, 100.0], [0.0, 0.0, 90.0], [0.0, 0.0, 120.0]])
    hints = [-math.pi, 3 * math.pi, -5 * math.pi]
    back = MODEL.configuration(MODEL.tendon_lengths(straight), phi_hint=hints)
    assert list(back[:, 1]) == [math.pi, math.pi, math.pi]


def test_lengths_by_section_sum_to_the_total() -> None:
    parts = MODEL.tendon_lengths_by_section(GOOD)
    np.testing.assert_allclose(parts.sum(axis=0), MODEL.tendon_lengths(GOOD), rtol=1e-15)
    for k in range(3):
        assert not parts[k, TENDONS_THROUGH[k] :].any()
