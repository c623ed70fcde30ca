"""Scene geometry: frames, ray ground truth, clearance against hand-computed geometry, errors."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.devices.sim.scene import DEFECT_KINDS, Scene, SceneError
from ppcm_gui.engine.clearance import blade_pairs, surface_distances

COMPRESSOR = Scene.load("compressor")
TURBINE = Scene.load("turbine")

# One flat blade (stagger 0: the plate is the plane z_E = 0 around the top), a big casing, no
# hub, port on the far side: distances are hand-computable.
PLATE = {
    "name": "plate",
    "engine": {
        "casing_radius_mm": 200.0,
        "hub_radius_mm": 0.0,
        "hub_start_mm": 0.0,
        "hub_end_mm": 0.0,
    },
    "port": {"axial_mm": 0.0, "angle_deg": 180.0, "tilt_deg": 0.0, "diameter_mm": 10.0},
    "stage": [
        {
            "name": "P",
            "kind": "rotor",
            "axial_mm": 0.0,
            "blade_count": 1,
            "hub_radius_mm": 40.0,
            "tip_radius_mm": 60.0,
            "chord_mm": 20.0,
            "stagger_deg": 0.0,
            "thickness_mm": 1.0,
        }
    ],
}


def _engine_points(scene: Scene, pts_e) -> np.ndarray:
    return scene.to_base(np.atleast_2d(np.asarray(pts_e, dtype=float)))


def test_builtin_scenes_load_with_all_blades_and_defects():
    for scene, rows in ((COMPRESSOR, 4), (TURBINE, 4)):
        assert len(scene.stages) == rows
        assert len(scene.blades) == sum(s.blade_count for s in scene.stages)
        assert len(scene.defects) >= 10
        assert {d.kind for d in scene.defects} <= set(DEFECT_KINDS)


def test_base_frame_is_the_port_frame():
    for scene in (COMPRESSOR, TURBINE):
        port = scene.port
        psi, tau = math.radians(port.angle_deg), math.radians(port.tilt_deg)
        lam = math.radians(port.lean_deg)
        e_r = np.array([0.0, math.cos(psi), math.sin(psi)])
        e_t = np.array([0.0, -math.sin(psi), math.cos(psi)])
        on_casing = port.axial_mm * np.array([1.0, 0, 0]) + scene.casing_radius_mm * e_r
        tilted = -math.cos(tau) * e_r + np.array([math.sin(tau), 0, 0])
        inward = math.cos(lam) * tilted + math.sin(lam) * e_t  # leaned toward +e_theta
        origin_e = on_casing - port.standoff_mm * inward  # the base sits outside, on the port axis
        np.testing.assert_allclose(scene.to_engine(np.zeros(3)), origin_e, atol=1e-12)
        np.testing.assert_allclose(
            scene.to_engine(np.array([0, 0, port.standoff_mm])), on_casing, atol=1e-9
        )
        z_e = scene.to_engine(np.array([0, 0, 1.0])) - origin_e
        np.testing.assert_allclose(z_e, inward, atol=1e-12)
        x_e = scene.to_engine(np.array([1.0, 0, 0])) - origin_e
        assert x_e[0] > 0  # x points aft
        # Right-handed, orthonormal, and to_base inverts to_engine.
        r = scene.T_engine_base[:3, :3]
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)
        p = np.array([[1.0, -2.0, 3.0]])
        np.testing.assert_allclose(scene.to_base(scene.to_engine(p)), p, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    which=st.sampled_from(["compressor", "turbine"]),
    frac=st.tuples(st.floats(0.0, 1.0), st.floats(0.15, 0.85), st.floats(0.15, 0.85)),
    dist=st.floats(0.5, 2.0),
    tilt=st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3)),
)
def test_ray_aimed_at_a_known_blade_point_hits_it(which, frac, dist, tilt):
    scene = COMPRESSOR if which == "compressor" else TURBINE
    stage = min(int(frac[0] * len(scene.stages)), len(scene.stages) - 1)
    blade = int(frac[0] * 997) % scene.stages[stage].blade_count
    target = scene.blade_point(stage, blade, frac[1], frac[2])
    k = scene.blade_id(stage, blade)
    b = scene.blades
    n = scene.T_base_engine[:3, :3] @ b.normal[k]
    u = scene.T_base_engine[:3, :3] @ b.span_dir[k]
    v = scene.T_base_engine[:3, :3] @ b.chord_dir[k]
    eye = target + dist * (n + tilt[0] * u + tilt[1] * v)
    hit = scene.blade_at_ray(eye, target - eye)
    assert hit is not None
    assert (hit.stage, hit.blade) == (stage, blade)
    np.testing.assert_allclose(hit.point, target, atol=1e-9)
    assert hit.distance == pytest.approx(np.linalg.norm(target - eye))
    span, chord = scene.blade_coords(stage, blade, hit.point)
    assert span == pytest.approx(frac[1]) and chord == pytest.approx(frac[2])


def test_ray_into_the_hub_or_away_from_blades_is_none():
    # Straight down the compressor port: the gap between R1 and S1, onto the hub.
    assert COMPRESSOR.blade_at_ray(np.zeros(3), np.array([0, 0, 1.0])) is None
    # Back out through the port hole: nothing.
    assert COMPRESSOR.blade_at_ray(np.array([0, 0, 5.0]), np.array([0, 0, -1.0])) is None
    with pytest.raises(ValueError, match="direction"):
        COMPRESSOR.blade_at_ray(np.zeros(3), np.zeros(3))


def test_clearance_to_a_flat_blade_is_the_plate_distance():
    scene = Scene.from_dict(PLATE)
    # Plate: z_E = 0, x_E in [-10, 10], y_E in [40, 60], half thickness 0.5.
    for p_e, expected in (
        ([0.0, 50.0, 7.0], 7.0 - 0.5),  # face
        ([0.0, 50.0, -3.0], 3.0 - 0.5),
        ([13.0, 50.0, 4.0], 5.0 - 0.5),  # beside the trailing edge: 3-4-5 triangle
        ([0.0, 64.0, 3.0], 5.0 - 0.5),  # beyond the tip
        ([0.0, 50.0, 0.2], 0.2 - 0.5),  # inside the plate: negative
    ):
        got = scene.clearance(_engine_points(scene, p_e), 0.0)
        assert got == pytest.approx(expected, abs=1e-9)
        assert scene.clearance(_engine_points(scene, p_e), 4.0) == pytest.approx(expected - 4.0)


def test_clearance_to_casing_and_hub():
    # Compressor: casing 55, hub 36 over [-60, 60]. At angle 90 deg, far from the port and
    # between the blade rows (x = 0, R1 ends at -7.2 and S1 starts at 7.4).
    scene = COMPRESSOR
    pts = _engine_points(scene, [[0.0, 0.0, 52.0]])
    assert scene.clearance(pts, 0.0) == pytest.approx(3.0)
    pts = _engine_points(scene, [[0.0, 0.0, -38.5]])
    assert scene.clearance(pts, 1.0) == pytest.approx(1.5)
    # Several points: the minimum counts.
    pts = _engine_points(scene, [[0.0, 0.0, 52.0], [0.0, 0.0, 54.0], [0.0, 0.0, 45.0]])
    assert scene.clearance(pts, 0.0) == pytest.approx(1.0)
    # Beyond the end of the hub the nearest hub point is its end rim.
    pts = _engine_points(scene, [[63.0, 0.0, 40.0]])
    assert scene.clearance(pts, 0.0) == pytest.approx(5.0)


def test_port_bore_and_rim():
    scene = COMPRESSOR  # port diameter 10; the casing surface at z = standoff in the base frame
    c = np.array([0.0, 0.0, scene.port.standoff_mm])
    assert scene.clearance(c[None], 0.0) == pytest.approx(5.0)
    assert scene.clearance((c + np.array([0.0, 3.0, -2.0]))[None], 0.0) == pytest.approx(
        2.0
    )  # in bore
    # Just under the hole, 3 mm inside, on axis: distance to the rim is hypot(3, 5).
    assert scene.clearance((c + np.array([0.0, 0.0, 3.0]))[None], 0.0) == pytest.approx(
        math.hypot(3, 5)
    )
    # Straight manipulator of 4 mm radius through the 10 mm port: 1 mm to spare at the port.
    assert scene.clearance(c[None], 4.0) == pytest.approx(1.0)


@pytest.mark.parametrize("scene", [COMPRESSOR, TURBINE], ids=["compressor", "turbine"])
def test_the_straight_shortest_robot_fits_through_the_port(scene):
    """The start pose (all sections straight at s_min, 160 mm) must not be inside the engine's
    metal: the standoff puts the base outside the casing, the tip just inside."""
    from ppcm_gui.control.kinematics import ManipulatorModel

    model = ManipulatorModel()
    straight = np.column_stack([np.zeros(3), np.zeros(3), model.s_min])
    points = model.backbone_points(straight, per_section=40).reshape(-1, 3)
    assert scene.clearance(points, 4.0) > 0.0
    tip = model.tip_pose(straight)[:3, 3]
    assert tip[2] > scene.port.standoff_mm  # the camera is inside the engine


@settings(max_examples=80, deadline=None)
@given(
    p=st.tuples(st.floats(-16, 16), st.floats(30, 70), st.floats(-8, 8)),
)
def test_plate_distance_matches_a_dense_sampling(p):
    """Independent formulation: min over a dense grid of plate points (an upper bound within
    the grid's half-diagonal of the exact distance)."""
    scene = Scene.from_dict(PLATE)
    xs = np.linspace(-10, 10, 201)
    ys = np.linspace(40, 60, 201)
    gx, gy = np.meshgrid(xs, ys)
    d_grid = np.sqrt((gx - p[0]) ** 2 + (gy - p[1]) ** 2 + p[2] ** 2).min() - 0.5
    got = scene.clearance(_engine_points(scene, p), 0.0)
    rho = math.hypot(p[1], p[2])
    expected = min(d_grid, 200.0 - rho)
    assert got <= expected + 1e-9
    assert got >= expected - 0.0708  # half the grid diagonal (0.1 mm spacing)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), which=st.sampled_from(["compressor", "turbine"]))
def test_bounding_tests_do_not_change_the_answer(seed, which):
    """The axial/radial pruning must be exact: compare with every blade for every point."""
    scene = COMPRESSOR if which == "compressor" else TURBINE
    rng = np.random.default_rng(seed)
    n = 40
    x = rng.uniform(-150, 60, n)
    rho = rng.uniform(scene.hub_radius_mm - 5, scene.casing_radius_mm + 2, n)
    ang = rng.uniform(-math.pi, math.pi, n)
    pe = np.stack([x, rho * np.cos(ang), rho * np.sin(ang)], axis=1)
    pts = scene.to_base(pe)
    d_cas, d_hub, rh = surface_distances(scene, pe)
    _, _, d_all, _ = blade_pairs(scene, pe, rh, math.inf)
    brute = min(d_cas.min(), d_hub.min(), d_all.min())
    assert scene.clearance(pts, 4.0) == pytest.approx(brute - 4.0, abs=1e-12)


def test_contacts_name_the_objects_and_agree_with_clearance():
    scene = Scene.from_dict(PLATE)
    pts = _engine_points(scene, [[0.0, 50.0, 2.0], [0.0, 50.0, 30.0], [0.0, 198.5, 0.5]])
    contacts = scene.contacts(pts, 4.0)
    kinds = {(c.point_index, c.kind) for c in contacts}
    assert kinds == {(0, "blade"), (2, "casing")}
    blade = next(c for c in contacts if c.kind == "blade")
    assert (blade.stage, blade.blade) == (0, 0)
    assert blade.gap_mm == pytest.approx(2.0 - 0.5 - 4.0)
    np.testing.assert_allclose(scene.to_engine(blade.surface_point), [0.0, 50.0, 0.0], atol=1e-9)
    assert min(c.gap_mm for c in contacts) == pytest.approx(scene.clearance(pts, 4.0))
    assert contacts == sorted(contacts, key=lambda c: c.gap_mm)
    assert scene.contacts(_engine_points(scene, [[0.0, 50.0, 30.0]]), 4.0) == []


def test_defects_are_seeded_and_sit_on_their_blades():
    again = Scene.load("compressor")
    assert [(d.kind, d.stage, d.blade, d.span) for d in again.defects] == [
        (d.kind, d.stage, d.blade, d.span) for d in COMPRESSOR.defects
    ]
    for scene in (COMPRESSOR, TURBINE):
        for d in scene.defects:
            span, chord = scene.blade_coords(d.stage, d.blade, d.position)
            assert span == pytest.approx(d.span) and chord == pytest.approx(d.chord)
            assert 0 < d.size_mm < scene.stages[d.stage].chord_mm
            if d.kind == "nick":
                assert d.chord == 0.0  # leading edge
    data = copy.deepcopy(PLATE)
    data["surface"] = {"seed": 1, "defect_count": 8}
    a = Scene.from_dict(data).defects
    data["surface"]["seed"] = 2
    b = Scene.from_dict(data).defects
    assert [(d.kind, d.span) for d in a] != [(d.kind, d.span) for d in b]


def test_explicit_defect_from_the_file():
    nick = COMPRESSOR.defects[0]
    assert (nick.kind, nick.stage, nick.blade, nick.span, nick.chord) == ("nick", 1, 0, 0.7, 0.0)


@pytest.mark.parametrize(
    ("path", "value", "needle"),
    [
        (("stage", 0, "kind"), "fan", "stage[0].kind = 'fan'"),
        (("stage", 0, "blade_count"), 0, "stage[0].blade_count = 0: out of range"),
        (("stage", 0, "blade_count"), 2.5, "stage[0].blade_count = 2.5: expected an integer"),
        (("stage", 0, "tip_radius_mm"), 199.9, "stage[0].tip_radius_mm = 199.9"),
        (("stage", 0, "stagger_deg"), 95.0, "stage[0].stagger_deg = 95.0: out of range"),
        (("engine", "casing_radius_mm"), "big", "engine.casing_radius_mm = 'big'"),
        (("port", "tilt_deg"), 80.0, "port.tilt_deg = 80.0: out of range, allowed [-75.0, 75.0]"),
        (("port", "colour"), "red", "port.colour: unknown key"),
        (("stage", 0, "chord"), 3.0, "stage[0].chord: unknown key"),
    ],
)
def test_bad_values_name_key_value_and_range(path, value, needle):
    data = copy.deepcopy(PLATE)
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    with pytest.raises(SceneError) as err:
        Scene.from_dict(data)
    assert needle in str(err.value)


def test_missing_key_and_bad_files(tmp_path):
    data = copy.deepcopy(PLATE)
    del data["stage"][0]["chord_mm"]
    with pytest.raises(SceneError, match=r"stage\[0\]\.chord_mm: missing key"):
        Scene.from_dict(data)
    bad = tmp_path / "bad.toml"
    bad.write_text("[engine\n")
    with pytest.raises(SceneError, match="not valid TOML"):
        Scene.load(bad)
    wrong = tmp_path / "wrong.toml"
    wrong.write_text('[[stage]]\nkind = "rotor"\n')
    with pytest.raises(SceneError, match=r"wrong\.toml: engine: missing"):
        Scene.load(wrong)
    with pytest.raises(SceneError, match="no such built-in scene"):
        Scene.load("nacelle")
    data = copy.deepcopy(PLATE)
    data["defect"] = [
        {"kind": "nick", "stage": 0, "blade": 3, "span": 0.5, "chord": 0.0, "size_mm": 1.0}
    ]
    with pytest.raises(SceneError, match=r"defect\[0\]\.blade = 3: out of range, allowed \[0, 0\]"):
        Scene.from_dict(data)


def test_bad_query_arguments():
    with pytest.raises(ValueError, match=r"points: expected an \(N, 3\) array"):
        COMPRESSOR.clearance(np.zeros(3), 4.0)
    with pytest.raises(ValueError, match="radius_mm = -1"):
        COMPRESSOR.clearance(np.zeros((2, 3)), -1.0)
    with pytest.raises(ValueError, match="blade = 99"):
        COMPRESSOR.blade_point(0, 99, 0.5, 0.5)
