"""Console wiring (pytest-qt, offscreen): joystick and keyboard through the input hub, modes,
the simulated endoscope, the inspection dock, limits on screen."""

from __future__ import annotations

import dataclasses
import itertools
import math
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PySide6.QtCore import QSettings, Qt

from ppcm_gui.console.camera_service import CameraService, scene_of
from ppcm_gui.console.input_hub import Arbiter
from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.core import commands as cmd
from ppcm_gui.core import limits
from ppcm_gui.core.config import load_config
from ppcm_gui.devices.joystick import FakeInputDevice
from ppcm_gui.inspection import SessionInfo
from ppcm_gui.widgets.bridge import WorkerBridge
from ppcm_gui.widgets.geometry import tip_bend_deg
from ppcm_gui.widgets.sections import SectionCard
from tests.conftest import FakeWorker, simple_shape

CONFIG = load_config(use_user_file=False)
MODEL = ManipulatorModel(CONFIG)
WAIT_MS = 5000
DEADMAN, BEND_AXIS, ROTATE_AXIS = 0, 1, 0  # resources/input/joystick3.toml (generic mapping)


# ---------------------------------------------------------------------------- arbitration


def _vel(section: int, k: float) -> cmd.SetSectionVelocity:
    return cmd.SetSectionVelocity(section, kappa_dot=k)


def _virtual_clock():
    """1 us per reading: the order of inputs is kept, and nothing lapses however slow the host."""
    steps = itertools.count()
    return lambda: 1e-6 * next(steps)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(("keyboard", "joystick")), st.booleans()), max_size=30))
def test_arbiter_follows_the_newest_held_source(events):
    """Reference model: a stack of held sources in activation order; the worker must always
    run the top one's newest command, and be stopped when the stack is empty."""
    worker: list = []
    arb = Arbiter(worker.append, clock=_virtual_clock())  # no source lapses on a slow host
    held: list[str] = []
    last: dict[str, cmd.Command] = {}
    for n, (source, press) in enumerate(events):
        if press:
            command = _vel(0 if source == "keyboard" else 2, 1e-3 * (n + 1))
            if source not in held:
                held.append(source)
            last[source] = command
            arb.submit(source, command)
        else:
            was_held = source in held
            if was_held:
                held.remove(source)
            arb.submit(source, cmd.StopMotion())
            if not was_held and held:
                continue  # a stop from an idle source changes nothing
        expected = last[held[-1]] if held else cmd.StopMotion()
        assert worker, "the first event always reaches the worker"
        assert worker[-1] == expected, (events[: n + 1], worker[-3:])
        assert arb.owner() == (held[-1] if held else None)


def test_arbiter_passes_other_commands_and_blocks_a_latched_source():
    worker: list = []
    arb = Arbiter(worker.append, clock=_virtual_clock())
    arb.submit("keyboard", _vel(0, 1e-3))
    arb.submit("joystick", cmd.EmergencyStop("x"))
    assert worker[-1] == cmd.EmergencyStop("x")
    arb.block("joystick")
    arb.submit("joystick", _vel(2, 5e-3))
    assert worker[-1] == cmd.EmergencyStop("x") and arb.held_back == 1
    arb.block("joystick", False)
    arb.submit("joystick", _vel(2, 5e-3))
    assert worker[-1] == _vel(2, 5e-3)
    with pytest.raises(ValueError, match="allowed keyboard, joystick"):
        arb.sender("mouse")


def test_a_source_that_stopped_refreshing_no_longer_counts_as_held():
    clock = [100.0]
    worker: list = []
    arb = Arbiter(worker.append, clock=lambda: clock[0])
    arb.submit("keyboard", _vel(0, 1e-3))
    clock[0] += cmd.VELOCITY_TIMEOUT_S + 0.01  # keyboard went quiet (the worker stopped it)
    arb.submit("joystick", _vel(2, 2e-3))
    arb.submit("joystick", cmd.StopMotion())
    assert worker[-1] == cmd.StopMotion(), "a stale source must not take over"


def test_scene_of_camera_specs():
    assert scene_of("sim") == "compressor" and scene_of("sim:turbine") == "turbine"
    assert scene_of("test") is None and scene_of("0") is None and scene_of(None) is None


# ---------------------------------------------------------------------------- limits on screen


@settings(max_examples=60, deadline=None)
@given(
    st.integers(0, 2),
    st.floats(-1.0, 1.0),
    st.floats(0.0, 1.0),
)
def test_section_card_bend_angle_and_curvature_limit(qapp_theme, k, frac_kappa, frac_s):
    sec = CONFIG.sections[k]
    nh = sec.n_segments * CONFIG.geometry.disk_height_mm
    card = SectionCard(k, sec, nh)
    s = sec.s_min_mm + frac_s * (sec.s_max_mm - sec.s_min_mm)
    lim = card.kappa_limit(s)
    # the limit is tight: at it, one of the two limits of the model is exactly reached
    C = np.array([[0.0, 0.0, CONFIG.sections[i].s_min_mm] for i in range(3)])
    C[k] = (lim, 0.3, s)
    theta = MODEL.bend_angles(C)[k]
    assert lim <= sec.kappa_max_per_mm + 1e-15 and theta <= limits.bend_max(sec) + 1e-12
    assert math.isclose(lim, sec.kappa_max_per_mm) or math.isclose(theta, limits.bend_max(sec))
    # the card's theta is the model's bend angle kappa (s - n h), signed
    kappa = frac_kappa * sec.kappa_max_per_mm
    C[k] = (kappa, 0.3, s)
    card.show_values(C[k], None)
    shown = float(card.rows["bend"][0].text().split()[0])
    assert shown == pytest.approx(
        math.copysign(math.degrees(MODEL.bend_angles(C)[k]), kappa), abs=0.06
    )
    bar = card.rows["kappa"][1]
    assert bar.out_of_range() == (abs(kappa) > lim + 1e-3 * 2 * sec.kappa_max_per_mm)
    card.deleteLater()


@settings(max_examples=80, deadline=None)
@given(
    st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
    st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3),
    st.floats(-math.pi, math.pi),
)
def test_overlay_tip_angle_is_the_planar_sum_of_bends(kfrac, sfrac, phi):
    """All sections in one plane: the tip turns by the signed sum of the section bends (folded
    into [0, 180] deg, the angle between two axes)."""
    rows = []
    for i, sec in enumerate(CONFIG.sections):
        s = sec.s_min_mm + sfrac[i] * (sec.s_max_mm - sec.s_min_mm)
        nh = sec.n_segments * CONFIG.geometry.disk_height_mm
        kappa = kfrac[i] * min(sec.kappa_max_per_mm, limits.bend_max(sec) / (s - nh))
        rows.append((abs(kappa), phi if kappa >= 0 else phi + math.pi, s))
    C = np.array(rows)
    signed = sum(math.copysign(MODEL.bend_angles(C)[i], kfrac[i]) for i in range(3) if C[i, 0] > 0)
    assert tip_bend_deg(MODEL.tip_pose(C)) == pytest.approx(
        math.degrees(math.acos(math.cos(signed))), abs=1e-6
    )


# ---------------------------------------------------------------------------- the window


class StampedDevice(FakeInputDevice):
    """Fake joystick that numbers its polls, so a test can tell which poll sent what."""

    def __init__(self) -> None:
        super().__init__("fake joystick", n_axes=4, n_buttons=12)
        self.first_disconnected_poll: int | None = None

    def poll(self):
        state = super().poll()
        if not state.connected and self.first_disconnected_poll is None:
            self.first_disconnected_poll = self.polls
        return state


class StampingWorker(FakeWorker):
    """FakeWorker that records, with each command, the device's poll count when it arrived."""

    device: StampedDevice | None = None

    def send(self, command) -> None:
        polls = self.device.polls if self.device is not None else -1
        self.stamped.append((polls, command))
        super().send(command)

    def _snapshot(self, ts, tens, kap):
        # FakeWorker's clock is simulated and falls behind real time on a loaded machine; the
        # modes (rightly) refuse snapshots older than 0.3 s, so stamp them with the real time.
        return dataclasses.replace(super()._snapshot(ts, tens, kap), t=time.perf_counter())


@pytest.fixture
def wired(qapp_theme, qtbot, tmp_path):
    """A MainWindow on a FakeWorker with a fake joystick (no app, no station)."""
    from ppcm_gui.widgets.main_window import MainWindow

    before = set(threading.enumerate())
    worker = StampingWorker(CONFIG)
    worker.stamped = []
    device = StampedDevice()
    worker.device = device
    worker.start()
    bridge = WorkerBridge(worker)
    settings_ = QSettings(str(tmp_path / "settings.ini"), QSettings.Format.IniFormat)
    camera = CameraService(lambda: bridge.latest)  # the app's job: the window only shows it
    window = MainWindow(
        CONFIG,
        bridge,
        simple_shape,
        settings=settings_,
        capture_dir=tmp_path / "captures",
        camera=camera,
        joystick=lambda: device,
    )
    window.show()
    window.activateWindow()
    # Arbitration on a clock that advances 1 us per reading: the order of inputs is kept
    # exactly, and no source lapses because a loaded host starved the GUI thread's refresh
    # (the lapse itself is tested with an explicit clock above).
    steps = itertools.count()
    window.hub.arbiter.clock = lambda: 1e-6 * next(steps)
    qtbot.waitUntil(lambda: bridge.latest is not None, timeout=WAIT_MS)
    yield window, worker, device
    window.close()
    camera.stop()
    worker.stop()
    deadline = time.perf_counter() + 30.0  # threads end on a busy host too, just later
    while set(threading.enumerate()) - before and time.perf_counter() < deadline:
        time.sleep(0.01)
    assert not {t.name for t in set(threading.enumerate()) - before if t.is_alive()}


def _hold_stick(device: FakeInputDevice, axis: int, value: float) -> None:
    device.set_button(DEADMAN, True)
    device.set_axis(axis, value)


def test_joystick_through_poller_and_mapper_moves_the_section_and_records(wired, qtbot):
    window, worker, device = wired
    assert window.teleop.section == 2
    k0 = float(worker.c[2, 0])
    _hold_stick(device, BEND_AXIS, -1.0)  # stick up (axis inverted): bend +
    qtbot.waitUntil(lambda: worker.c[2, 0] > k0 + 2e-3, timeout=WAIT_MS)
    assert all(c.section == 2 for c in worker.commands if isinstance(c, cmd.SetSectionVelocity))
    qtbot.waitUntil(lambda: "fake joystick" in window.status.joystick.text(), timeout=WAIT_MS)
    qtbot.waitUntil(lambda: len(window.hub.recorder) >= 2, timeout=WAIT_MS)  # for retract
    device.set_button(DEADMAN, False)  # dead-man released: one stop
    qtbot.waitUntil(lambda: isinstance(worker.commands[-1], cmd.StopMotion), timeout=WAIT_MS)
    assert not worker.cdot.any()


def test_joystick_disconnect_stops_in_the_same_poll(wired, qtbot):
    window, worker, device = wired
    _hold_stick(device, ROTATE_AXIS, 1.0)
    qtbot.waitUntil(lambda: worker.cdot.any(), timeout=WAIT_MS)
    device.set_connected(False)
    qtbot.waitUntil(lambda: device.first_disconnected_poll is not None, timeout=WAIT_MS)
    qtbot.waitUntil(
        lambda: any(isinstance(c, cmd.StopMotion) for _, c in worker.stamped[-5:]),
        timeout=WAIT_MS,
    )
    stops = [p for p, c in worker.stamped if isinstance(c, cmd.StopMotion)]
    assert stops[-1] == device.first_disconnected_poll, "stop sent by the poll that saw it"
    assert not worker.cdot.any()
    qtbot.waitUntil(lambda: "none" in window.status.joystick.text(), timeout=WAIT_MS)


def test_keyboard_and_joystick_do_not_fight(wired, qtbot):
    window, worker, device = wired
    qtbot.keyPress(window, Qt.Key.Key_W)  # keyboard: bend the distal section
    assert isinstance(worker.commands[-1], cmd.SetSectionVelocity)
    assert worker.commands[-1].kappa_dot > 0
    _hold_stick(device, ROTATE_AXIS, 1.0)  # joystick (newer) takes over: phi
    qtbot.waitUntil(lambda: window.hub.arbiter.owner() == "joystick", timeout=WAIT_MS)
    qtbot.waitUntil(lambda: worker.cdot[2, 1] > 0 and worker.cdot[2, 0] == 0, timeout=WAIT_MS)
    device.set_axis(ROTATE_AXIS, 0.0)  # release the stick: the held key goes on at once
    qtbot.waitUntil(lambda: window.hub.arbiter.owner() == "keyboard", timeout=WAIT_MS)
    last = worker.commands[-1]
    assert isinstance(last, cmd.SetSectionVelocity) and last.kappa_dot > 0
    assert not any(isinstance(c, cmd.StopMotion) for c in worker.commands[-3:])
    qtbot.keyRelease(window, Qt.Key.Key_W)
    assert isinstance(worker.commands[-1], cmd.StopMotion)
    device.set_button(DEADMAN, False)


def test_section_selection_is_shared_by_joystick_and_keyboard(wired, qtbot):
    window, _, device = wired
    device.set_button(2, True)  # select_proximal on the generic mapping
    qtbot.waitUntil(lambda: window.teleop.section == 0, timeout=WAIT_MS)
    assert window.sections.cards[0].selected and window.pad.section_buttons[0].isChecked()
    assert window.hub.keyboard.section == 0 and window.hub.joystick.section == 0
    device.set_button(2, False)
    qtbot.keyClick(window, Qt.Key.Key_2)
    assert window.hub.joystick.section == 1 and window.hub.keyboard.section == 1


def test_mode_buttons_switch_both_mappers_and_the_keys_steer_the_camera(wired, qtbot):
    window, worker, device = wired
    qtbot.mouseClick(window.pad.mode_buttons["camera"], Qt.MouseButton.LeftButton)
    assert window.hub.joystick.mode == "camera" and window.hub.keyboard.mode == "camera"
    assert window.mode_actions["camera"].isChecked()
    qtbot.waitUntil(lambda: window.video.overlay.mode == "camera", timeout=WAIT_MS)
    qtbot.keyPress(window, Qt.Key.Key_Up)  # view up (refreshed at 25 Hz while held)

    def steering() -> list:
        return [c for c in worker.commands if isinstance(c, cmd.SetConfigurationVelocity)]

    qtbot.waitUntil(lambda: bool(steering()), timeout=WAIT_MS)  # a fresh snapshot may lag
    sent = steering()
    assert np.any(np.asarray(sent[-1].cdot)[2])  # the distal section steers the view
    qtbot.keyRelease(window, Qt.Key.Key_Up)
    assert isinstance(worker.commands[-1], cmd.StopMotion)
    window.mode_actions["platform"].trigger()
    assert window.hub.mode == "platform" and window.pad.mode_buttons["platform"].isChecked()
    device.set_button(7, True)  # mode_next on the joystick: platform -> retract
    qtbot.waitUntil(lambda: window.pad.mode_buttons["retract"].isChecked(), timeout=WAIT_MS)
    assert window.hub.keyboard.mode == "retract"
    device.set_button(7, False)
    window.set_mode("section")
    assert window.hub.mode == "section"
    window.set_mode("sideways")  # refused with the allowed modes, mode kept
    assert window.hub.mode == "section"
    assert "allowed" in window.statusBar().currentMessage()


def test_sim_endoscope_camera_renders_the_tip_view(wired, qtbot):
    window, _, _ = wired
    assert window.set_camera("sim:turbine")
    qtbot.waitUntil(lambda: window.video.current_frame() is not None, timeout=WAIT_MS)
    frame = window.video.current_frame()
    assert frame.image.shape == (720, 1280, 3)
    assert float(frame.image.std()) > 10.0, "a rendered scene, not a blank frame"
    assert "turbine" in window.camera.description
    assert window.camera_actions["sim:turbine"].isChecked()
    assert window.settings.value("camera/spec") == "sim:turbine"
    assert window.camera.scene is not None
    assert window.captures.scene is window.camera.scene  # one scene: rendered, turned, named
    console = window.survey.console
    console.connect_tool("sim")  # the simulated turning tool turns that same scene
    try:
        assert console.tool.spool.scene is window.camera.scene
    finally:
        console.disconnect_tool()
    assert not window.set_camera("sim:nowhere")  # refused, old camera kept
    assert "turbine" in window.camera.description


def test_video_poll_shows_each_new_frame_once_between_ticks(wired, qtbot):
    """The video has its own poll: a new frame is shown without waiting for the GUI tick,
    a frame already shown is not painted again, and a frozen view keeps its picture."""
    window, _, _ = wired
    window.timer.stop()  # no poll, no GUI tick: only the calls below show frames
    window.set_camera("test:320x180@30")
    qtbot.waitUntil(lambda: window.camera.latest() is not None, timeout=WAIT_MS)
    shown = window.video.frames_shown
    assert window.show_new_frame()
    first = window.video.current_frame()
    assert window.video.frames_shown == shown + 1 and first is not None
    if window.camera.latest().seq == first.seq:
        assert not window.show_new_frame(), "the same frame is not shown twice"
        assert window.video.frames_shown == shown + 1
    qtbot.waitUntil(lambda: window.camera.latest().seq > first.seq, timeout=WAIT_MS)
    window.video.set_frozen(True)
    assert not window.show_new_frame() and window.video.current_frame() is first
    window.video.set_frozen(False)
    assert window.show_new_frame() and window.video.current_frame().seq > first.seq
    window.timer.start()  # and the window's poll shows them on its own
    seen = window.video.frames_shown
    qtbot.waitUntil(lambda: window.video.frames_shown >= seen + 3, timeout=WAIT_MS)


def test_inspection_capture_uses_the_session_naming(wired, qtbot, monkeypatch):
    window, _, _ = wired
    window.set_camera("test:320x180@30")
    qtbot.waitUntil(lambda: window.video.current_frame() is not None, timeout=WAIT_MS)
    panel = window.inspection.panel
    session = panel.store.create(SessionInfo("ESN-700-123", "HPC", stage="3", blade=17))
    panel.set_session(session)
    assert window.act_report.isEnabled()
    stem = session.stem()
    window.capture()
    cap = window.last_capture
    assert cap.image_path.parent == session.folder and cap.image_path.exists()
    assert cap.image_path.name.startswith(stem) and cap.sidecar_path.exists()
    assert len(session.captures) == 1 and panel.captures.count() == 1
    assert window.strip.count() >= 1
    seen = []

    def fake_annotate(parent, path, sess):
        seen.append((path, sess))
        return True

    monkeypatch.setattr("ppcm_gui.widgets.window_operations.annotate_capture", fake_annotate)
    window.strip.annotateRequested.emit(str(cap.image_path))
    assert seen == [(cap.image_path, session)]
    job = window.write_report()  # in the background now
    assert job is not None and job.join(30) and not job.error
    assert job.result.exists()
