"""The operator console (pytest-qt, offscreen): geometry, buffers, teleop, window behaviour.

Window tests on the real simulator + control worker use generous ``waitUntil`` timeouts so they
hold on a loaded 2-core machine; the fake-worker tests check what the real loop cannot be made
to do on demand (exact overload display, exact banner text).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PySide6.QtCore import QEvent, Qt
from PySide6.QtGui import QFocusEvent

from ppcm_gui.console.rates import RateLimits
from ppcm_gui.core import commands as cmd
from ppcm_gui.core.config import load_config
from ppcm_gui.core.snapshot import SafeStop, SafeStopCause
from ppcm_gui.core.station import StationFault
from ppcm_gui.widgets.endoscope import levels_for
from ppcm_gui.widgets.geometry import displayed_angle, up_in_image
from ppcm_gui.widgets.ring import RingBuffer
from ppcm_gui.widgets.teleop import (
    Demand,
    HeldActions,
    TeleopDriver,
    combine,
    velocity_command,
)
from ppcm_gui.widgets.tensions import tension_state

WAIT_MS = 60000  # a condition's limit, not a duration: a GUI on a busy host gets little CPU
CONFIG = load_config(use_user_file=False)

# ---------------------------------------------------------------------------- pure geometry


def rotation_from(q: tuple[float, float, float, float]) -> np.ndarray:
    w, x, y, z = np.asarray(q) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


quaternions = st.tuples(*[st.floats(-1, 1) for _ in range(4)]).filter(
    lambda q: np.linalg.norm(q) > 0.1
)


@settings(max_examples=200, deadline=None)
@given(q=quaternions, pos=st.tuples(*[st.floats(-100, 100) for _ in range(3)]))
def test_up_indicator_matches_a_pinhole_projection(q, pos):
    """A point nudged "up" from a point on the view axis moves, in the image, toward 'up'."""
    pose = np.eye(4)
    pose[:3, :3] = rotation_from(q)
    pose[:3, 3] = pos
    angle = up_in_image(pose)
    r, o = pose[:3, :3], pose[:3, 3]
    ahead = o + 50.0 * r[:, 2]

    def pixel(p):  # pinhole, image x right, image y down (= camera +y)
        pc = r.T @ (p - o)
        return np.array([pc[0] / pc[2], pc[1] / pc[2]])

    d = pixel(ahead + 1e-3 * np.array([0.0, 1.0, 0.0])) - pixel(ahead)
    if angle is None:
        assert abs(r[1, 2]) > math.cos(math.radians(5.0)) - 1e-9
        return
    expected = math.atan2(-d[1], d[0])  # counter-clockwise on screen
    assert math.remainder(angle - expected, 2 * math.pi) == pytest.approx(0.0, abs=1e-5)


@settings(max_examples=50, deadline=None)
@given(a=st.floats(-math.pi, math.pi), rot=st.sampled_from([0, 90, 180, 270]))
def test_displayed_angle_follows_a_clockwise_picture_rotation(a, rot):
    v = np.array([math.cos(a), math.sin(a)])
    t = math.radians(-rot)  # clockwise on screen
    rotated = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]]) @ v
    got = displayed_angle(a, rot)
    assert math.cos(got) == pytest.approx(rotated[0], abs=1e-9)
    assert math.sin(got) == pytest.approx(rotated[1], abs=1e-9)


def test_up_in_image_rejects_bad_input():
    with pytest.raises(ValueError, match="shape"):
        up_in_image(np.eye(3))
    with pytest.raises(ValueError, match="up vector"):
        up_in_image(np.eye(4), (0.0, 0.0, 0.0))


def test_overlay_is_drawn_once_per_change_and_shows_the_new_state(qtbot):
    """The overlay over the video is cached: a frame repaint reuses the drawn picture, a
    state change draws it anew and the new text is what appears."""
    from ppcm_gui.widgets.endoscope import EndoscopeView

    view = EndoscopeView()
    qtbot.addWidget(view)
    view.resize(640, 400)
    view.show()
    view.show_state(2, None, None, mode="section")
    first = view.overlay.grab().toImage()
    cache = view.overlay._cache
    assert cache is not None
    view.overlay.repaint()  # what every new frame causes
    assert view.overlay._cache is cache, "no state change: the drawn overlay is reused"
    view.show_state(0, None, None, mode="camera")  # another section and mode
    assert view.overlay._cache is None
    second = view.overlay.grab().toImage()
    assert view.overlay._cache is not None and view.overlay._cache is not cache
    assert second != first, "the new section and mode are drawn"
    view.show_state(0, None, None, mode="camera")  # the same again: nothing redrawn
    assert view.overlay._cache is not None


@given(b=st.floats(-100, 100), c=st.floats(0.25, 3.0), v=st.floats(0, 255))
@settings(max_examples=50, deadline=None)
def test_levels_realise_brightness_and_contrast(b, c, v):
    lo, hi = levels_for(b, c)
    shown = (v - lo) / (hi - lo) * 255.0
    assert shown == pytest.approx(c * (v - 128.0) + 128.0 + b, abs=1e-6)


@settings(max_examples=60, deadline=None)
@given(
    cap=st.integers(1, 40),
    chunks=st.lists(st.integers(0, 60), max_size=12),
    n=st.integers(0, 50),
)
def test_ring_buffer_matches_a_plain_list(cap, chunks, n):
    ring, ref, counter = RingBuffer(cap, 2), [], 0
    for k in chunks:
        t = np.arange(counter, counter + k, dtype=float)
        ring.extend(t, np.stack([t, -t], axis=1))
        ref.extend(t.tolist())
        counter += k
        expect = ref[-cap:]
        tt, vv = ring.last()
        assert tt.tolist() == expect and vv[1].tolist() == [-x for x in expect]
        assert len(ring) == len(expect)
        tn, _ = ring.last(n)
        assert tn.tolist() == (expect[-n:] if n else [])
        ts, _ = ring.since(counter - 5)
        assert ts.tolist() == [x for x in expect if x >= counter - 5]


def test_tension_states():
    assert tension_state(70.0, 0.5, 65.0) == "overload"
    assert tension_state(60.0, 0.5, 65.0) == "high"
    assert tension_state(0.2, 0.5, 65.0) == "slack"
    assert tension_state(5.0, 0.5, 65.0) == "ok"
    assert tension_state(math.nan, 0.5, 65.0) == "invalid"


# ---------------------------------------------------------------------------- teleop logic


def test_opposite_keys_cancel_and_demands_combine_clipped():
    keys = HeldActions("k")
    keys.press("kappa+")
    keys.press("kappa-")
    keys.press("phi+")
    assert keys.demand() == Demand(0.0, 1.0, 0.0)
    assert combine([Demand(1, 0, 0), Demand(1, -1, 0)]) == Demand(1.0, -1.0, 0.0)
    with pytest.raises(ValueError, match="'jump'"):
        keys.press("jump")


@settings(max_examples=50, deadline=None)
@given(
    d=st.tuples(*[st.floats(-3, 3) for _ in range(3)]),
    speed=st.floats(0.01, 1.0),
    section=st.sampled_from([0, 1, 2]),
)
def test_velocity_never_exceeds_the_configured_rate_limits(d, speed, section):
    config = CONFIG
    limits = RateLimits.from_control(config.control)
    c = velocity_command(section, Demand(*d), limits, speed)
    assert c.section == section
    assert abs(c.kappa_dot) <= config.control.kappa_rate_max_per_mm_s * speed + 1e-15
    assert abs(c.phi_dot) <= math.radians(config.control.phi_rate_max_deg_s) * speed + 1e-12
    assert abs(c.s_dot) <= config.control.s_rate_max_mm_s * speed + 1e-12
    assert math.copysign(1, c.kappa_dot) == math.copysign(1, d[0]) or c.kappa_dot == 0


def test_velocity_command_bad_values(config):
    limits = RateLimits.from_control(config.control)
    with pytest.raises(ValueError, match="section 3"):
        velocity_command(3, Demand(), limits, 0.5)
    with pytest.raises(ValueError, match="speed 0"):
        velocity_command(0, Demand(), limits, 0.0)


def test_driver_refreshes_while_held_and_stops_at_once(qtbot, config):
    sent: list = []
    driver = TeleopDriver(sent.append, RateLimits.from_control(config.control))
    keys = HeldActions("k")
    driver.add_device(keys)
    keys.press("kappa+")
    driver.update()
    assert isinstance(sent[-1], cmd.SetSectionVelocity) and sent[-1].kappa_dot > 0
    start = len(sent)
    import time

    t0 = time.perf_counter()
    qtbot.waitUntil(lambda: len(sent) - start >= 10, timeout=WAIT_MS)
    rate = (len(sent) - start) / (time.perf_counter() - t0)
    assert rate >= 15.0, f"refresh rate {rate:.1f} Hz"  # 25 Hz nominal, slack for a loaded CI
    keys.release("kappa+")
    driver.update()
    assert isinstance(sent[-1], cmd.StopMotion)
    n = len(sent)
    qtbot.wait(120)
    assert len(sent) == n, "nothing is sent while idle"
    driver.shutdown()


def test_a_joystick_plugs_in_as_an_input_device(qtbot):
    from ppcm_gui.console.mapping import parse_mapping
    from ppcm_gui.devices.joystick import FakeInputDevice
    from ppcm_gui.widgets.teleop import MappedJoystickInput

    mapping = parse_mapping(
        'name = "t"\nmatch = []\ndeadman_button = 4\n'
        "[axes.bend]\naxis = 1\ninvert = true\ndead_zone = 0.1\n"
        "[axes.rotate]\naxis = 0\ndead_zone = 0.1\n"
    )
    stick = FakeInputDevice()
    joystick = MappedJoystickInput(stick.poll, mapping)
    sent: list = []
    driver = TeleopDriver(sent.append, RateLimits.from_control(CONFIG.control))
    driver.add_device(joystick)
    stick.set_axis(1, -1.0)  # full forward, inverted -> bend +
    driver.update()
    assert sent == [], "no motion without the dead-man button"
    stick.set_button(4, True)
    driver.update()
    assert isinstance(sent[-1], cmd.SetSectionVelocity) and sent[-1].kappa_dot > 0
    driver.stop_all()  # focus loss while deflected
    assert isinstance(sent[-1], cmd.StopMotion)
    driver.update()
    assert isinstance(sent[-1], cmd.StopMotion), "a held stick must not resume by itself"
    stick.set_axis(1, 0.0)
    driver.update()
    stick.set_axis(1, -1.0)
    driver.update()
    assert isinstance(sent[-1], cmd.SetSectionVelocity)
    stick.set_connected(False)
    driver.update()
    assert isinstance(sent[-1], cmd.StopMotion)
    driver.shutdown()


def test_bridge_emits_edges_once_and_refuses_without_a_worker(qtbot):
    from ppcm_gui.widgets.bridge import WorkerBridge
    from tests.conftest import FakeWorker

    bridge = WorkerBridge()
    assert bridge.send(cmd.StopMotion()) is False and bridge.dropped_commands == 1
    assert bridge.poll() == []
    worker = FakeWorker(CONFIG)
    worker.start()
    bridge.attach(worker)
    edges, deaths = [], []
    bridge.safeStopChanged.connect(edges.append)
    bridge.workerDied.connect(lambda: deaths.append(1))
    try:
        qtbot.waitUntil(lambda: bool(bridge.poll()) or bridge.latest is not None, timeout=WAIT_MS)
        assert bridge.send(cmd.EmergencyStop("test")) is True
        qtbot.waitUntil(lambda: bridge.poll() is not None and len(edges) == 1, timeout=WAIT_MS)
        assert edges[0].cause is SafeStopCause.EMERGENCY_STOP and edges[0].detail == "test"
        for _ in range(5):
            qtbot.wait(30)
            bridge.poll()
        assert len(edges) == 1, "a latched safe stop is reported once"
        bridge.send(cmd.AcknowledgeSafeStop())
        qtbot.waitUntil(lambda: bridge.poll() is not None and len(edges) == 2, timeout=WAIT_MS)
        assert edges[1] is None
    finally:
        worker.stop()
    bridge.poll()
    bridge.poll()
    assert deaths == [1]
    assert bridge.detach() is worker and not bridge.attached


# ---------------------------------------------------------------------------- fake-worker window


def latest(console):
    return console.bridge.latest


class TestFakeWindow:
    """Window behaviour on a fake worker (one window for the class)."""

    def test_fake_window_shows_overload_and_slack(self, fake_console, qtbot):
        w = fake_console.window
        worker = fake_console.workers[-1]
        worker.tension = np.array([5, 5, 5, 5, 70.0, 5, 5, 0.1, 5])
        qtbot.waitUntil(lambda: w.tensions.states()[4] == "overload", timeout=WAIT_MS)
        assert w.tensions.states()[7] == "slack"
        assert "OVER" in w.tensions.readouts[4].text()
        assert "SLACK" in w.tensions.readouts[7].text()
        assert len(w.tensions.ring) > 0 and w.tensions.updates > 0

    def test_fake_window_safe_stop_banner_needs_acknowledgement(self, fake_console, qtbot):
        w = fake_console.window
        worker = fake_console.workers[-1]
        worker.safe_stop = SafeStop(SafeStopCause.TENSION_CEILING, "tendon 5 at 71.2 N", 0.0)
        qtbot.waitUntil(lambda: w.banner.isVisible(), timeout=WAIT_MS)
        assert "tension above ceiling" in w.banner.text.text()
        assert "tendon 5 at 71.2 N" in w.banner.text.text()
        qtbot.mouseClick(w.banner.button, Qt.MouseButton.LeftButton)
        assert any(isinstance(c, cmd.AcknowledgeSafeStop) for c in worker.commands)
        qtbot.waitUntil(lambda: not w.banner.isVisible(), timeout=WAIT_MS)

    def test_fake_window_focus_loss_stops_motion(self, fake_console, qtbot):
        w = fake_console.window
        worker = fake_console.workers[-1]
        qtbot.keyPress(w, Qt.Key.Key_D)
        assert isinstance(worker.commands[-1], cmd.SetSectionVelocity)
        qtbot.waitUntil(lambda: worker.cdot.any(), timeout=WAIT_MS)
        from PySide6.QtWidgets import QApplication

        QApplication.sendEvent(w, QEvent(QEvent.Type.WindowDeactivate))
        assert isinstance(worker.commands[-1], cmd.StopMotion)
        n = len(worker.commands)
        qtbot.wait(150)
        assert not any(isinstance(c, cmd.SetSectionVelocity) for c in worker.commands[n:])
        w.focusOutEvent(QFocusEvent(QEvent.Type.FocusOut))

    def test_fake_window_pad_press_and_hold(self, fake_console, qtbot):
        w = fake_console.window
        worker = fake_console.workers[-1]
        qtbot.mouseClick(w.pad.section_buttons[1], Qt.MouseButton.LeftButton)
        assert w.teleop.section == 1 and w.sections.cards[1].selected
        button = w.pad.buttons["s+"]
        qtbot.mousePress(button, Qt.MouseButton.LeftButton)
        qtbot.waitUntil(
            lambda: sum(isinstance(c, cmd.SetSectionVelocity) for c in worker.commands) >= 3,
            timeout=WAIT_MS,
        )
        last = [c for c in worker.commands if isinstance(c, cmd.SetSectionVelocity)][-1]
        assert last.section == 1 and last.s_dot > 0 and last.kappa_dot == 0
        qtbot.mouseRelease(button, Qt.MouseButton.LeftButton)
        assert isinstance(worker.commands[-1], cmd.StopMotion)

    def test_fake_window_station_fault_in_status_bar(self, fake_console, qtbot):
        w = fake_console.window
        fake_console.workers[-1].faults = StationFault.PRESSURE_LOW
        qtbot.waitUntil(lambda: "pressure low" in w.status.faults.text(), timeout=WAIT_MS)

    def test_stale_snapshots_are_flagged(self, fake_console, qtbot):
        w = fake_console.window
        worker = fake_console.workers[-1]
        qtbot.waitUntil(lambda: latest(fake_console) is not None, timeout=WAIT_MS)
        worker.stop()
        try:
            # the loss is shown: disconnected, banner, live panels greyed (issue 13)
            qtbot.waitUntil(w.control_loss_banner.isVisible, timeout=WAIT_MS)
            link = w.status.link.text().lower()
            assert any(x in link for x in ("control loop stopped", "no data", "lost", "stopped")), (
                link
            )
            assert w.act_connect.text() == "Disconnected"
            assert w.control_loss_banner.isVisible() and not w.grippers.isEnabled()
        finally:
            w.act_connect.trigger()  # connect again: the dead worker is replaced
        assert fake_console.session.connected and fake_console.workers[-1] is not worker
        assert not w.control_loss_banner.isVisible() and w.grippers.isEnabled()

    def test_calibration_dialog_shows_progress_and_cancels(self, fake_console, qtbot):
        w = fake_console.window
        worker = fake_console.workers[-1]
        w.act_calibrate.trigger()
        assert isinstance(worker.commands[-1], cmd.StartCalibration)
        qtbot.waitUntil(
            lambda: w.calibration.dialog is not None and w.calibration.dialog.value() > 0,
            timeout=WAIT_MS,
        )
        from PySide6.QtWidgets import QPushButton

        (cancel,) = w.calibration.dialog.findChildren(QPushButton)
        qtbot.mouseClick(cancel, Qt.MouseButton.LeftButton)
        assert isinstance(worker.commands[-1], cmd.CancelCalibration)
        qtbot.waitUntil(lambda: w.calibration.dialog is None, timeout=WAIT_MS)
        assert "cancelled" in w.status.calibration.text()

    def test_freeze_holds_the_frame_and_capture_saves_it_untouched(self, fake_console, qtbot):
        w = fake_console.window
        qtbot.waitUntil(lambda: w.video.current_frame() is not None, timeout=WAIT_MS)
        w.video.set_brightness_contrast(60.0, 2.0)  # display only
        qtbot.keyClick(w, Qt.Key.Key_F)
        assert w.video.frozen and w.act_freeze.isChecked()
        held = w.video.current_frame()
        camera_seq = fake_console.camera.latest().seq
        qtbot.waitUntil(lambda: fake_console.camera.latest().seq > camera_seq + 2, timeout=WAIT_MS)
        assert w.video.current_frame() is held
        w.capture()
        back = cv2.imread(str(w.last_capture.image_path))
        np.testing.assert_array_equal(back[:, :, ::-1], held.image)
        meta = json.loads(w.last_capture.sidecar_path.read_text())
        assert meta["frame_seq"] == held.seq and meta["display"]["frozen"] is True
        qtbot.keyClick(w, Qt.Key.Key_F)
        qtbot.waitUntil(lambda: w.video.current_frame().seq > held.seq, timeout=WAIT_MS)

    def test_record_telemetry_writes_control_rate_csv(self, fake_console, qtbot):
        w = fake_console.window
        w.act_record.trigger()
        assert w.recorder is not None
        qtbot.waitUntil(lambda: w.recorder.rows >= 500, timeout=WAIT_MS)
        w.act_record.trigger()
        assert w.recorder is None
        (path,) = (fake_console.window.capture_dir / "telemetry").glob("*.csv")
        from ppcm_gui.control.telemetry import columns, read_telemetry

        data = read_telemetry(path)  # the one telemetry format (w11)
        dt = np.diff(data["t_s"])
        assert list(data) == columns() and np.median(dt) == pytest.approx(1 / 500, rel=0.05)

    def test_telemetry_on_a_full_disk_stops_recording_and_says_so(self, fake_console, qtbot):
        import errno

        w = fake_console.window
        w.act_record.trigger()
        rec = w.recorder
        qtbot.waitUntil(lambda: rec.rows >= 50, timeout=WAIT_MS)

        def full(fd, data):
            raise OSError(errno.ENOSPC, "No space left on device")

        rec._file._write = full  # the disk fills while recording (w11: the one writer's)
        qtbot.waitUntil(lambda: w.recorder is None, timeout=WAIT_MS)
        assert not w.act_record.isChecked()
        msg = w.statusBar().currentMessage()
        assert msg.startswith("telemetry recording stopped: write failed") and "rows saved" in msg
        assert rec.path.exists() and rec.path.read_text().count("\n") == rec.rows + 1
        rec.path.unlink()

    def test_three_d_view_falls_back_with_a_note_offscreen(self, fake_console):
        from ppcm_gui.widgets.view3d import View3D

        view = fake_console.window.view3d.findChild(View3D)
        assert view is not None and not view.available
        assert "offscreen" in view.note.text() or "OpenGL" in view.note.text()
        assert "3-D view" in fake_console.window.arcs.note.text()  # the arcs point to it

    def test_disconnect_and_reconnect(self, fake_console, qtbot):
        w = fake_console.window
        first = fake_console.workers[-1]
        n = len(fake_console.workers)
        w.act_connect.trigger()  # currently connected -> disconnect
        assert first.stopped and not fake_console.session.connected
        assert "disconnected" in w.status.backend.text()
        w.act_connect.trigger()
        assert fake_console.session.connected and len(fake_console.workers) == n + 1
        qtbot.waitUntil(lambda: latest(fake_console) is not None, timeout=WAIT_MS)


def test_settings_persist_between_sessions(qapp_theme, qtbot, config, tmp_path, settings_path):
    from ppcm_gui.app import Console, ConsoleOptions
    from ppcm_gui.devices.camera_pattern import TestPatternSource
    from tests.conftest import FakeHandle, FakeWorker, simple_shape

    def build():
        c = Console(
            config,
            ConsoleOptions(settings_path=settings_path, capture_dir=tmp_path),
            open_station=lambda *a, **k: FakeHandle(),
            make_worker=lambda cfg, st, **k: FakeWorker(cfg),
            shape_fn=simple_shape,
            camera_source=TestPatternSource(64, 48, 30),
        )
        qtbot.addWidget(c.window)
        return c

    first = build()
    first.window.teleop.set_section(0)
    first.window.video.set_rotation(90)
    first.window.tensions.set_window(30)
    first.window.resize(701, 555)
    first.window.close()
    second = build()
    try:
        assert second.window.teleop.section == 0
        assert second.window.sections.cards[0].selected
        assert second.window.video.rotation == 90
        assert second.window.tensions.window_s == 30
        assert second.window.size().width() == 701
    finally:
        second.window.close()


# ---------------------------------------------------------------------------- simulator window


def sent_commands(console) -> list:
    return console.sent


@pytest.fixture(scope="class")
def shared_sim_console(qapp_theme, tmp_path_factory):
    """One console on the real simulator + control worker for the sim tests of this module;
    the closing test runs last and checks the teardown."""
    from ppcm_gui.app import Console, ConsoleOptions
    from ppcm_gui.devices.camera_pattern import TestPatternSource

    tmp = tmp_path_factory.mktemp("sim_console")
    before = set(threading.enumerate())
    console = Console(
        CONFIG,
        # free space: these tests bend sections, which a scene's port does not allow yet
        ConsoleOptions(settings_path=tmp / "settings.ini", capture_dir=tmp / "caps", scene="none"),
        camera_source=TestPatternSource(640, 360, 30),
    )
    console.threads_before = before
    console.sent = []
    console.bridge.commandSent.connect(console.sent.append)
    console.window.show()
    yield console
    console.window.close()
    console.shutdown()


@pytest.fixture
def sim_console(shared_sim_console, qtbot):
    c = shared_sim_console
    if c.session.connected:
        qtbot.waitUntil(lambda: latest(c) is not None, timeout=WAIT_MS)
        clear_spurious_safe_stop(c, qtbot)
    return c


def clear_spurious_safe_stop(console, qtbot) -> None:
    """On a loaded 2-core CI box the simulated link can miss its 0.1 s heartbeat; that safe stop
    is the loop doing its job, not the GUI under test, so acknowledge it and go on."""
    for _ in range(5):
        snap = latest(console)
        if snap is None or snap.safe_stop is None:
            return
        console.window.acknowledge()
        qtbot.wait(300)


def sim_action(window, text: str):
    found = [a for a in window.sim_menu.actions() if a.text() == text]
    assert window.sim_menu.isEnabled() and found, text
    return found[0]


class TestSimulatorWindow:
    """The window on the real simulator and control worker; closing runs last."""

    def test_sim_motion_key_bends_the_selected_section_and_release_stops(self, sim_console, qtbot):
        w = sim_console.window
        assert "simulator" in latest(sim_console).backend
        w.teleop.set_speed(1.0)
        qtbot.keyClick(w, Qt.Key.Key_3)
        assert w.teleop.section == 2
        clear_spurious_safe_stop(sim_console, qtbot)
        k0 = float(latest(sim_console).configuration[2, 0])
        qtbot.keyPress(w, Qt.Key.Key_W)

        def bent() -> bool:
            snap = latest(sim_console)
            if snap.safe_stop is not None and snap.safe_stop.cause is SafeStopCause.LINK_LOST:
                qtbot.keyRelease(w, Qt.Key.Key_W)
                clear_spurious_safe_stop(sim_console, qtbot)
                qtbot.keyPress(w, Qt.Key.Key_W)
            return float(latest(sim_console).configuration[2, 0]) > k0 + 0.002

        qtbot.waitUntil(bent, timeout=WAIT_MS)
        assert any(isinstance(c, cmd.SetSectionVelocity) for c in sent_commands(sim_console))
        assert len(w.tensions.ring) > 100 and len(w.sections.ring) > 100
        assert w.arcs.updates > 0
        qtbot.keyRelease(w, Qt.Key.Key_W)
        assert isinstance(sent_commands(sim_console)[-1], cmd.StopMotion)
        qtbot.wait(300)
        k1 = float(latest(sim_console).configuration[2, 0])
        qtbot.wait(700)
        k2 = float(latest(sim_console).configuration[2, 0])
        # held at full speed it would move 0.007 /mm in 0.7 s
        assert abs(k2 - k1) < 0.0015, (k1, k2)

    def test_sim_emergency_stop_shows_banner_and_acknowledge_clears(self, sim_console, qtbot):
        w = sim_console.window
        clear_spurious_safe_stop(sim_console, qtbot)
        qtbot.keyClick(w, Qt.Key.Key_Space)
        assert isinstance(sent_commands(sim_console)[-1], cmd.EmergencyStop)
        qtbot.waitUntil(lambda: w.banner.isVisible(), timeout=WAIT_MS)
        qtbot.waitUntil(lambda: "SAFE STOP" in w.status.faults.text(), timeout=WAIT_MS)
        assert latest(sim_console).safe_stop is not None
        qtbot.mouseClick(w.banner.button, Qt.MouseButton.LeftButton)
        assert isinstance(sent_commands(sim_console)[-1], cmd.AcknowledgeSafeStop)

        def cleared() -> bool:
            if w.banner.isVisible():
                clear_spurious_safe_stop(sim_console, qtbot)
            return not w.banner.isVisible()

        qtbot.waitUntil(cleared, timeout=WAIT_MS)

    def test_sim_capture_writes_full_resolution_png_and_sidecar(self, sim_console, qtbot):
        w = sim_console.window
        qtbot.waitUntil(lambda: w.video.current_frame() is not None, timeout=WAIT_MS)
        qtbot.keyClick(w, Qt.Key.Key_S, Qt.KeyboardModifier.ControlModifier)
        qtbot.waitUntil(lambda: w.last_capture is not None, timeout=WAIT_MS)
        cap = w.last_capture
        img = cv2.imread(str(cap.image_path))
        assert img.shape == (360, 640, 3)  # the camera frame, not the scaled widget
        meta = json.loads(cap.sidecar_path.read_text())
        assert [s["name"] for s in meta["sections"]] == ["proximal", "middle", "distal"]
        assert len(meta["tendon_tension_n"]) == 9 and len(meta["tip_pose"]) == 4
        assert "simulator" in meta["backend"] and meta["grippers"]["a"] in ("OPEN", "CLOSED")
        assert w.strip.count() == 1
        # Return to the saved view: the stored configuration goes to the worker as a goal.
        assert w.go_to_view(cap.image_path)
        goal = sent_commands(sim_console)[-1]
        assert isinstance(goal, cmd.GoToConfiguration)
        stored = [
            [s["kappa_per_mm"], np.radians(s["phi_deg"]), s["s_mm"]] for s in meta["sections"]
        ]
        stored = np.array(stored)
        cfg = sim_console.window.config
        lo = [sec.s_min_mm for sec in cfg.sections]
        hi = [sec.s_max_mm for sec in cfg.sections]
        stored[:, 2] = np.clip(stored[:, 2], lo, hi)  # measured noise at a bound is clamped
        np.testing.assert_allclose(np.array(goal.configuration), stored, atol=1e-9)
        assert not w.go_to_view(cap.image_path.with_name("missing.png"))

    def test_sim_fault_injection_shows_in_status_bar(self, sim_console, qtbot):
        w = sim_console.window
        qtbot.waitUntil(lambda: w.status.faults.text() == "faults: none", timeout=WAIT_MS)
        sim_action(w, "Pressure loss").trigger()
        try:
            qtbot.waitUntil(lambda: "pressure" in w.status.faults.text().lower(), timeout=WAIT_MS)
        finally:
            sim_action(w, "Clear all injected faults").trigger()

    def test_sim_close_stops_worker_and_bus_without_dangling_threads(self, sim_console, qtbot):
        worker = sim_console.session.worker
        assert worker.is_alive()
        sim_console.window.close()
        assert not worker.is_alive()
        assert sim_console.session.handle is None
        qtbot.waitUntil(
            lambda: set(threading.enumerate()) <= sim_console.threads_before, timeout=WAIT_MS
        )
        assert not sim_console.session.connected


def test_screenshot_cli(tmp_path):
    out = tmp_path / "shot.png"
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "ppcm_gui.app",
            "--screenshot",
            str(out),
            "--after",
            "0.5",
            "--settings",
            str(tmp_path / "s.ini"),
            "--captures",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        env={**__import__("os").environ, "QT_QPA_PLATFORM": "offscreen"},
    )
    assert run.returncode == 0, run.stderr
    img = cv2.imread(str(out))
    assert img is not None and img.shape[0] > 400 and img.shape[1] > 600


def test_cli_rejects_bad_after(capsys):
    from ppcm_gui.app import main

    assert main(["--after", "-1"]) == 2
    assert "--after -1" in capsys.readouterr().err
