"""The window presenter, without Qt: snapshot in, view model out."""

from __future__ import annotations

import dataclasses
import math

import pytest
from test_inspection import make_snapshot

from ppcm_gui.console import presenter as p
from ppcm_gui.console.camera_service import CameraView
from ppcm_gui.core.snapshot import CalibrationState, CalibrationView, LoopStats
from ppcm_gui.core.station import LinkHealth, StationFault

NO_CAMERA = CameraView(None, "no camera", 0.0, math.inf, "")
LIVE = CameraView(None, "test pattern", 30.0, 0.01, "")
JS = p.JoystickView("", False, None)


class Clock:
    def __init__(self, t: float = 1.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def present(pr: p.WindowPresenter, snaps, latest, **kw) -> p.TickView:
    args = dict(section=2, mode="section", camera=LIVE, joystick=JS)
    args.update(kw)
    return pr.present(snaps, latest, **args)


def test_before_the_first_snapshot_the_overlay_shows_no_state_every_tick():
    pr = p.WindowPresenter(500.0, Clock())
    for _ in range(4):
        view = present(pr, [], None, mode="camera")
        assert view.latest is None and view.status is None and view.stale_link is None
        assert view.overlay == p.OverlayState(2, None, None, "camera")


def test_slow_views_come_every_third_tick_each_on_its_own_phase():
    pr = p.WindowPresenter(500.0, Clock())
    snap = make_snapshot()
    views = [present(pr, [snap], snap) for _ in range(6)]
    assert [v.numbers for v in views] == [True, False, False, True, False, False]
    assert [v.shapes for v in views] == [False, True, False, False, True, False]
    assert [v.plot_sections for v in views] == [False, False, True, False, False, True]
    assert not any(v.numbers + v.shapes + v.plot_sections > 1 for v in views)
    assert [v.status is not None for v in views] == [v.numbers for v in views]
    assert all(v.snapshots == (snap,) for v in views)
    assert views[0].overlay == p.OverlayState(2, snap.configuration, snap.tip_pose, "section")
    assert views[1].overlay is None and views[1].camera_status is None
    assert views[0].calibration is snap.calibration


def test_a_safe_stop_updates_the_status_at_once_not_at_the_slow_cadence():
    pr = p.WindowPresenter(500.0, Clock())
    snap = make_snapshot()
    present(pr, [snap], snap)  # tick 0: slow
    stopped = dataclasses.replace(snap, safe_stop=_safe_stop())
    view = present(pr, [stopped], stopped)  # tick 1: fast, but a safe stop
    assert view.status is not None and view.status.faults.level == p.DANGER
    assert view.status.faults.text.startswith("faults: SAFE STOP (")


def _safe_stop():
    from ppcm_gui.core.snapshot import SafeStop, SafeStopCause

    return SafeStop(next(iter(SafeStopCause)), "test detail", 1.0)


def test_a_snapshot_drained_after_the_control_loss_does_not_paint_the_link_as_ok():
    pr = p.WindowPresenter(500.0, Clock(100.0))
    snap = make_snapshot()
    view = present(pr, [snap], snap, control_lost=True)
    assert view.status is None and view.stale_link is None  # the loss banner owns the link


def test_an_old_snapshot_says_no_data_with_its_age():
    snap = make_snapshot()  # t = 1.0
    pr = p.WindowPresenter(500.0, Clock(1.0 + p.STALE_SNAPSHOT_S + 0.2))
    view = present(pr, [], snap)
    assert view.stale_link == p.Field("NO DATA from control loop (0.5 s)", p.DANGER)
    assert view.status is None  # no new snapshot: nothing new to say
    fresh = present(p.WindowPresenter(500.0, Clock(1.1)), [], snap)
    assert fresh.stale_link is None


@pytest.mark.parametrize(
    ("link", "text", "level"),
    [
        (LinkHealth(True, 0.003, 1, 1, description="t"), "link: ok (hb 3 ms)", p.OK),
        (LinkHealth(False, 1.25, 1, 1, description="t"), "link: LOST (1.25 s)", p.DANGER),
    ],
)
def test_link_field(link, text, level):
    assert p.link_field(link) == p.Field(text, level)


def test_link_errors_and_bus_off():
    ok = LinkHealth(True, 0.003, 1, 1, description="t")
    assert p.link_field(dataclasses.replace(ok, bus_errors=2)).level == p.WARNING
    assert p.link_field(dataclasses.replace(ok, bus_off=True)) == p.Field("link: BUS OFF", p.DANGER)


def test_loop_field_warns_on_a_slow_or_lowered_loop():
    good = LoopStats(500.0, 0.01, 0.05, 50.0, 0)
    assert p.loop_field(good, 500.0).level == p.OK
    assert p.loop_field(dataclasses.replace(good, rate_hz=400.0), 500.0).level == p.WARNING
    lowered = dataclasses.replace(good, note="host too slow: 250 Hz")
    field = p.loop_field(lowered, 500.0)
    assert field.level == p.WARNING and "(lowered rate)" in field.text
    assert field.tip == "host too slow: 250 Hz"


def test_calibration_and_faults_fields():
    running = CalibrationView(CalibrationState.RUNNING, 0.42, "", None)
    assert p.calibration_field(running) == p.Field("calibration: calibrating 42 %")
    uncal = CalibrationView(CalibrationState.UNCALIBRATED, 0.0, "", None)
    assert p.calibration_field(uncal).level == p.WARNING
    snap = make_snapshot()
    assert p.faults_field(snap) == p.Field("faults: none")
    faulty = dataclasses.replace(snap, station_faults=list(StationFault)[1])
    assert p.faults_field(faulty).level == p.DANGER


def test_camera_and_joystick_fields():
    assert p.camera_field(LIVE) == p.Field("camera: 30 fps")
    assert p.camera_field(NO_CAMERA) == p.Field("camera: no frames (no camera)", p.WARNING)
    broken = dataclasses.replace(LIVE, error="device gone")
    assert p.camera_field(broken) == p.Field("camera: device gone", p.WARNING)
    assert p.joystick_field(p.JoystickView("Pad", True, None)) == p.Field("joystick: Pad")
    assert p.joystick_field(p.JoystickView("", False, "no SDL")) == p.Field(
        "joystick: unavailable", p.DIM, "no SDL"
    )


def test_retract_message_only_when_the_path_is_used_up():
    pr = p.WindowPresenter(500.0, Clock())
    view = present(pr, [], None, mode="retract", retraction_done=True)
    assert view.message == "retract: recorded path used up (back at start)"
    assert present(p.WindowPresenter(500.0), [], None, mode="retract").message is None


def test_disconnected_view_leaves_calibration_and_says_nothing_is_live():
    view = p.disconnected_view("by operator")
    assert view.calibration is None and view.link == p.Field("link: by operator")
    assert view.faults.level == p.WARNING and view.loop.text == "loop: —"
