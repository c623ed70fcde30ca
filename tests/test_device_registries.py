"""The camera and joystick registries: lazy, complete, and clear about a wrong name."""

from __future__ import annotations

import subprocess
import sys

import pytest

from ppcm_gui.devices.camera import CAMERAS, CameraError, camera_kind, open_camera
from ppcm_gui.devices.joystick import JOYSTICKS, FakeInputDevice, InputState, open_joystick


def test_an_unknown_camera_kind_names_the_value_and_the_allowed_kinds():
    with pytest.raises(CameraError) as info:
        camera_kind("firewire")
    message = str(info.value)
    assert "'firewire'" in message
    for name in CAMERAS.names():
        assert name in message


def test_an_unknown_joystick_kind_names_the_value_and_the_allowed_kinds():
    with pytest.raises(ValueError) as info:
        open_joystick("steering-wheel")
    message = str(info.value)
    assert "'steering-wheel'" in message and "sdl" in message and "fake" in message


def test_the_registries_name_what_the_console_uses():
    assert set(CAMERAS.names()) == {"test", "opencv", "gstreamer", "sim"}
    assert set(JOYSTICKS.names()) == {"sdl", "fake"}


@pytest.mark.parametrize("name", CAMERAS.names())
def test_every_camera_kind_resolves_to_a_factory(name):
    assert callable(camera_kind(name))


@pytest.mark.parametrize("name", JOYSTICKS.names())
def test_every_joystick_kind_resolves_to_a_device_class(name):
    if name == "sdl":
        pytest.importorskip("pygame")
    device_class = JOYSTICKS.load(name)
    assert isinstance(device_class, type)
    assert callable(device_class.poll) and callable(device_class.close)


def test_the_fake_joystick_by_name_is_a_working_device():
    device = open_joystick("fake")
    assert isinstance(device, FakeInputDevice)
    state = device.poll()
    assert isinstance(state, InputState) and state.connected
    device.close()
    assert not device.poll().connected


def test_camera_specs_go_through_the_registry_to_the_kind_they_name():
    from ppcm_gui.devices.camera_opencv import OpenCVSource
    from ppcm_gui.devices.camera_pattern import TestPatternSource

    assert type(open_camera("test:64x48@10")) is camera_kind("test") is TestPatternSource
    assert type(open_camera("3")) is camera_kind("opencv") is OpenCVSource


_PROBE = """
import sys
import ppcm_gui.devices.camera as camera, ppcm_gui.devices.joystick as joystick
camera.CAMERAS.names(); joystick.JOYSTICKS.names()
heavy = [m for m in ("cv2", "pygame") if m in sys.modules]
heavy += [m for m in sys.modules if m.startswith("ppcm_gui.devices.sim")]
heavy += [m for m in sys.modules if m.startswith("ppcm_gui.devices.camera_")]
heavy += [m for m in sys.modules if m == "ppcm_gui.devices.joystick_sdl"]
print(",".join(heavy))
"""


def test_importing_the_registries_loads_no_backend():
    """python-can style: OpenCV, pygame and the simulator load only when a kind is chosen."""
    result = subprocess.run(
        [sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=120, check=True
    )
    assert result.stdout.strip() == "", f"imported at registry import: {result.stdout}"


def test_choosing_a_kind_loads_its_backend():
    probe = _PROBE.replace("camera.CAMERAS.names()", "camera.open_camera('test:32x32')").replace(
        'print(",".join(heavy))', 'print("cv2" in sys.modules, "pygame" in sys.modules)'
    )
    result = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, check=True
    )
    assert result.stdout.split() == ["True", "False"]
