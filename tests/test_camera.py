"""Camera sources and the frame thread (no Qt)."""

from __future__ import annotations

import threading
import time

import cv2
import numpy as np
import pytest

from ppcm_gui.devices.camera import CameraError, CameraThread, open_camera
from ppcm_gui.devices.camera_opencv import OpenCVSource
from ppcm_gui.devices.camera_pattern import TestPatternSource
from ppcm_gui.devices.camera_rendered import RenderedSource


def wait_for(predicate, timeout: float = 10.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


@pytest.mark.parametrize(
    ("spec", "size", "fps"),
    [(None, (1280, 720), 30.0), ("test", (1280, 720), 30.0), ("test:320x240@15", (320, 240), 15.0)],
)
def test_open_camera_test_pattern_specs(spec, size, fps):
    src = open_camera(spec)
    assert isinstance(src, TestPatternSource)
    assert (src.width, src.height) == size
    assert src.nominal_fps == fps


def test_open_camera_index_and_url():
    assert isinstance(open_camera("0"), OpenCVSource)
    assert open_camera("0").spec == 0
    assert open_camera("rtsp://10.0.0.2/scope").spec == "rtsp://10.0.0.2/scope"


@pytest.mark.parametrize(
    ("spec", "message"),
    [("test:8x8", "8x8"), ("test:320x240@1000", "1000"), ("99", "99"), ("", "''")],
)
def test_bad_camera_specs_name_the_value(spec, message):
    with pytest.raises(CameraError, match=message):
        open_camera(spec)


def test_test_pattern_frames_move_and_are_rgb():
    src = TestPatternSource(160, 90, 240)
    src.open()
    a = src.read(None)
    b = src.read(None)
    src.close()
    assert a.shape == (90, 160, 3) and a.dtype == np.uint8
    assert np.any(a != b), "consecutive frames must differ so a frozen feed is visible"


def test_opencv_source_reads_an_image_sequence_as_rgb(tmp_path):
    for i in range(3):
        bgr = np.zeros((24, 32, 3), np.uint8)
        bgr[:, :, 2] = 200  # red in BGR
        bgr[0, 0] = (i, i, i)
        cv2.imwrite(str(tmp_path / f"f_{i:02d}.png"), bgr)
    src = OpenCVSource(str(tmp_path / "f_%02d.png"))
    src.open()
    img = src.read(None)
    src.close()
    assert img.shape == (24, 32, 3)
    assert tuple(img[5, 5]) == (200, 0, 0), "frames must be RGB"


def test_opencv_source_missing_device_is_a_clear_error(tmp_path):
    src = OpenCVSource(str(tmp_path / "nothing_%02d.png"))
    with pytest.raises(CameraError, match="cannot be opened"):
        src.open()


def test_rendered_source_needs_a_pose_and_uses_it():
    poses = []

    def render(pose, t):
        poses.append(pose.copy())
        return np.full((8, 8, 3), (10, 20, 30), np.uint8)  # BGR

    src = RenderedSource(render, fps=200)
    src.open()
    assert src.read(None) is None, "no pose: no invented picture"
    pose = np.eye(4)
    pose[0, 3] = 12.5
    img = src.read(pose)
    assert tuple(img[0, 0]) == (30, 20, 10)
    np.testing.assert_array_equal(poses[-1], pose)


def test_camera_thread_keeps_newest_read_only_frame_and_stops():
    before = set(threading.enumerate())
    cam = CameraThread(TestPatternSource(64, 48, 120))
    cam.start()
    assert wait_for(lambda: cam.latest() is not None and cam.latest().seq >= 5)
    f = cam.latest()
    assert not f.image.flags.writeable
    assert cam.stats().fps > 0 and cam.stats().error == ""
    cam.stop()
    assert not cam.is_alive()
    assert wait_for(lambda: set(threading.enumerate()) <= before, 5.0)


def test_camera_thread_survives_and_reports_a_failing_source():
    class Flaky:
        description = "flaky"
        nominal_fps = 100.0

        def __init__(self):
            self.n = 0

        def open(self):
            pass

        def read(self, pose):
            self.n += 1
            time.sleep(0.002)
            if self.n % 3 == 0:
                raise OSError("usb hiccup")
            return None if self.n % 3 == 1 else np.zeros((4, 4, 3), np.uint8)

        def close(self):
            pass

    cam = CameraThread(Flaky())
    cam.start()
    assert wait_for(lambda: cam.stats().frames >= 3 and cam.stats().failures >= 6)
    cam.stop()
    assert cam.stats().frames >= 3


def test_camera_thread_passes_the_tip_pose_to_the_source():
    seen = []

    def render(pose, t):
        seen.append(pose[2, 3])
        return np.zeros((4, 4, 3), np.uint8)

    cam = CameraThread(RenderedSource(render, fps=200))
    cam.start()
    pose = np.eye(4)
    pose[2, 3] = 99.0
    cam.set_tip_pose(pose)
    assert wait_for(lambda: 99.0 in seen)
    cam.stop()


class _FakeCapture:
    """A cv2.VideoCapture stand-in whose device can be unplugged and replugged."""

    plugged = True
    opened = 0

    def __init__(self, spec):
        self._open = _FakeCapture.plugged
        self._props = {
            cv2.CAP_PROP_FRAME_WIDTH: 640.0,
            cv2.CAP_PROP_FRAME_HEIGHT: 480.0,
            cv2.CAP_PROP_FPS: 30.0,
        }
        _FakeCapture.opened += 1

    def isOpened(self):
        return self._open

    def set(self, prop, value):
        if prop == cv2.CAP_PROP_FRAME_WIDTH:
            value = min(value, 1280)  # the "driver" caps the resolution
        if prop == cv2.CAP_PROP_FRAME_HEIGHT:
            value = min(value, 720)
        self._props[prop] = float(value)
        return True

    def get(self, prop):
        return self._props.get(prop, 0.0)

    def read(self):
        if not (_FakeCapture.plugged and self._open):
            return False, None
        h, w = (
            int(self._props[cv2.CAP_PROP_FRAME_HEIGHT]),
            int(self._props[cv2.CAP_PROP_FRAME_WIDTH]),
        )
        return True, np.full((h, w, 3), 90, np.uint8)

    def release(self):
        self._open = False


def test_requested_and_achieved_format_are_reported(monkeypatch):
    monkeypatch.setattr(cv2, "VideoCapture", _FakeCapture)
    _FakeCapture.plugged = True
    src = OpenCVSource(0, width=1920, height=1080, fps=60)
    src.open()
    assert src.achieved == (1280, 720, 60.0)
    assert "1280x720@60" in src.description and "asked 1920x1080@60" in src.description
    assert src.read(None).shape == (720, 1280, 3)
    src.close()


def test_unplug_shows_no_signal_and_replug_reconnects(monkeypatch):
    monkeypatch.setattr(cv2, "VideoCapture", _FakeCapture)
    _FakeCapture.plugged = True
    now = [0.0]
    src = OpenCVSource(0, lost_after=3, retry_s=1.0, clock=lambda: now[0])
    src.open()
    assert src.read(None) is not None and src.connected
    _FakeCapture.plugged = False  # unplugged
    assert [src.read(None) for _ in range(3)] == [None] * 3
    assert not src.connected  # released after 3 misses: the view says NO SIGNAL
    opened = _FakeCapture.opened
    now[0] = 0.5
    assert src.read(None) is None and _FakeCapture.opened == opened  # waits for the retry time
    now[0] = 1.5
    assert src.read(None) is None and not src.connected  # still unplugged: retried, failed
    _FakeCapture.plugged = True  # replugged
    now[0] = 3.0
    src.read(None)
    assert src.connected and src.reconnects == 1
    assert src.read(None) is not None
    src.close()


def test_camera_thread_survives_an_unplug(monkeypatch):
    monkeypatch.setattr(cv2, "VideoCapture", _FakeCapture)
    _FakeCapture.plugged = True
    thread = CameraThread(OpenCVSource(0, lost_after=2, retry_s=0.05))
    thread.start()
    try:
        deadline = time.perf_counter() + 3.0
        while thread.latest() is None and time.perf_counter() < deadline:
            time.sleep(0.01)
        first = thread.latest().seq
        _FakeCapture.plugged = False
        time.sleep(0.2)
        stalled = thread.latest().seq
        assert thread.stats().age_s > 0.1  # stale: shown as NO SIGNAL / STALE, never live
        _FakeCapture.plugged = True
        while thread.latest().seq == stalled and time.perf_counter() < deadline + 3.0:
            time.sleep(0.01)
        assert thread.latest().seq > stalled >= first
        assert thread.is_alive()
    finally:
        thread.stop()
