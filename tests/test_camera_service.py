"""The console's camera and capture services, without Qt; and the one-scene naming rule."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from test_inspection import IMAGE, aimed_pose, make_snapshot, new_session

from ppcm_gui.console.camera_service import (
    CameraService,
    camera_choices,
    camera_problem,
    menu_key,
    open_source,
    scene_of,
)
from ppcm_gui.console.capture_service import CaptureContext, CaptureService
from ppcm_gui.devices.camera import CameraError
from ppcm_gui.devices.camera_pattern import TestPatternSource
from ppcm_gui.devices.sim.scene import Scene
from ppcm_gui.devices.sim.turning import SpoolRotation
from ppcm_gui.inspection import locate_in_scene, read_sidecar

WAIT_S = 60.0  # conditions, not durations: generous for a loaded host


def wait_for(cond, timeout: float = WAIT_S) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met")
        time.sleep(0.005)


class PoseRecorder:
    """A source that records the tip pose of every read and returns a tiny frame."""

    description = "pose recorder"
    nominal_fps = 100.0

    def __init__(self) -> None:
        self.poses: list = []
        self.opened = self.closed = 0
        self.lock = threading.Lock()

    def open(self) -> None:
        self.opened += 1

    def read(self, tip_pose):
        with self.lock:
            self.poses.append(tip_pose)
        time.sleep(0.002)
        return np.zeros((4, 4, 3), np.uint8)

    def close(self) -> None:
        self.closed += 1


class Broken(PoseRecorder):
    def open(self) -> None:
        raise CameraError("camera 'x': device busy")


@pytest.fixture
def service():
    svc = CameraService()
    yield svc
    svc.stop()


def test_the_camera_thread_takes_the_tip_pose_from_the_newest_snapshot():
    pose = np.eye(4)
    pose[:3, 3] = [1.0, 2.0, 3.0]
    snapshots = {"latest": None}
    svc = CameraService(lambda: snapshots["latest"])
    src = PoseRecorder()
    try:
        svc.use(src, "rec")
        wait_for(lambda: len(src.poses) > 2)
        assert all(p is None for p in src.poses)  # no snapshot yet: no pose
        snapshots["latest"] = make_snapshot(pose=pose)
        wait_for(lambda: src.poses[-1] is not None)
        assert np.array_equal(src.poses[-1], pose)
        wait_for(lambda: svc.latest() is not None)
        view = svc.view()
        assert view.description == "pose recorder" and view.frame is not None
        assert svc.running and svc.spec == "rec"
    finally:
        svc.stop()
    assert src.closed == 1 and not svc.running and svc.view().description == "no camera"


def test_switching_stops_the_old_camera_and_a_failed_open_keeps_it(service):
    first, second = PoseRecorder(), PoseRecorder()
    service.use(first, "one")
    service.use(second, "two")
    assert first.closed == 1 and second.closed == 0 and service.description == "pose recorder"
    with pytest.raises(CameraError, match="device busy"):
        service.use(Broken(), "three")
    assert service.spec == "two" and second.closed == 0  # still running
    with pytest.raises(CameraError, match="sim:compressor, sim:turbine"):
        service.open("sim:nowhere")
    assert "sim:compressor" in service.error and service.spec == "two"
    assert service.view().error == ""  # the running camera itself is healthy


def test_a_driver_exception_is_reported_with_its_type():
    def opener(spec):
        raise OSError("no such device")

    svc = CameraService(opener=opener)
    with pytest.raises(OSError):
        svc.open("0")
    assert svc.error == "0: OSError: no such device" and svc.view().error == svc.error


def test_no_camera_view(service):
    view = service.view()
    assert view.frame is None and view.age_s == float("inf") and view.description == "no camera"
    assert service.latest() is None and service.scene is None
    service.stop()  # idempotent


def test_specs_menu_and_problems(monkeypatch):
    assert scene_of("sim") == "compressor" and scene_of(" sim:turbine ") == "turbine"
    assert scene_of("test") is None and scene_of(None) is None
    assert menu_key("sim") == "sim:compressor" and menu_key("0") == "0" and menu_key("") is None
    assert camera_problem("test:64x48@5") == "" and "sim:turbine" in camera_problem("sim:x")
    from ppcm_gui.console import camera_service
    from ppcm_gui.devices.camera_listing import CameraDevice

    monkeypatch.setattr(camera_service, "list_cameras", lambda: [CameraDevice("0", "USB")])
    menu = camera_choices("rtsp://cam/1")
    assert ("0", "Camera 0: USB") in menu.choices and menu.devices_found
    assert menu.choices[-1] == ("rtsp://cam/1", "Last used: rtsp://cam/1")
    assert menu.current == "rtsp://cam/1"
    assert camera_choices("sim").current == "sim:compressor"
    assert all(label != "Last used: sim" for _, label in camera_choices("sim").choices)


def test_the_simulated_endoscope_renders_the_scene_the_service_hands_out(service):
    source, scene = open_source("sim:compressor")
    assert isinstance(scene, Scene) and scene.name == "compressor"
    pose = aimed_pose(1, 3, 0.5, 0.5, 1.0)
    snap = make_snapshot(pose=pose)
    svc = CameraService(lambda: snap)
    try:
        svc.use(source, "sim:compressor", scene)
        wait_for(lambda: svc.latest() is not None)
        before = svc.latest()
        # turn the rotor by half a blade pitch: the rendered picture changes, so the renderer
        # draws this very scene object (not a copy of it)
        pitch = 360.0 / scene.stages[1].blade_count
        SpoolRotation(scene).set_position(pitch / 2)
        wait_for(lambda: svc.latest().seq > before.seq + 2)
        diff = np.abs(svc.latest().image.astype(int) - before.image.astype(int)).mean()
        assert diff > 1.0
    finally:
        svc.stop()


def test_manual_capture_names_the_blade_of_the_turned_scene(tmp_path):
    """Bug of the last round: naming used an unturned copy of the scene."""
    scene = Scene.load("compressor")
    stage = next(i for i, st in enumerate(scene.stages) if st.kind == "rotor")
    pose = aimed_pose(stage, 3, 0.5, 0.5, 1.0)  # aimed at blade 3 of the unturned rotor
    assert locate_in_scene(scene, pose).blade == 3
    pitch = 360.0 / scene.stages[stage].blade_count
    SpoolRotation(scene).set_position(2 * pitch)  # the sim turning tool turns the rotor
    turned = locate_in_scene(scene, pose)
    assert turned is not None and turned.blade != 3
    session = new_session(tmp_path)
    captures = CaptureService(tmp_path / "caps", scene=lambda: scene)
    ctx = CaptureContext("simulated endoscope (compressor)", 7, 90, False, 2, "camera")
    cap = captures.capture(IMAGE, make_snapshot(pose=pose), ctx, session)
    side = read_sidecar(cap.sidecar_path)
    assert side["inspection"]["blade"] == turned.blade
    assert side["inspection"]["auto_location"]["blade"] == turned.blade
    assert f"_B{turned.blade:03d}_" in cap.image_path.name
    assert side["camera"]["rotation_cw_deg"] == 90 and side["camera"]["frame_seq"] == 7
    assert side["mode"] == "camera" and side["selected_section"] == 2
    assert captures.last == cap and cap.image_path.parent == session.folder


def test_capture_without_a_session_flags_a_stale_or_missing_robot_state(tmp_path):
    clock = {"t": 1.0}
    captures = CaptureService(tmp_path, clock=lambda: clock["t"])
    ctx = CaptureContext("test", 1, 0, True, 0, "section")
    fresh = read_sidecar(captures.capture(IMAGE, make_snapshot(), ctx).sidecar_path)
    assert "warning" not in fresh and fresh["camera"] == "test"
    assert fresh["display"] == {"rotation_cw_deg": 0, "frozen": True}
    clock["t"] = 5.0
    stale = read_sidecar(captures.capture(IMAGE, make_snapshot(), ctx).sidecar_path)
    assert "control loop stalled" in stale["warning"]
    none = read_sidecar(captures.capture(IMAGE, None, ctx).sidecar_path)
    assert none["warning"] == "no robot state" and none["backend"] == "disconnected"
    shot = captures.screenshot(IMAGE)
    assert shot.image_path.name.startswith("screenshot") and shot.image_path.exists()


def test_test_pattern_through_the_service(service):
    service.use(TestPatternSource(64, 48, 30), "test:64x48@30")
    wait_for(lambda: service.latest() is not None)
    assert service.latest().image.shape == (48, 64, 3)
