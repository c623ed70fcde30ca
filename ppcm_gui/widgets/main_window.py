"""The operator console window: lays out the views and runs the one GUI tick.

Everything the robot does arrives as snapshots through the bridge; everything the operator does
leaves as commands through it. One QTimer drains snapshots, hands them with the camera's newest
frame to the :class:`~ppcm_gui.console.presenter.WindowPresenter` and paints the view model it
returns, so the GUI thread never waits on the worker or the camera.

The window shows the app's camera service, never owns a camera. Its jobs are split by mixin:
menus and tool bars (``window_menus``), View > Camera (``camera_menu``), geometry and settings
(``window_settings``), inputs and modes (``window_inputs``) and the operator's file operations
(``window_operations``). The input hub (keyboard, pad, joystick, ``console.input_hub``) and the
inspection dock on ``<captures>/sessions`` are built here.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from PySide6.QtCore import QSettings, Qt, QTimer, Signal
from PySide6.QtWidgets import (
    QApplication,
    QDockWidget,
    QMainWindow,
    QMessageBox,
    QVBoxLayout,
    QWidget,
)

from ppcm_gui.console.camera_service import CameraService, scene_of
from ppcm_gui.console.capture_service import CaptureService
from ppcm_gui.console.input_hub import InputDevice, InputHub, sdl_joystick
from ppcm_gui.console.pacing import TickPacer
from ppcm_gui.console.presenter import JoystickView, TickView, WindowPresenter
from ppcm_gui.console.rates import RateLimits
from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.core.commands import AcknowledgeSafeStop, CancelCalibration, EmergencyStop
from ppcm_gui.inspection import InspectionError, SessionStore
from ppcm_gui.inspection.capture import SnapshotTelemetryRecorder
from ppcm_gui.widgets import theme
from ppcm_gui.widgets.arcs import ArcViews, ShapeFn
from ppcm_gui.widgets.bridge import WorkerBridge
from ppcm_gui.widgets.calibration import CalibrationProgress
from ppcm_gui.widgets.camera_menu import CameraMenu
from ppcm_gui.widgets.captures import CaptureStrip
from ppcm_gui.widgets.clearance_override import ClearanceOverrideControl
from ppcm_gui.widgets.control_loss import ControlLoss, ControlLossBanner
from ppcm_gui.widgets.endoscope import EndoscopeView
from ppcm_gui.widgets.grippers import GrippersPanel
from ppcm_gui.widgets.inspection import InspectionDock
from ppcm_gui.widgets.measure_mode import install_measure
from ppcm_gui.widgets.pad import TeleopPad
from ppcm_gui.widgets.scrolling import scrolling
from ppcm_gui.widgets.sections import SectionsPanel
from ppcm_gui.widgets.status import SafeStopBanner, StatusFields
from ppcm_gui.widgets.survey import install_survey
from ppcm_gui.widgets.teleop import HeldActions, TeleopDriver
from ppcm_gui.widgets.tensions import TensionPlots
from ppcm_gui.widgets.view3d_dock import View3DDock
from ppcm_gui.widgets.window_inputs import WindowInputs
from ppcm_gui.widgets.window_menus import WindowMenus, icon
from ppcm_gui.widgets.window_operations import WindowOperations
from ppcm_gui.widgets.window_settings import WindowSettings

TICK_MS = 30  # ~33 Hz: plots, numbers and the camera's health refresh every tick
POLL_MS = 5  # the window's poll: a new camera frame is shown within ~5 ms of arriving


class MainWindow(
    WindowMenus,
    CameraMenu,
    WindowSettings,
    WindowInputs,
    WindowOperations,
    ClearanceOverrideControl,
    QMainWindow,
):
    connectRequested = Signal(bool)  # True: connect, False: disconnect
    closing = Signal()
    joystickAction = Signal(str, str)  # (source, action), emitted in the poller thread

    def __init__(
        self,
        config,
        bridge: WorkerBridge,
        shape_fn: ShapeFn,
        *,
        settings: QSettings,
        capture_dir: Path,
        camera: CameraService,
        joystick: Callable[[], InputDevice] | None = sdl_joystick,
    ) -> None:
        """``camera`` is the app's camera service (the window shows it, never owns it);
        ``joystick`` builds the input device inside the poller thread (None: no joystick)."""
        super().__init__()
        self.setWindowTitle("PPCM inspection console")
        self.setWindowIcon(icon("ppcm-gui"))
        self.config = config
        self.bridge = bridge
        self.settings = settings
        self.camera = camera
        self.capture_dir = Path(capture_dir)
        # Captures are named from the camera service's scene: the one the sim tool turns.
        self.captures = CaptureService(self.capture_dir, scene=lambda: camera.scene)
        self.presenter = WindowPresenter(config.control.rate_hz)
        self.recorder: SnapshotTelemetryRecorder | None = None
        self.last_capture = None
        self.tick_seconds = 0.0
        self.last_paint_latency_s = math.nan
        self.calibration = CalibrationProgress(
            self,
            on_cancel=lambda: self.bridge.send(CancelCalibration()),
            on_done=lambda text: self.statusBar().showMessage(text, 10000),
        )
        self._connected = bridge.attached
        self._pre_fullscreen_state = None
        self.log_dir: Path | None = None  # set by the app (Help > Open log folder)
        self.can_source = ""  # set by the app: which CAN configuration was used
        self.last_problem: QMessageBox | None = None

        # ----- views
        self.banner = SafeStopBanner()
        self.banner.acknowledged.connect(self.acknowledge)
        self.video = EndoscopeView()
        h = config.geometry.disk_height_mm
        self.video.disk_lengths_mm = tuple(sec.n_segments * h for sec in config.sections)
        self.video.fullScreenRequested.connect(self.toggle_full_screen)
        central = QWidget()
        lay = QVBoxLayout(central)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.setSpacing(2)
        lay.addWidget(self.banner)
        self.control_loss_banner = ControlLossBanner()  # control process lost
        lay.addWidget(self.control_loss_banner)
        lay.addWidget(self.video, 1)
        self.setCentralWidget(central)

        c = config.control
        self.tensions = TensionPlots(
            rate_hz=c.rate_hz,
            tension_ref_n=c.tension_ref_n,
            ceiling_n=c.tension_ceiling_n,
            slack_n=c.slack_threshold_n,
        )
        reach = sum(s.s_max_mm for s in config.sections)
        self.arcs = ArcViews(shape_fn, reach_mm=reach)
        self.sections = SectionsPanel(config)
        self.grippers = GrippersPanel(config)
        self.pad = TeleopPad()
        self.strip = CaptureStrip()
        self.docks: dict[str, QDockWidget] = {}
        area = Qt.DockWidgetArea
        self._dock(
            "tensions", "Tendon tensions", self.tensions, area.BottomDockWidgetArea, scroll=False
        )
        self._dock("captures", "Captures", self.strip, area.BottomDockWidgetArea)
        self._dock("sections", "Sections", self.sections, area.LeftDockWidgetArea)
        self._dock("grippers", "Grippers and push-pull", self.grippers, area.LeftDockWidgetArea)
        self._dock("arcs", "Arc shapes", self.arcs, area.RightDockWidgetArea, scroll=False)
        self._dock("pad", "Teleoperation", self.pad, area.RightDockWidgetArea)
        self.tabifyDockWidget(self.docks["tensions"], self.docks["captures"])
        self.docks["tensions"].raise_()
        self.inspection = InspectionDock(SessionStore(self.capture_dir / "sessions"))
        self.addDockWidget(area.RightDockWidgetArea, self.inspection)
        self.docks["inspection"] = self.inspection
        self.inspection.setWidget(scrolling(self.inspection.widget(), "inspection"))
        self.tabifyDockWidget(self.docks["arcs"], self.inspection)
        self.view3d = self.docks["view3d"] = View3DDock(self, config, self.bridge.send)  # view14
        self.view3d.setWidget(scrolling(self.view3d.widget(), "view3d"))  # fits 1366x768
        self.tabifyDockWidget(self.docks["arcs"], self.view3d)
        self.setMinimumSize(0, 0)  # tabifying fixes the current minimum; let the layout decide
        self.docks["arcs"].raise_()
        self.strip.annotateRequested.connect(self.annotate)
        self.strip.gotoRequested.connect(self.go_to_view)
        self.inspection.reportWritten.connect(
            lambda path: self.statusBar().showMessage(f"inspection report: {path}", 10000)
        )

        # ----- teleoperation: keyboard + pad (GUI thread) and joystick (poller) share a hub
        self.model = ManipulatorModel(config)
        # s16: while a sequence owns the motion (measure mode's view B) teleoperation is ignored
        self.teleop_lock: str | None = None  # why, while locked
        self.teleop_ignored = 0  # commands ignored under the lock (any thread)
        self.hub = InputHub(
            config, self._teleop_send, model=self.model, on_action=self._from_poller
        )
        self.joystickAction.connect(self._joystick_action)  # queued into the GUI thread
        self.keys = HeldActions("keyboard")
        self.teleop = TeleopDriver(
            self._teleop_send, RateLimits.from_control(config.control), self, hub=self.hub
        )
        self.teleop.add_device(self.keys)
        self.teleop.add_device(self.pad.input)
        self.teleop.sectionChanged.connect(self._section_changed)
        self.pad.sectionSelected.connect(self.teleop.set_section)
        self.pad.speedChanged.connect(self.teleop.set_speed)
        self.pad.modeSelected.connect(self.set_mode)
        self.pad.changed.connect(self.teleop.update)
        self.sections.sectionClicked.connect(self.teleop.set_section)
        QApplication.instance().installEventFilter(self)
        QApplication.instance().applicationStateChanged.connect(self._app_state)

        # ----- status, toolbar, menus, shortcuts
        self.status = StatusFields(self.statusBar())
        self._build_actions()
        self.bridge.safeStopChanged.connect(self._safe_stop_changed)
        self.bridge.messagesArrived.connect(self._messages)
        self.bridge.workerDied.connect(self._worker_died)
        self.survey = install_survey(self)  # turning tool, blade counter, survey (issue 15)
        self.measure = install_measure(self)  # s16: measure mode, undistortion (issue 16)
        self.control_loss = ControlLoss(
            self.control_loss_banner, [self.tensions, self.sections, self.grippers, self.arcs]
        )
        self.control_loss_banner.restartRequested.connect(self._restart_control)
        self.bridge.attachedChanged.connect(lambda on: on and self.control_loss.restored())

        self._restore_settings()
        self.inspection.sessionChanged.connect(self._session_changed)
        try:
            self.inspection.panel.reopen_last()
        except (InspectionError, OSError) as exc:
            self.statusBar().showMessage(f"inspection session not reopened: {exc}", 10000)
        self._session_changed(self.inspection.session)
        if joystick is not None:
            self.hub.start_joystick(joystick)
        # One precise poll drives the window: each camera frame is shown as it arrives (on
        # the tick's cadence alone a 30 fps camera and a ~33 Hz tick beat, and every late
        # tick dropped a frame), and the tick runs on a fixed grid that a late wake-up does
        # not slow down (console.pacing). An idle poll is a sequence-number compare.
        self.pacer = TickPacer(TICK_MS / 1000.0)
        self.timer = QTimer(self)
        self.timer.setTimerType(Qt.TimerType.PreciseTimer)
        self.timer.setInterval(POLL_MS)
        self.timer.timeout.connect(self.pump)
        self.timer.start()

    def _dock(self, key: str, title: str, widget: QWidget, where, *, scroll: bool = True) -> None:
        """A dock; panels of fixed rows scroll on small screens, plots (``scroll=False``) shrink."""
        dock = QDockWidget(title, self)
        dock.setObjectName(f"dock_{key}")
        dock.setWidget(scrolling(widget, key) if scroll else widget)
        self.addDockWidget(where, dock)
        self.docks[key] = dock

    def tick(self) -> None:
        """One GUI tick: drain snapshots, let the presenter decide, paint what it says."""
        t_start = time.perf_counter()
        snaps = self.bridge.poll()
        latest = self.bridge.latest
        self.hub.set_snapshot(latest)  # the modes steer on the newest snapshot (poller thread)
        js = self.hub.joystick_state
        view = self.presenter.present(
            snaps,
            latest,
            section=self.teleop.section,
            mode=self.hub.mode,
            camera=self.camera.view(),
            joystick=JoystickView(js.device, js.connected, self.hub.poller_error),
            control_lost=self.control_loss.lost,
            retraction_done=self.hub.retraction_done,
        )
        self.paint(view)
        done = time.perf_counter()
        self.tick_seconds = done - t_start
        if snaps:
            self.last_paint_latency_s = done - latest.t

    def paint(self, view: TickView) -> None:
        """Show one tick's view model; every decision was the presenter's."""
        for snap in view.snapshots:
            smp = snap.samples
            self.tensions.add_samples(smp.t, smp.tension_n)
            self.sections.add_samples(smp.t, smp.kappa, smp.kappa_cmd)
            if self.recorder is not None and not self.recorder.write_samples(smp):
                self._recording_ended()
        self.status.paint(self.status.joystick, view.joystick)
        if view.message:
            self.statusBar().showMessage(view.message, 2000)
        latest = view.latest
        if latest is not None and view.snapshots:
            self.tensions.refresh(latest.tendon_tension_n, numbers=view.numbers)
            self.sections.show_snapshot(
                latest.configuration,
                latest.commanded,
                numbers=view.numbers,
                plot=view.plot_sections,
            )
            if view.shapes:
                self.arcs.show_shape(latest.configuration, latest.commanded, latest.tip_pose)
                self.view3d.show_snapshot(latest, scene_of(self.camera_spec))  # view14
            clearance = getattr(latest, "clearance", None)  # metal14: engine proximity
            self.arcs.show_clearance(clearance)
            self.video.show_clearance(clearance)
            self.show_override(clearance)
            self.grippers.show_grippers(latest.grippers)
        if view.status is not None:
            self.status.show_status(view.status)
            self.calibration.show_view(view.calibration)
        self.status.paint(self.status.link, view.stale_link)
        if view.overlay is not None:
            o = view.overlay
            self.video.show_state(o.section, o.configuration, o.tip_pose, mode=o.mode)
        cam = view.camera
        self.video.show_frame(self.measure.live_frame(cam.frame), cam.age_s, cam.description)
        self.status.paint(self.status.camera, view.camera_status)

    def pump(self) -> None:
        """The window's poll: show a new camera frame, and run the GUI tick when it is due."""
        self.show_new_frame()
        if self.pacer.due(time.perf_counter()):
            self.tick()

    def show_new_frame(self) -> bool:
        """Show the camera's newest frame if the view has not shown it yet (the video poll)."""
        frame = self.camera.latest()
        if frame is None or not self.video.wants(frame):
            return False
        age_s = time.perf_counter() - frame.t
        return self.video.show_frame(self.measure.live_frame(frame), age_s, self.camera.description)

    @property
    def ticks(self) -> int:
        return self.presenter.ticks

    def _teleop_send(self, command: Any) -> object:
        """Teleoperation's path to the worker (keyboard, pad, joystick poller thread): dropped
        while ``teleop_lock`` says a sequence moves the robot (s16, measure mode); the emergency
        stop does not come this way."""
        if self.teleop_lock is not None:
            self.teleop_ignored += 1
            return None
        return self.bridge.send(command)

    def emergency_stop(self) -> None:
        self.teleop.stop_all()
        self.bridge.send(EmergencyStop("operator emergency stop (console)"))
        self.statusBar().showMessage("EMERGENCY STOP sent", 5000)

    def acknowledge(self) -> None:
        self.bridge.send(AcknowledgeSafeStop())

    def set_connected(self, connected: bool, reason: str = "") -> None:
        """Called by the app after (dis)connecting; reflects the real state in the toolbar."""
        self._connected = connected
        self.act_connect.blockSignals(True)
        self.act_connect.setChecked(connected)
        self.act_connect.setText("Connected" if connected else "Disconnected")
        self.act_connect.blockSignals(False)
        if not connected:
            self.status.show_disconnected(reason)
            self.banner.show_safe_stop(None)

    def _connect_toggled(self, on: bool) -> None:
        self.teleop.stop_all()
        self.act_connect.blockSignals(True)
        self.act_connect.setChecked(self._connected)  # until the app reports the result
        self.act_connect.blockSignals(False)
        self.connectRequested.emit(on)

    def _safe_stop_changed(self, safe_stop) -> None:
        self.banner.show_safe_stop(safe_stop)
        if safe_stop is not None:
            self.teleop.stop_all()

    def _messages(self, messages: tuple) -> None:
        self.statusBar().showMessage("  |  ".join(messages[-3:]), 8000)

    def _worker_died(self) -> None:
        self.teleop.stop_all()
        reason = self.bridge.death_reason()
        self.set_connected(False, f"control process lost: {reason}")
        self.status.set_field(self.status.link, "CONTROL LOOP STOPPED", theme.DANGER)
        self.control_loss.show_loss(reason)

    def _restart_control(self) -> None:
        self.control_loss.restarting()
        self.connectRequested.emit(True)  # the app replaces the dead process
        if not self.bridge.attached or not self._connected:
            self.control_loss.restart_failed(self.status.link.text())

    def closeEvent(self, event) -> None:
        self.hub.stop_joystick()
        self.teleop.shutdown()
        self.timer.stop()
        if self.recorder is not None:
            self.set_recording(False)
        self.save_settings()
        QApplication.instance().removeEventFilter(self)
        self.closing.emit()
        super().closeEvent(event)
