"""The survey in the console: the dock drives the Qt-free SurveyConsole, the tool is stopped by
the e-stop and safe stops, the status bar shows the tool and the count."""

from __future__ import annotations

import time
from dataclasses import replace

import pytest
from PySide6.QtCore import Qt

from ppcm_gui.core.snapshot import SafeStop, SafeStopCause
from ppcm_gui.devices.sim.scene import Scene
from ppcm_gui.devices.turning_tool import Direction, TurningToolError
from ppcm_gui.survey.console import SurveyConsole, open_turning_tool
from ppcm_gui.widgets.survey import SurveyDock
from tests.turning_fakes import FakeToolPort


class _Clocked:
    """A fake-port serial tool (no hardware) for the console."""

    def __init__(self) -> None:
        self.port = FakeToolPort()

    def __call__(self, spec, scene):
        from ppcm_gui.devices.serial_turning_tool import SerialTurningTool

        return SerialTurningTool(spec, opener=lambda *_: self.port)


def test_console_drives_the_tool_and_safe_stop_stops_it():
    factory = _Clocked()
    console = SurveyConsole(lambda: None, lambda: None, tool_factory=factory)
    try:
        assert "FAKE-TT1" in console.connect_tool("fake://")
        console.run(0.5, Direction.REVERSE)
        assert factory.port.mode == "RUN" and not factory.port.forward
        console.safe_stop()
        assert factory.port.mode == "STOP"
        console.jog(1, 60, 0.5)
        assert factory.port.mode == "MOV" and factory.port.log[-1] == "MOV 6.0000"
        console.stop()
        assert factory.port.mode == "STOP"
    finally:
        console.close()
    assert factory.port.closed


def test_open_turning_tool_specs():
    scene = Scene.load("compressor")
    assert "simulated" in open_turning_tool("sim", scene).description
    for spec, scene_ in (("sim", None), ("  ", None)):
        try:
            open_turning_tool(spec, scene_)
        except TurningToolError:
            continue
        raise AssertionError(spec)


def test_dock_buttons_go_to_the_console_and_errors_are_shown(qtbot):
    factory = _Clocked()
    console = SurveyConsole(lambda: None, lambda: None, tool_factory=factory)
    dock = SurveyDock(console, lambda: None)
    qtbot.addWidget(dock)
    errors = []
    dock.errorRaised.connect(errors.append)
    try:
        qtbot.mouseClick(dock.run_fwd, Qt.MouseButton.LeftButton)
        assert errors and "no turning tool" in errors[-1]
        dock.port.setText("fake://")
        qtbot.mouseClick(dock.connect_button, Qt.MouseButton.LeftButton)
        assert "FAKE-TT1" in dock.tool_label.text()
        dock.rpm.setValue(0.8)
        qtbot.mouseClick(dock.run_fwd, Qt.MouseButton.LeftButton)
        assert factory.port.mode == "RUN" and factory.port.rpm == 0.8
        qtbot.mouseClick(dock.stop_button, Qt.MouseButton.LeftButton)
        assert factory.port.mode == "STOP"
        qtbot.mouseClick(dock.survey_button, Qt.MouseButton.LeftButton)
        assert "open an inspection session" in errors[-1]
        dock.refresh(console.status())
        assert "FAKE-TT1" not in dock.count_label.text()
    finally:
        console.close()


class TestInConsole:
    def test_survey_dock_installed_and_estop_stops_the_spool(self, fake_console, qtbot):
        w = fake_console.window
        hook = w.survey
        assert w.docks["survey"] is hook.dock
        factory = _Clocked()
        hook.console._factory = factory
        hook.console.connect_tool("fake://")
        hook.console.run(0.35, Direction.FORWARD)
        assert factory.port.mode == "RUN"
        w.estop_button.click()
        assert factory.port.mode == "STOP"
        worker = fake_console.workers[-1]
        with worker._lock:  # acknowledge the e-stop, turn again, then a tension safe stop
            worker.safe_stop = None
        qtbot.waitUntil(lambda: fake_console.bridge.latest.safe_stop is None)
        hook.console.run(0.35, Direction.FORWARD)
        assert factory.port.mode == "RUN"
        with worker._lock:
            worker.safe_stop = SafeStop(SafeStopCause.TENSION_CEILING, "test", time.perf_counter())
        qtbot.waitUntil(lambda: factory.port.mode == "STOP")
        hook.refresh()
        assert "turning tool" in hook.label.text()
        hook.console.disconnect_tool()


def test_reshoot_captures_the_counted_blade_like_a_survey_capture(tmp_path):
    import numpy as np

    from ppcm_gui.inspection import SessionInfo, SessionStore
    from ppcm_gui.survey.counter import CountState
    from ppcm_gui.survey.survey import BladeSurvey, SurveyPlan

    class _F:
        image = np.full((36, 64, 3), 80, np.uint8)
        seq = 3

    console = SurveyConsole(lambda: _F(), lambda: None)
    try:
        session = SessionStore(tmp_path).create(SessionInfo("E2", "HPC"))
        plan = SurveyPlan("R1", 26, "LE")
        with pytest.raises(TurningToolError, match="not counting"):
            console.capture_blade_in_view(session, plan)
        locked = CountState(3, 30.1, 4, 30, 1, 0.2, True)  # 30 passes: blade 4 of 26
        view = console.service.view()
        console.service.view = lambda: replace(view, count=locked)
        rec = console.capture_blade_in_view(session, plan)
        assert (rec.stage, rec.blade, rec.location) == ("R1", 4, "LE")
        assert 4 not in BladeSurvey(session, plan).missing()
    finally:
        console.close()
