"""Measure mode in the main window: reachable (tool bar, View menu, M), marks on the frozen live
view, the sequence talks to the worker only through the bridge, results saved into a capture
sidecar and re-measurable from the pair; the undistortion toggle for the view and captures."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from test_measurement_stereo import _rendered_pair

from ppcm_gui.core import commands as cmd
from ppcm_gui.core.camera_model import FisheyeCamera, MountedCamera
from ppcm_gui.measurement.lens import LensChoice, choose_lens, raw_image_path
from ppcm_gui.measurement.measure import PointSet


@pytest.fixture
def measure(fake_console, monkeypatch):
    """The window's measure mode with a lens for the 320x180 test pattern."""
    mode = fake_console.window.measure
    lens = LensChoice(MountedCamera(FisheyeCamera.borescope(320, 180)), "test lens")
    monkeypatch.setattr(mode, "choose_lens", lambda size: lens)
    yield mode
    mode.cancel()
    mode.act_undistort.setChecked(False)
    fake_console.window.act_freeze.setChecked(False)


def test_measure_is_in_the_tool_bar_and_the_view_menu_with_a_shortcut(fake_console):
    w = fake_console.window
    act = w.measure.act_measure
    assert act in w.toolbar.actions()
    view = next(a.menu() for a in w.menuBar().actions() if a.text() == "&View")
    assert act in view.actions() and w.measure.act_undistort in view.actions()
    assert act.shortcut().toString() == "M"


def test_entering_freezes_view_a_and_take_view_b_moves_through_the_bridge(
    fake_console, measure, qtbot
):
    w = fake_console.window
    qtbot.waitUntil(lambda: w.camera.latest() is not None)
    measure.act_measure.trigger()
    assert w.video.frozen and measure.dock.isVisible()
    assert measure.image_a is not None and measure.image_a.shape[:2] == (180, 320)
    assert not measure.panel.take.isEnabled() or measure.panel.canvas.marks == []
    assert measure.take_view_b() is False  # no marks yet: told how many are needed
    assert "at least 2" in measure.panel.status.text()
    for uv in ((100.0, 80.0), (140.0, 90.0)):
        measure._clicked(*uv)
    worker = fake_console.workers[-1]
    n0 = len(worker.commands)
    assert measure.take_view_b()
    # The fake worker stands still: view A is averaged, then the baseline move goes down as a
    # GoToConfiguration, the only motion command measure mode has.
    qtbot.waitUntil(
        lambda: any(isinstance(c, cmd.GoToConfiguration) for c in worker.commands[n0:]),
        timeout=5000,
    )
    assert measure.acquisition is not None and measure.acquisition.busy
    assert measure.panel.cancel.isEnabled()
    # Teleoperation is locked while the sequence moves the robot: a held key sends nothing
    # (its velocity would override the GoToConfiguration), and the lock is shown.
    n1 = len(worker.commands)
    w.keys.press("kappa+")
    w.teleop.update()
    qtbot.wait(60)
    w.keys.release("kappa+")
    w.teleop.update()
    assert len(worker.commands) == n1 and w.teleop_ignored > 0
    assert "Teleoperation locked" in w.statusBar().currentMessage()
    qtbot.waitUntil(lambda: "inputs ignored" in measure.panel.status.text(), timeout=2000)
    measure.panel.cancel.click()
    assert not measure.acquisition.busy and "cancelled" in measure.acquisition.failure
    sent = worker.commands[n0:]
    assert isinstance(sent[-2], cmd.StopMotion) and isinstance(sent[-1], cmd.GoToConfiguration)
    velocity = (cmd.SetSectionVelocity, cmd.SetConfigurationVelocity)
    assert not any(isinstance(c, velocity) for c in sent)
    # The lock ends with the sequence: teleoperation moves the robot again.
    assert w.teleop_lock is None
    w.keys.press("kappa+")
    w.teleop.update()
    w.keys.release("kappa+")
    w.teleop.update()
    assert any(isinstance(c, velocity) for c in worker.commands[len(sent) + n0 :])


def test_a_result_is_shown_in_mm_saved_into_the_sidecar_and_re_measured(
    fake_console, measure, qtbot, tmp_path
):
    pair, uv_a, _, _ = _rendered_pair(1, 0.1)
    marks = np.stack([uv_a, uv_a + np.array([0.0, 40.0])])
    measure.image_a = pair.image_a
    measure.panel.canvas.set_image(pair.image_a)
    measure.panel.canvas.marks[:] = [tuple(m) for m in marks]
    measure.points = PointSet.mark(pair, marks)
    res = measure.remeasure()
    assert res is not None and res.unit == "mm"
    text = measure.panel.result.text()
    assert f"{res.value:.2f} ± {res.plus_minus:.2f} mm" in text and "accuracy index" in text
    assert measure.panel.canvas.overlay  # drawn on the annotation view
    png = measure.save()
    assert png is not None and png.exists()
    side = json.loads(png.with_suffix(".json").read_text())
    entry = side["measurement"]
    assert entry["results"][0]["value"] == pytest.approx(res.value)
    pair_path = png.parent / entry["pair"]
    assert pair_path.exists()
    # Later, from the saved pair and without the robot: the same marks give the same result.
    assert measure.open_pair(pair_path)
    for m in marks:
        measure._clicked(*m)
    again = measure.result
    assert again is not None and again.value == pytest.approx(res.value, rel=1e-6)


def test_undistortion_toggle_shows_and_captures_undistorted_and_keeps_the_raw(
    fake_console, measure, qtbot
):
    w = fake_console.window
    qtbot.waitUntil(lambda: w.camera.latest() is not None)
    measure.act_undistort.setChecked(True)
    assert measure.undistort is not None
    raw = w.camera.latest()
    shown = measure.live_frame(raw)
    assert shown is not raw and shown.seq == raw.seq
    assert not np.array_equal(shown.image, raw.image)
    assert measure.raw_image(shown) is raw.image
    qtbot.waitUntil(lambda: w.video.current_frame() is not None)
    qtbot.waitUntil(lambda: w.video.current_frame() is measure.live_frame(w.camera.latest()))
    w.capture()
    cap = w.last_capture
    side = json.loads(cap.sidecar_path.read_text())
    assert side["undistortion"]["undistorted"] is True
    raw_path = raw_image_path(cap.image_path, side)
    assert raw_path.exists() and raw_path != cap.image_path
    measure.act_undistort.setChecked(False)
    w.capture()
    side = json.loads(w.last_capture.sidecar_path.read_text())
    assert side["undistortion"] == {"undistorted": False}


def test_choose_lens_prefers_the_store_and_refuses_an_uncalibrated_camera(tmp_path):
    assert not choose_lens(tmp_path, "0", (640, 480)).ok
    sim = choose_lens(tmp_path, "sim:turbine", (1280, 720))
    assert sim.ok and "no calibration stored" in sim.source
    from ppcm_gui.measurement import calibration_store
    from ppcm_gui.measurement.calibration import Board, CalibrationResult

    lens = FisheyeCamera.borescope(640, 480, fov_deg=100.0)
    calibration_store.save(tmp_path, CalibrationResult(lens, 0.2, (0.2,), 1, Board(), "0", ""))
    got = choose_lens(tmp_path, "0", (640, 480))
    assert got.ok and "calibration" in got.source
    np.testing.assert_allclose(got.lens.K, lens.K)


def test_the_emergency_stop_ends_the_sequence_without_a_return_move(fake_console, measure, qtbot):
    w = fake_console.window
    qtbot.waitUntil(lambda: w.camera.latest() is not None)
    measure.act_measure.trigger()
    for uv in ((100.0, 80.0), (140.0, 90.0)):
        measure._clicked(*uv)
    worker = fake_console.workers[-1]
    n0 = len(worker.commands)
    assert measure.take_view_b()
    qtbot.waitUntil(
        lambda: any(isinstance(c, cmd.GoToConfiguration) for c in worker.commands[n0:]),
        timeout=5000,
    )
    w.estop_button.click()
    assert not measure.acquisition.busy
    sent = worker.commands[n0:]
    assert sum(isinstance(c, cmd.GoToConfiguration) for c in sent) == 1  # the move, no return
    assert any(isinstance(c, cmd.EmergencyStop) for c in sent)
    assert isinstance(sent[-1], cmd.StopMotion | cmd.EmergencyStop)


def _three_view_set():
    """A rendered pair and a third view 2 mm across its baseline (view A shared)."""
    from test_measurement_stereo import _compressor

    from ppcm_gui.measurement.stereo import StereoPair

    pair, uv_a, _, _ = _rendered_pair(1, 0.1)
    _, r = _compressor()
    pose_c = pair.pose_a.copy()
    pose_c[:3, 3] += 2.0 * pair.pose_a[:3, 1]
    c = StereoPair(pair.image_a, r.render(pose_c, index=2), pair.pose_a, pose_c, pair.camera,
                   pair.motion_cov)  # fmt: skip
    return (pair, c), uv_a


def test_a_three_view_result_is_saved_and_re_measured_from_its_file(
    fake_console, measure, qtbot, tmp_path
):
    """A result of views B and C (what the sequence gives when the pair was not enough):
    saved as the schema-2 file with both views, the sidecar lists both baselines, and the
    file re-opened re-measures identically with both views."""
    from ppcm_gui.measurement.multiview import MultiPointSet

    views, uv_a = _three_view_set()
    marks = np.stack([uv_a, uv_a + np.array([0.0, 40.0])])
    measure.image_a = views[0].image_a
    measure.panel.canvas.set_image(views[0].image_a)
    measure.panel.canvas.marks[:] = [tuple(m) for m in marks]
    measure.points = MultiPointSet.mark(views, marks)
    res = measure.remeasure()
    assert res is not None and res.unit == "mm"
    png = measure.save()
    assert png is not None
    entry = json.loads(png.with_suffix(".json").read_text())["measurement"]
    assert len(entry["views"]) == 2
    pair_path = png.parent / entry["pair"]
    assert json.loads(pair_path.read_text())["schema_version"] == 2
    assert measure.open_pair(pair_path)
    assert isinstance(measure.points, MultiPointSet) and measure.points.m == 2
    for m in marks:
        measure._clicked(*m)
    again = measure.result
    assert again is not None and again.value == pytest.approx(res.value, rel=1e-6)


def test_the_sequence_matches_on_the_measure_worker_thread(fake_console, measure, qtbot):
    """Take view B hands the sequence measure mode's executor: its jobs run off the GUI
    thread (the result is collected by the GUI timer's update)."""
    import threading

    w = fake_console.window
    qtbot.waitUntil(lambda: w.camera.latest() is not None)
    measure.act_measure.trigger()
    for uv in ((100.0, 80.0), (140.0, 90.0)):
        measure._clicked(*uv)
    assert measure.take_view_b()
    assert measure.acquisition is not None
    assert measure.acquisition._executor is measure.executor
    ident = measure.executor.submit(threading.get_ident).result(timeout=30)
    assert ident != threading.get_ident()
    measure.cancel()
