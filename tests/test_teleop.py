"""Input mapping: shaping, mapping files, and the device -> command chain."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.console.mapping import (
    AxisMapping,
    MappingError,
    load_mappings,
    mapping_for,
    parse_mapping,
)
from ppcm_gui.console.teleop import TeleopMapper
from ppcm_gui.core.commands import EmergencyStop, SetSectionVelocity, StopMotion
from ppcm_gui.core.config import load_config
from ppcm_gui.devices.joystick import FakeInputDevice, InputPoller, InputState

CONTROL = load_config(use_user_file=False).control

axis_maps = st.builds(
    AxisMapping,
    axis=st.just(0),
    invert=st.booleans(),
    dead_zone=st.floats(0.0, 0.9),
    expo=st.floats(0.0, 1.0),
    scale=st.floats(0.05, 1.0),
)


@settings(max_examples=200, deadline=None)
@given(ax=axis_maps, x=st.floats(-1.0, 1.0))
def test_shape_is_odd_bounded_and_zero_in_dead_zone(ax, x):
    y = ax.shape(x)
    assert abs(y) <= ax.scale + 1e-12
    assert ax.shape(-x) == pytest.approx(-y, abs=1e-12)
    if abs(x) <= ax.dead_zone:
        assert y == 0.0
    elif abs(x) > ax.dead_zone + 1e-9:
        assert math.copysign(1.0, y) == math.copysign(1.0, -x if ax.invert else x)


@settings(max_examples=200, deadline=None)
@given(ax=axis_maps, a=st.floats(0.0, 1.0), b=st.floats(0.0, 1.0))
def test_shape_is_monotone_and_continuous_at_the_dead_zone(ax, a, b):
    lo, hi = sorted((a, b))
    sign = -1.0 if ax.invert else 1.0
    assert sign * ax.shape(lo) <= sign * ax.shape(hi) + 1e-12
    # Just outside the dead zone the output starts from zero: no jump.
    assert abs(ax.shape(min(1.0, ax.dead_zone + 1e-6))) < 1e-4
    assert abs(ax.shape(1.0)) == pytest.approx(ax.scale)


def test_expo_softens_small_inputs():
    lin = AxisMapping(axis=0, dead_zone=0.0, expo=0.0)
    soft = AxisMapping(axis=0, dead_zone=0.0, expo=0.8)
    assert soft.shape(0.3) < lin.shape(0.3)
    assert soft.shape(1.0) == lin.shape(1.0) == 1.0


def test_builtin_mappings_load_and_match_devices():
    mappings, errors = load_mappings(user_dir=None)
    assert not errors
    assert {"xbox", "playstation", "joystick3"} <= set(mappings)
    assert mapping_for("Xbox Wireless Controller", mappings).name.startswith("Xbox")
    assert mapping_for("Sony DualSense Wireless Controller", mappings).name.startswith(
        "PlayStation"
    )
    assert mapping_for("Thrustmaster T.16000M", mappings).name == "Generic 3-axis joystick"


GOOD = """name = "test"
match = ["test"]
deadman_button = 5

[axes.bend]
axis = 1
dead_zone = 0.1

[buttons]
capture = 0
"""


@pytest.mark.parametrize(
    ("edit", "line", "reason"),
    [
        (
            ("dead_zone = 0.1", "dead_zone = 1.5"),
            7,
            "dead_zone = 1.5: out of range, allowed [0.0, 0.9]",
        ),
        (("axis = 1", "axis = -1"), 6, "axis = -1: expected an axis index"),
        (("capture = 0", "capture = 5"), 10, "that button is the dead-man button"),
        (("capture = 0", "fire = 0"), 10, "unknown button action 'fire'"),
        (("[axes.bend]", "[axes.yaw]"), 5, "unknown axis role 'yaw'"),
        (("deadman_button = 5", "deadman_button = 'LB'"), 3, "deadman_button = 'LB'"),
        (('name = "test"', 'name = "test'), 1, "not valid TOML"),
        (("dead_zone = 0.1", "dead_zone = 0.1\nexponent = 2"), 8, "unknown key 'exponent'"),
    ],
)
def test_bad_mapping_names_line_and_reason(edit, line, reason):
    with pytest.raises(MappingError) as err:
        parse_mapping(GOOD.replace(*edit), "pad.toml")
    assert err.value.line == line, str(err.value)
    assert reason in str(err.value)
    assert str(err.value).startswith(f"pad.toml:{line}: ")


def test_bad_user_file_keeps_the_builtin(tmp_path):
    (tmp_path / "xbox.toml").write_text(GOOD.replace("axis = 1", "axis = 99"))
    (tmp_path / "mine.toml").write_text(GOOD)
    mappings, errors = load_mappings(user_dir=tmp_path)
    assert len(errors) == 1 and "xbox.toml:6" in errors[0] and "built-in mapping kept" in errors[0]
    assert mappings["xbox"].name.startswith("Xbox")
    assert mappings["mine"].name == "test"


def _mapper():
    sent = []
    actions = []
    mappings, _ = load_mappings(user_dir=None)
    return TeleopMapper(mappings, CONTROL, sent.append, on_action=actions.append), sent, actions


def _xbox(axes=(0.0, 0.0, 0.0, 0.0), deadman=True, pressed=()):
    buttons = [False] * 11
    buttons[4] = deadman
    for b in pressed:
        buttons[b] = True
    return InputState("Xbox 360 Controller", True, tuple(axes), tuple(buttons), time.perf_counter())


def test_axis_to_section_velocity_with_dead_zone_and_expo():
    mapper, sent, _ = _mapper()
    mapper.update(_xbox(axes=(0.0, -0.05, 0.0, 0.0)))  # inside the dead zone
    assert sent == []
    out = mapper.update(_xbox(axes=(0.0, -1.0, 0.0, 0.0)))  # full stick up: bend
    assert out.moving and sent[-1] == SetSectionVelocity(
        2, kappa_dot=CONTROL.kappa_rate_max_per_mm_s
    )
    mapper.update(_xbox(axes=(0.0, -0.5, 0.0, 0.0)))
    x = (0.5 - 0.12) / 0.88
    expected = (0.6 * x + 0.4 * x**3) * CONTROL.kappa_rate_max_per_mm_s
    assert sent[-1].kappa_dot == pytest.approx(expected)
    mapper.update(_xbox())  # released
    assert sent[-1] == StopMotion()
    n = len(sent)
    mapper.update(_xbox())
    assert len(sent) == n  # stop is sent once, not repeated


def test_no_motion_without_deadman_and_on_disconnect():
    mapper, sent, _ = _mapper()
    mapper.update(_xbox(axes=(1.0, 1.0, 1.0, 1.0), deadman=False))
    assert sent == []
    mapper.update(_xbox(axes=(1.0, 0.0, 0.0, 0.0)))
    assert isinstance(sent[-1], SetSectionVelocity)
    mapper.update(InputState.disconnected(time.perf_counter()))
    assert sent[-1] == StopMotion()


def test_buttons_select_sections_and_emergency_stop():
    mapper, sent, actions = _mapper()
    mapper.update(_xbox(pressed=(2,)))
    assert mapper.section == 0 and actions == ["select_proximal"]
    mapper.update(_xbox(pressed=(2,)))  # held: no new edge
    assert actions == ["select_proximal"]
    mapper.update(_xbox(axes=(0.0, 0.0, 0.0, -1.0), pressed=(3,)))
    assert mapper.section == 1 and sent[-1].section == 1 and sent[-1].s_dot > 0
    mapper.update(_xbox(axes=(0.0, 0.0, 0.0, -1.0), pressed=(7,)))
    assert sent[-1] == EmergencyStop("joystick emergency stop")


def test_poller_disconnect_gives_zero_within_one_period():
    device = FakeInputDevice("Xbox One pad", n_buttons=11)
    device.set_button(4, True)
    device.set_axis(1, -1.0)
    mapper, sent, _ = _mapper()
    lock = threading.Lock()
    stopped_at = []

    def sink(state):
        with lock:
            mapper.update(state)
            if sent and sent[-1] == StopMotion() and not stopped_at:
                stopped_at.append(time.perf_counter())

    poller = InputPoller(lambda: device, sink, rate_hz=200.0)
    poller.start()
    try:
        deadline = time.perf_counter() + 2.0
        while not sent and time.perf_counter() < deadline:
            time.sleep(0.005)
        assert isinstance(sent[0], SetSectionVelocity)
        t0 = time.perf_counter()
        device.set_connected(False)
        while not stopped_at and time.perf_counter() < t0 + 2.0:
            time.sleep(0.001)
        assert stopped_at, "no stop after disconnect"
        # One poll period is 5 ms; allow scheduling slack on a loaded 2-core machine.
        assert stopped_at[0] - t0 < 0.1
    finally:
        poller.stop()
    assert not poller.is_alive()


def test_poller_survives_a_missing_sdl_device():
    states = []

    def broken():
        raise RuntimeError("no joystick subsystem")

    poller = InputPoller(broken, states.append, rate_hz=100.0)
    poller.start()
    time.sleep(0.05)
    poller.stop()
    assert states and not any(s.connected for s in states)
    assert "no joystick subsystem" in poller.error


def test_sdl_device_polls_without_a_window():
    pytest.importorskip("pygame")
    from ppcm_gui.devices.joystick_sdl import SdlJoystickDevice

    device = SdlJoystickDevice()
    try:
        state = device.poll()  # no joystick on a CI machine: disconnected, never an error
        assert isinstance(state, InputState)
        if not state.connected:
            assert state.axes == () and state.buttons == ()
    finally:
        device.close()


# --------------------------------------------------------------------------- modes

from ppcm_gui.console import modes as _modes  # noqa: E402
from ppcm_gui.console import rates as _rates  # noqa: E402
from ppcm_gui.console import retraction as _retraction  # noqa: E402
from ppcm_gui.console.teleop import MODES  # noqa: E402
from ppcm_gui.control.kinematics import ManipulatorModel  # noqa: E402
from ppcm_gui.core.commands import SetConfigurationVelocity  # noqa: E402

CFG = load_config(use_user_file=False)
MODEL = ManipulatorModel(CFG)
MODE_NEXT = 5  # RB on the Xbox mapping


class Loop:
    """Mapper + a kinematic robot that integrates whatever the mapper last sent."""

    def __init__(self, C=None, provider=None):
        self.C = (
            np.array([[0.005, 0.3, 80.0], [0.008, -1.0, 90.0], [0.006, 2.0, 110.0]])
            if C is None
            else np.array(C, dtype=float)
        )
        self.sent = []
        self.actions = []
        mappings, _ = load_mappings(user_dir=None)
        self.mapper = TeleopMapper(
            mappings,
            CONTROL,
            self.sent.append,
            on_action=self.actions.append,
            configuration_provider=provider or (lambda: self.C.copy()),
            model=MODEL,
            camera_sections=(1, 2),
        )
        self.cdot = np.zeros((3, 3))

    def update(self, state):
        n = len(self.sent)
        out = self.mapper.update(state)
        for c in self.sent[n:]:
            if isinstance(c, SetConfigurationVelocity):
                self.cdot = np.array(c.cdot)
            elif isinstance(c, StopMotion):
                self.cdot = np.zeros((3, 3))
        self.C = self.C + self.cdot * _rates.POLL_DT_S
        self.C[:, 0] = np.maximum(self.C[:, 0], 0.0)
        return out


def test_mode_next_button_and_method_cycle_modes():
    loop = Loop()
    assert loop.mapper.mode == "section" and loop.mapper.available_modes == MODES
    seen = []
    for _ in range(len(MODES)):
        loop.update(_xbox(pressed=(MODE_NEXT,)))
        seen.append(loop.update(_xbox()).mode)
    assert seen == [*MODES[1:], MODES[0]]
    assert loop.actions.count("mode_next") == len(MODES)
    loop.mapper.set_mode("platform")
    assert loop.update(_xbox()).mode == "platform"
    with pytest.raises(ValueError, match=r"mode = 'warp': allowed 'section', 'camera'"):
        loop.mapper.set_mode("warp")
    assert loop.mapper.mode == "platform"


def test_without_a_provider_only_the_section_mode_exists():
    mapper, _, _ = _mapper()
    assert mapper.available_modes == ("section",)
    mapper.update(_xbox(pressed=(MODE_NEXT,)))
    assert mapper.mode == "section"
    with pytest.raises(ValueError, match="need a configuration provider"):
        mapper.set_mode("camera")


def test_camera_mode_sends_the_steering_velocity_and_stops_once():
    loop = Loop()
    loop.mapper.set_mode("camera")
    out = loop.update(_xbox(axes=(0.0, -1.0, 0.0, 0.0)))  # full stick up
    expected = _modes.CameraSteering(MODEL, CFG.control, (1, 2)).velocity(
        loop.C - loop.cdot * _rates.POLL_DT_S, 1.0, 0.0
    )
    assert out.moving and out.mode == "camera"
    assert isinstance(loop.sent[-1], SetConfigurationVelocity)
    np.testing.assert_allclose(np.array(loop.sent[-1].cdot), expected)
    np.testing.assert_allclose(np.array(out.cdot), expected)
    n = len(loop.sent)
    loop.update(_xbox(axes=(0.0, -1.0, 0.0, 0.0)))
    assert len(loop.sent) == n + 1  # re-sent while held (dead-man refresh)
    loop.update(_xbox())
    assert loop.sent[-1] == StopMotion()
    loop.update(_xbox())
    assert len(loop.sent) == n + 2
    loop.update(_xbox(axes=(0.0, -1.0, 0.0, 0.0), deadman=False))
    assert len(loop.sent) == n + 2


def test_camera_mode_stops_without_a_configuration_or_on_a_failing_provider():
    available = [True]

    def provider():
        if available[0] is None:
            raise RuntimeError("snapshot lock broken")
        return loop.C.copy() if available[0] else None

    loop = Loop(provider=provider)
    loop.mapper.set_mode("camera")
    loop.update(_xbox(axes=(1.0, 0.0, 0.0, 0.0)))
    assert isinstance(loop.sent[-1], SetConfigurationVelocity)
    available[0] = False
    out = loop.update(_xbox(axes=(1.0, 0.0, 0.0, 0.0)))
    assert not out.moving and loop.sent[-1] == StopMotion()
    assert "no measured configuration" in loop.mapper.error
    available[0] = True
    loop.update(_xbox(axes=(1.0, 0.0, 0.0, 0.0)))
    available[0] = None
    out = loop.update(_xbox(axes=(1.0, 0.0, 0.0, 0.0)))
    assert not out.moving and loop.sent[-1] == StopMotion()
    assert "snapshot lock broken" in loop.mapper.error


def test_switching_mode_while_moving_stops_first():
    loop = Loop()
    loop.mapper.set_mode("camera")
    loop.update(_xbox(axes=(1.0, 0.0, 0.0, 0.0)))
    n = len(loop.sent)
    loop.update(_xbox(axes=(1.0, 0.0, 0.0, 0.0), pressed=(MODE_NEXT,)))
    assert loop.mapper.mode == "platform"
    assert loop.sent[n] == StopMotion()
    assert isinstance(loop.sent[-1], SetConfigurationVelocity)  # platform velocity next
    assert not np.any(np.array(loop.sent[-1].cdot)[2])  # distal untouched


def test_retract_mode_drives_the_recorded_path_back_with_the_pulled_stick():
    loop = Loop()
    start = loop.C.copy()
    loop.mapper.set_mode("camera")
    for axes in [(0.0, -1.0, 0.0, 0.0)] * 60 + [(1.0, 0.0, 0.0, 0.0)] * 60:
        loop.update(_xbox(axes=axes))
    loop.update(_xbox())
    assert len(loop.mapper.recorder) > 10
    assert _retraction.path_distance(loop.C, start) > 5.0
    loop.mapper.set_mode("retract")
    out = loop.update(_xbox(axes=(0.0, 0.0, 0.0, -1.0)))  # push-pull forward: nothing
    assert not out.moving
    out = loop.update(_xbox(axes=(0.0, 0.0, 0.0, 1.0), deadman=False))
    assert not out.moving
    for _ in range(3000):
        out = loop.update(_xbox(axes=(0.0, 0.0, 0.0, 1.0)))  # pulled back
        if loop.mapper.retraction_done:
            break
        assert out.moving and out.mode == "retract"
    assert loop.mapper.retraction_done
    assert loop.sent[-1] == StopMotion()
    assert _retraction.path_distance(loop.C, start) < 1.0
    out = loop.update(_xbox(axes=(0.0, 0.0, 0.0, 1.0)))
    assert not out.moving
