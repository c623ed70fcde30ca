"""Simulated endoscope: determinism, lens model, focus, ground truth under the pixels, thread."""

from __future__ import annotations

import functools
import math
import time

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.devices.sim.endoscope import EndoscopeRenderer, SimulatedCamera, look_at
from ppcm_gui.devices.sim.scene import Scene

COMPRESSOR = Scene.load("compressor")
TURBINE = Scene.load("turbine")


@functools.cache
def _renderer(which: str) -> EndoscopeRenderer:
    """Full-size renderers are built once (texture atlas: ~1 s) and shared by the tests."""
    return EndoscopeRenderer(COMPRESSOR if which == "compressor" else TURBINE)


# A single compressor-sized blade in a huge, hub-less engine: nothing but the blade (and the
# black far casing) in view, at any distance. Plate: z_E = 0, x in [-6, 6], y in [40, 60].
LONE_BLADE = Scene.from_dict(
    {
        "name": "lone blade",
        "engine": {
            "casing_radius_mm": 900.0,
            "hub_radius_mm": 0.0,
            "hub_start_mm": 0.0,
            "hub_end_mm": 0.0,
        },
        "port": {"axial_mm": 0.0, "angle_deg": 180.0, "tilt_deg": 0.0, "diameter_mm": 10.0},
        "surface": {"seed": 3},
        "stage": [
            {
                "kind": "rotor",
                "axial_mm": 0.0,
                "blade_count": 1,
                "hub_radius_mm": 40.0,
                "tip_radius_mm": 60.0,
                "chord_mm": 12.0,
                "stagger_deg": 0.0,
                "thickness_mm": 0.8,
            }
        ],
    }
)


def _view_of_lone_blade(dist: float, radius: float = 50.0) -> np.ndarray:
    """Looking along the plate normal at mid-chord; radius 60 is the tip edge."""
    s = LONE_BLADE
    target = s.to_base(np.array([0.0, radius, 0.0]))
    eye = s.to_base(np.array([0.0, radius, dist]))
    return look_at(eye, target, up=s.to_base(np.array([0.0, 1e3, 0.0])) - s.to_base(np.zeros(3)))


def _focus(img: np.ndarray, half: int = 12) -> float:
    """Brightness-normalised variance of the Laplacian in the image centre, measured at half
    the output resolution (the scale the renderer shades at)."""
    g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float64)
    g = cv2.resize(g, (g.shape[1] // 2, g.shape[0] // 2), interpolation=cv2.INTER_AREA)
    h, w = g.shape
    c = g[h // 2 - half : h // 2 + half, w // 2 - half : w // 2 + half]
    lap = cv2.Laplacian(c, cv2.CV_64F)
    return float(lap.var() / max(c.mean(), 1.0) ** 2)


def _aim(scene: Scene, stage: int, blade: int, span: float, chord: float, dist: float):
    target = scene.blade_point(stage, blade, span, chord)
    n = scene.T_base_engine[:3, :3] @ scene.blades.normal[scene.blade_id(stage, blade)]
    return look_at(target + dist * n, target), target


def test_frame_shape_and_determinism():
    r = _renderer("compressor")
    pose, _ = _aim(COMPRESSOR, 1, 0, 0.6, 0.3, 8.0)
    a = r.render(pose, index=5)
    assert a.shape == (720, 1280, 3) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, r.render(pose, index=5))
    np.testing.assert_array_equal(a, r.render(pose, t=5 / 30))  # index from t at 30 fps
    other = r.render(pose, index=6)
    diff = np.abs(a.astype(int) - other.astype(int))
    assert diff.max() > 0 and diff.mean() < 4  # only the sensor noise differs
    lone = _view_of_lone_blade(30.0)
    seeded = EndoscopeRenderer(LONE_BLADE, seed=1, width=320, height=180).render(lone)
    b0 = EndoscopeRenderer(LONE_BLADE, seed=0, width=320, height=180).render(lone)
    assert np.abs(seeded.astype(int) - b0.astype(int)).mean() > 0.5


@pytest.mark.parametrize("noise", [0.0, 2.0])
def test_blade_in_focus_at_30_mm_blurred_at_200_mm(noise):
    """The centre window holds the blade's tip edge against the dark engine (the feature a
    focus measure locks on), seen from 30 and 200 mm along the plate normal."""
    lens = EndoscopeRenderer(LONE_BLADE, noise_sigma=noise)
    near = _focus(lens.render(_view_of_lone_blade(30.0, 60.0)))
    far = _focus(lens.render(_view_of_lone_blade(200.0, 60.0)))
    # Control: the same far view through a lens whose depth of field reaches 1 m is sharp,
    # so the difference is the depth of field, not the distance or the texture scale.
    deep = EndoscopeRenderer(LONE_BLADE, noise_sigma=noise, focus_range_mm=(10.0, 1000.0))
    far_deep = _focus(deep.render(_view_of_lone_blade(200.0, 60.0)))
    assert near > 4 * far
    assert far_deep > 4 * far
    # Too close (inside the 10 mm near limit) is blurred as well.
    assert _focus(lens.render(_view_of_lone_blade(4.0, 60.0))) < near / 4


def test_led_lighting_makes_near_blades_bright_and_the_background_dark():
    r = EndoscopeRenderer(LONE_BLADE, noise_sigma=0.0)
    img = r.render(_view_of_lone_blade(60.0)).astype(float)
    h, w = img.shape[:2]
    centre = img[h // 2 - 10 : h // 2 + 10, w // 2 - 10 : w // 2 + 10].mean()
    corner = img[:40, :40].mean()  # beside the blade: the casing 900 mm away
    assert centre > 60 and corner < 10


def test_lens_is_the_opencv_fisheye_model_with_the_diagonal_fov():
    """The renderer's projection is cv2.fisheye's (an independent implementation) with the
    truth it reports; a ray 60 deg off axis toward a corner lands one half-diagonal out."""
    r = _renderer("compressor")
    truth = r.intrinsics()
    assert truth.size == (1280, 720) and np.any(truth.D != 0)  # a real distortion to recover
    rng = np.random.default_rng(1)
    pts = rng.uniform([-1, -0.6, 0.3], [1, 0.6, 2.0], size=(200, 3))
    want, _ = cv2.fisheye.projectPoints(
        pts[:, None, :], np.zeros(3), np.zeros(3), truth.K, truth.D.reshape(4, 1)
    )
    np.testing.assert_allclose(r.project(pts), want[:, 0], atol=1e-6)
    phi = math.atan2(720, 1280)
    th = math.radians(60.0)
    ray = np.array([[math.sin(th) * math.cos(phi), math.sin(th) * math.sin(phi), math.cos(th)]])
    half = 0.5 * math.hypot(1280, 720)
    pp = truth.K[:2, 2]
    np.testing.assert_allclose(
        r.project(ray)[0], pp + half * np.array([math.cos(phi), math.sin(phi)])
    )
    # +y (camera down) is down in the image; the optical axis is the principal point.
    assert r.project(np.array([[0.0, 0.3, 1.0]]))[0, 1] > pp[1]
    np.testing.assert_allclose(r.project(np.array([[0.0, 0.0, 5.0]]))[0], pp)
    # The internal rays are the same lens on the internal grid: pixel centres project back.
    w, h = r.internal_size
    for ix, iy in ((0, 0), (w - 1, h // 3), (w // 2, h - 1)):
        u, v = r.project(r.internal_ray(ix, iy)[None])[0]
        np.testing.assert_allclose(
            [u, v], [(ix + 0.5) * 1280 / w - 0.5, (iy + 0.5) * 720 / h - 0.5], atol=1e-3
        )  # the rays are stored as float32


def test_camera_mount_moves_the_view_by_the_tip_to_camera_transform():
    """With a mount, rendering tip pose P equals rendering camera pose P @ mount without one."""
    mount = np.eye(4)
    c, s = math.cos(0.05), math.sin(0.05)
    mount[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    mount[:3, 3] = [0.6, -0.3, 1.5]
    a = EndoscopeRenderer(LONE_BLADE, width=320, height=180, camera_mount=mount)
    b = EndoscopeRenderer(LONE_BLADE, width=320, height=180)
    np.testing.assert_array_equal(a.intrinsics().T_tip_camera, mount)
    pose = _view_of_lone_blade(30.0)
    np.testing.assert_array_equal(a.render(pose, index=1), b.render(pose @ mount, index=1))
    assert np.abs(a.render(pose, index=1).astype(int) - b.render(pose, index=1)).mean() > 1


@settings(max_examples=25, deadline=None)
@given(
    which=st.sampled_from(["compressor", "turbine"]),
    u=st.floats(0.0, 1.0),
    span=st.floats(0.2, 0.8),
    chord=st.floats(0.2, 0.8),
    dist=st.floats(1.0, 3.0),
)
def test_image_centre_shows_the_blade_the_scene_names(which, u, span, chord, dist):
    scene = COMPRESSOR if which == "compressor" else TURBINE
    r = _renderer(which)
    stage = min(int(u * len(scene.stages)), len(scene.stages) - 1)
    blade = int(u * 991) % scene.stages[stage].blade_count
    pose, _ = _aim(scene, stage, blade, span, chord, dist)
    labels = r.labels(pose)
    w, h = r.internal_size
    iy, ix = h // 2, w // 2
    ray = pose[:3, :3] @ r.internal_ray(ix, iy)
    hit = scene.blade_at_ray(pose[:3, 3], ray)
    assert hit is not None and (hit.stage, hit.blade) == (stage, blade)
    assert labels[iy, ix] == scene.blade_id(stage, blade)


@pytest.mark.parametrize("which", ["compressor", "turbine"])
def test_pixel_labels_agree_with_ray_ground_truth_over_the_image(which):
    """Across random poses inside the engine and a grid of pixels, the rasterised label of a
    pixel is the blade the scene's exact ray query finds (edges may differ by a pixel)."""
    scene = COMPRESSOR if which == "compressor" else TURBINE
    r = _renderer(which)
    rng = np.random.default_rng(4)
    w, h = r.internal_size
    agree = total = blades = 0
    for _ in range(6):
        x = rng.uniform(*(-30, 30) if which == "compressor" else (-70, -10))
        rho = rng.uniform(scene.hub_radius_mm + 4, scene.casing_radius_mm - 3)
        ang = rng.uniform(-0.3, 0.3)
        eye = scene.to_base(np.array([x, rho * math.cos(ang), rho * math.sin(ang)]))
        target = scene.to_base(np.array([rng.uniform(-60, 40), 0.0, 0.0]))
        pose = look_at(eye, target)
        labels = r.labels(pose)
        for iy in range(10, h, 37):
            for ix in range(10, w, 53):
                hit = scene.blade_at_ray(pose[:3, 3], pose[:3, :3] @ r.internal_ray(ix, iy))
                want = -1 if hit is None else scene.blade_id(hit.stage, hit.blade)
                agree += int(labels[iy, ix] == want)
                blades += int(want >= 0)
                total += 1
    assert blades > 0.15 * total  # the poses do look at blades
    assert agree / total >= 0.97, f"{agree}/{total}"


def test_known_defect_is_dark_in_the_picture():
    """The nick on R1 blade 0 (leading edge, 70 % span), seen from the gap upstream of R1,
    is a dark notch where the scene says it is, on the blade the labels name."""
    scene = COMPRESSOR
    r = _renderer("compressor")
    nick = scene.defects[0]
    assert nick.kind == "nick"
    nick_e = scene.to_engine(nick.position)
    eye = scene.to_base(nick_e - [14.0, 0.0, 0.0])  # 14 mm upstream: in focus
    pose = look_at(eye, scene.blade_point(nick.stage, nick.blade, nick.span, 0.2))
    img = cv2.cvtColor(r.render(pose), cv2.COLOR_BGR2GRAY).astype(float)
    labels = r.labels(pose)

    def pixel(p_base):
        u, v = r.project((pose[:3, :3].T @ (p_base - pose[:3, 3]))[None])[0]
        return round(u), round(v)

    ui, vi = pixel(scene.blade_point(nick.stage, nick.blade, nick.span, 0.02))
    su, sv = pixel(scene.blade_point(nick.stage, nick.blade, nick.span, 0.25))
    k = scene.blade_id(nick.stage, nick.blade)
    assert labels[vi // 2, ui // 2] == k and labels[sv // 2, su // 2] == k
    notch = img[vi - 2 : vi + 3, ui - 2 : ui + 3].mean()
    surface = img[sv - 2 : sv + 3, su - 2 : su + 3].mean()
    assert notch < 0.3 * surface
    # Elsewhere on the same leading edge (30 % span, no defect) the edge is not dark.
    cu, cv = pixel(scene.blade_point(nick.stage, nick.blade, 0.3, 0.02))
    if labels[cv // 2, cu // 2] == k:
        assert img[cv - 2 : cv + 3, cu - 2 : cu + 3].mean() > 2 * notch


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="tip_pose"):
        _renderer("compressor").render(np.eye(3))
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(ValueError, match="not a proper rotation"):
        _renderer("compressor").render(bad)
    with pytest.raises(ValueError, match="fov_deg = 5"):
        EndoscopeRenderer(LONE_BLADE, fov_deg=5)
    with pytest.raises(ValueError, match="focus_range_mm"):
        EndoscopeRenderer(LONE_BLADE, focus_range_mm=(50.0, 20.0))


def _wait(pred, timeout: float = 5.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return False


def test_camera_thread_publishes_frames_and_stops_cleanly():
    r = EndoscopeRenderer(LONE_BLADE, width=160, height=90)
    pose = _view_of_lone_blade(40.0)
    cam = SimulatedCamera(r, lambda: pose, fps=30.0)
    assert cam.latest() is None
    cam.start()
    cam.start()  # idempotent
    try:
        assert _wait(lambda: cam.latest() is not None and cam.latest()[2] >= 2)
        frame, t, index = cam.latest()
        assert frame.shape == (90, 160, 3) and not frame.flags.writeable
        assert t <= time.perf_counter()
        assert _wait(lambda: cam.latest()[2] > index)
        assert cam.latest()[1] > t
        np.testing.assert_array_equal(cam.latest()[0].shape, frame.shape)
        assert cam.error is None
    finally:
        cam.stop()
    assert not cam.running
    n = cam.frames_rendered
    time.sleep(0.1)
    assert cam.frames_rendered == n
    cam.stop()  # idempotent
    cam.start()
    assert _wait(lambda: cam.frames_rendered > n)
    cam.stop()


def test_camera_without_pose_or_with_a_failing_provider_keeps_running():
    r = EndoscopeRenderer(LONE_BLADE, width=160, height=90)
    cam = SimulatedCamera(r, lambda: None)
    cam.start()
    time.sleep(0.15)
    assert cam.latest() is None and cam.running
    cam.stop()

    def broken():
        raise RuntimeError("pose source down")

    cam = SimulatedCamera(r, broken)
    cam.start()
    try:
        assert _wait(lambda: cam.error is not None)
        assert "pose source down" in str(cam.error) and cam.running
    finally:
        cam.stop()
    with pytest.raises(ValueError, match="fps = 0"):
        SimulatedCamera(r, broken, fps=0)


def test_per_pose_caches_give_the_uncached_frames():
    """Still probe (frame cache), turning rotor (hub/casing cache), new pose: every frame equals
    the one a renderer without caches makes."""
    from ppcm_gui.devices.sim.turning import SpoolRotation

    scene = Scene.load("compressor")
    cached = EndoscopeRenderer(scene, width=320, height=180)
    cold = EndoscopeRenderer(scene, width=320, height=180, cache=False)
    spool = SpoolRotation(scene)
    pose, _ = _aim(scene, 1, 0, 0.6, 0.3, 12.0)
    other, _ = _aim(scene, 1, 3, 0.5, 0.5, 20.0)
    for k, (p, angle) in enumerate([(pose, 0.0), (pose, 0.0), (pose, 3.0), (other, 3.0)]):
        spool.set_position(angle)
        np.testing.assert_array_equal(cached.render(p, index=k), cold.render(p, index=k))
        np.testing.assert_array_equal(cached.labels(p), cold.labels(p))
    a = cached.render(pose, index=9)
    a[:] = 0  # a caller writing into its frame must not change the cached one
    assert cached.render(pose, index=9).any()
