"""The operator console window: assembles the views and runs the one GUI tick.

Everything the robot does arrives as snapshots through the bridge; everything the operator does
leaves as commands through it. One QTimer drains snapshots and the newest camera frame and
updates every view, so the GUI thread never waits on the worker or the camera.

The window builds what only it needs from what it receives: the input hub (keyboard, pad and a
joystick polled on its own thread, arbitrated in ``ppcm_gui.inputs``), the inspection dock on
``<captures>/sessions`` and, when the operator picks one (View > Camera), a new camera thread.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from PySide6.QtCore import QEvent, QObject, QRect, QSettings, QSize, Qt, QTimer, QUrl, Signal
from PySide6.QtGui import (
    QAction,
    QActionGroup,
    QDesktopServices,
    QIcon,
    QImage,
    QKeySequence,
    QShortcut,
)
from PySide6.QtWidgets import (
    QApplication,
    QDockWidget,
    QFileDialog,
    QInputDialog,
    QLabel,
    QMainWindow,
    QMessageBox,
    QPushButton,
    QSizePolicy,
    QToolBar,
    QVBoxLayout,
    QWidget,
)

from ppcm_gui.console.bridge import WorkerBridge
from ppcm_gui.console.teleop import MODES, load_mappings, mapping_for
from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.core import paths
from ppcm_gui.core.commands import (
    AcknowledgeSafeStop,
    CancelCalibration,
    EmergencyStop,
    StartCalibration,
    Straighten,
)
from ppcm_gui.core.resources import resources_dir
from ppcm_gui.devices.camera import SPEC_HELP, CameraThread, list_cameras
from ppcm_gui.devices.joystick import InputDevice
from ppcm_gui.inputs import InputHub, console_camera, scene_of, sdl_joystick
from ppcm_gui.inspection import InspectionError, SessionStore, goto_saved_view
from ppcm_gui.inspection.capture import (
    Capture,
    CaptureError,
    CaptureWriter,
    TelemetryRecorder,
    sidecar_from_snapshot,
)
from ppcm_gui.inspection.report_job import ReportJob
from ppcm_gui.widgets import theme
from ppcm_gui.widgets.arcs import ArcViews, ShapeFn
from ppcm_gui.widgets.calibration import CalibrationProgress
from ppcm_gui.widgets.captures import CaptureStrip
from ppcm_gui.widgets.control_loss import ControlLoss, ControlLossBanner
from ppcm_gui.widgets.endoscope import EndoscopeView
from ppcm_gui.widgets.grippers import GrippersPanel
from ppcm_gui.widgets.inspection import InspectionDock, annotate_capture
from ppcm_gui.widgets.mapping_dialog import MappingDialog
from ppcm_gui.widgets.pad import MODE_LABELS, MODE_TIPS, TeleopPad
from ppcm_gui.widgets.scrolling import scrolling
from ppcm_gui.widgets.sections import SectionsPanel
from ppcm_gui.widgets.status import SafeStopBanner, StatusFields
from ppcm_gui.widgets.survey import install_survey
from ppcm_gui.widgets.teleop import KEY_ACTIONS, KEY_SECTIONS, HeldActions, RateLimits, TeleopDriver
from ppcm_gui.widgets.tensions import WINDOWS_S, TensionPlots
from ppcm_gui.widgets.view3d_dock import View3DDock

TICK_MS = 30  # ~33 Hz: plots and video refresh every tick
SLOW_EVERY = 3  # numbers and arc shapes every 3rd tick (~11 Hz): readable, and cheaper
STALE_SNAPSHOT_S = 0.3
SETTINGS_VERSION = 1
#: First-start size when the screen has room; otherwise the available screen area is used.
PREFERRED_SIZE = QSize(1600, 1000)
#: Scenes of the simulated endoscope offered in View > Camera (resources/scenes/*.toml).
SCENES = ("compressor", "turbine")


def icon(name: str) -> QIcon:
    path = resources_dir() / "icons" / f"{name}.svg"
    return QIcon(str(path)) if path.exists() else QIcon()


def qimage_to_rgb(image: QImage) -> np.ndarray:
    """A deep RGB copy of a QImage (for window screenshots)."""
    img = image.convertToFormat(QImage.Format.Format_RGB888)
    w, h, bpl = img.width(), img.height(), img.bytesPerLine()
    buf = np.frombuffer(img.constBits(), dtype=np.uint8, count=bpl * h).reshape(h, bpl)
    return buf[:, : 3 * w].reshape(h, w, 3).copy()


class MainWindow(QMainWindow):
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
        camera: CameraThread | None = None,
        joystick: Callable[[], InputDevice] | None = sdl_joystick,
    ) -> None:
        """``joystick`` builds the input device inside the poller thread (None: no joystick)."""
        super().__init__()
        self.setWindowTitle("PPCM inspection console")
        self.setWindowIcon(icon("ppcm-gui"))
        self.config = config
        self.bridge = bridge
        self.settings = settings
        self.camera = camera
        self._own_cameras: list[CameraThread] = []  # started here (View > Camera), stopped here
        self.camera_spec = str(settings.value("camera/spec", "") or "")
        self._scene = None  # loaded lazily for capture naming
        self._scene_name: str | None = None
        self.capture_dir = Path(capture_dir)
        self.writer = CaptureWriter(self.capture_dir)
        self.screenshots = CaptureWriter(self.capture_dir, prefix="screenshot")
        self.recorder: TelemetryRecorder | None = None
        self.last_capture = None
        self.ticks = 0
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
        self.control_loss_banner = (
            ControlLossBanner()
        )  # control process lost (widgets/control_loss)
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
        self.view3d = self.docks["view3d"] = View3DDock(self, config)  # view14: the 3-D view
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
        self.hub = InputHub(config, self.bridge.send, model=self.model, on_action=self._from_poller)
        self.joystickAction.connect(self._joystick_action)  # queued into the GUI thread
        self.keys = HeldActions("keyboard")
        self.teleop = TeleopDriver(
            self.bridge.send, RateLimits.from_config(config), self, hub=self.hub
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
        self.timer = QTimer(self)
        self.timer.setTimerType(Qt.TimerType.PreciseTimer)
        self.timer.setInterval(TICK_MS)
        self.timer.timeout.connect(self.tick)
        self.timer.start()

    # ------------------------------------------------------------------ construction
    def _dock(self, key: str, title: str, widget: QWidget, where, *, scroll: bool = True) -> None:
        """A dock; panels of fixed rows scroll on small screens, plots (``scroll=False``) shrink."""
        dock = QDockWidget(title, self)
        dock.setObjectName(f"dock_{key}")
        dock.setWidget(scrolling(widget, key) if scroll else widget)
        self.addDockWidget(where, dock)
        self.docks[key] = dock

    def _action(
        self,
        text: str,
        slot: Callable,
        shortcut=None,
        icon_name: str | None = None,
        checkable: bool = False,
        tip: str = "",
    ) -> QAction:
        act = QAction(text, self)
        if icon_name:
            act.setIcon(icon(icon_name))
        if shortcut is not None:
            act.setShortcut(QKeySequence(shortcut))
            act.setShortcutContext(Qt.ShortcutContext.WindowShortcut)
        act.setCheckable(checkable)
        act.setToolTip(tip or text)
        (act.toggled if checkable else act.triggered).connect(slot)
        self.addAction(act)
        return act

    def _build_actions(self) -> None:
        self.act_connect = self._action(
            "Connected",
            self._connect_toggled,
            None,
            "connect",
            True,
            "Connect to / disconnect from the drive station",
        )
        self.act_connect.blockSignals(True)
        self.act_connect.setChecked(self._connected)
        self.act_connect.blockSignals(False)
        self.act_calibrate = self._action(
            "Calibrate…",
            self.calibrate,
            None,
            "calibrate",
            tip="Constant-force calibration (progress, cancellable)",
        )
        self.act_home = self._action(
            "Straighten",
            self.straighten,
            "Ctrl+H",
            "straighten",
            tip="Drive every section straight, keeping lengths (Ctrl+H)",
        )
        self.act_capture = self._action(
            "Capture",
            self.capture,
            "Ctrl+S",
            "capture",
            tip="Save the full-resolution frame + sidecar (Ctrl+S)",
        )
        self.act_record = self._action(
            "Record",
            self.set_recording,
            "Ctrl+R",
            "record",
            True,
            "Record control-rate telemetry to CSV (Ctrl+R)",
        )
        self.act_freeze = self._action(
            "Freeze", self.video.set_frozen, "F", "freeze", True, "Freeze the video (F)"
        )
        self.video.freeze_button.toggled.connect(self.act_freeze.setChecked)
        self.act_rotate = self._action(
            "Rotate",
            self.video.rotate_clockwise,
            "R",
            "rotate",
            tip="Rotate the picture 90° clockwise (R)",
        )
        self.act_full = self._action("Full screen", self.toggle_full_screen, "F11")
        self.act_shot = self._action(
            "Window screenshot", self.save_window_screenshot, "Ctrl+Shift+S"
        )
        self.act_ack = self._action("Acknowledge safe stop", self.acknowledge, "Ctrl+Return")
        self.act_quit = self._action("Quit", self.close, "Ctrl+Q")
        self.act_report = self._action(
            "Report",
            self.write_report,
            None,
            tip="Write the inspection session's HTML report",
        )
        self.mode_group = QActionGroup(self)
        self.mode_group.setExclusive(True)
        self.mode_actions: dict[str, QAction] = {}
        for mode in MODES:
            act = self._action(
                MODE_LABELS[mode], lambda _=False, m=mode: self.set_mode(m), tip=MODE_TIPS[mode]
            )
            act.setCheckable(True)
            self.mode_group.addAction(act)
            self.mode_actions[mode] = act
        self.mode_actions["section"].setChecked(True)

        bar = QToolBar("Main")
        bar.setObjectName("toolbar_main")
        bar.setMovable(False)
        bar.setFloatable(False)
        bar.setIconSize(QSize(22, 22))
        bar.setToolButtonStyle(Qt.ToolButtonStyle.ToolButtonTextBesideIcon)
        bar.toggleViewAction().setEnabled(False)  # the E-STOP must stay visible
        for a in (
            self.act_connect,
            self.act_calibrate,
            self.act_home,
            None,
            self.act_capture,
            self.act_record,
            None,
            self.act_freeze,
            self.act_rotate,
        ):
            if a is None:
                bar.addSeparator()
            else:
                bar.addAction(a)
        spacer = QWidget()
        spacer.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Preferred)
        bar.addWidget(spacer)
        self.estop_button = QPushButton("EMERGENCY STOP  (Space / Esc)")
        self.estop_button.setObjectName("estop")
        self.estop_button.setFocusPolicy(Qt.FocusPolicy.NoFocus)
        self.estop_button.setMinimumHeight(40)
        self.estop_button.clicked.connect(self.emergency_stop)
        bar.addWidget(self.estop_button)
        self.addToolBar(Qt.ToolBarArea.TopToolBarArea, bar)
        self.toolbar = bar
        # Modes on their own row: the main bar (with the E-STOP) keeps its width.
        modes = QToolBar("Teleoperation mode")
        modes.setObjectName("toolbar_modes")
        modes.setMovable(False)
        modes.setFloatable(False)
        modes.toggleViewAction().setEnabled(False)
        modes.addWidget(QLabel(" Mode: "))
        for act in self.mode_actions.values():
            modes.addAction(act)
        self.addToolBarBreak(Qt.ToolBarArea.TopToolBarArea)
        self.addToolBar(Qt.ToolBarArea.TopToolBarArea, modes)
        self.mode_toolbar = modes
        self.estop_shortcuts = []
        for key in (Qt.Key.Key_Space, Qt.Key.Key_Escape):
            sc = QShortcut(QKeySequence(key), self)
            sc.setContext(Qt.ShortcutContext.ApplicationShortcut)
            sc.setAutoRepeat(False)
            sc.activated.connect(self.emergency_stop)
            self.estop_shortcuts.append(sc)

        menu = self.menuBar()
        m = menu.addMenu("&File")
        for a in (
            self.act_capture,
            self.act_shot,
            self.act_record,
            self.act_report,
            None,
            self.act_quit,
        ):
            m.addSeparator() if a is None else m.addAction(a)
        m.insertAction(
            self.act_quit, self._action("Inspection data folder…", self.choose_data_root)
        )
        m.insertSeparator(self.act_quit)
        m = menu.addMenu("&Robot")
        for a in (self.act_connect, self.act_calibrate, self.act_home, self.act_ack):
            m.addAction(a)
        m = menu.addMenu("&Teleoperation")
        for a in self.mode_actions.values():
            m.addAction(a)
        m.addSeparator()
        m.addAction("Joystick &mapping…", self.edit_joystick_mapping)
        m = menu.addMenu("&View")
        for a in (self.act_freeze, self.act_rotate, self.act_full):
            m.addAction(a)
        self.camera_menu = m.addMenu("Camera")
        self.camera_group = QActionGroup(self)
        self.camera_group.setExclusionPolicy(QActionGroup.ExclusionPolicy.ExclusiveOptional)
        self.camera_actions: dict[str, QAction] = {}
        self.camera_menu.aboutToShow.connect(self.refresh_camera_menu)
        self.refresh_camera_menu()
        m.addSeparator()
        for dock in self.docks.values():
            m.addAction(dock.toggleViewAction())
        win = m.addMenu("Tension window")
        for w in WINDOWS_S:
            win.addAction(f"{w} s", lambda w=w: self.tensions.set_window(w))
        self.sim_menu = menu.addMenu("&Simulator")
        self.sim_menu.setEnabled(False)
        m = menu.addMenu("&Help")
        m.addAction("Keys and shortcuts", self._show_keys)
        m.addAction("Open log folder", self.open_log_folder)
        m.addAction("Where files go…", self._show_paths)

    def set_simulator_actions(self, actions: list[tuple[str, Callable[[], object]]]) -> None:
        """Fault-injection entries (label, callback) supplied by the app; empty on hardware."""
        self.sim_menu.clear()
        for label, callback in actions:
            if label == "-":
                self.sim_menu.addSeparator()
            else:
                self.sim_menu.addAction(label, callback)
        self.sim_menu.setEnabled(bool(actions))

    # ------------------------------------------------------------------ settings
    def _restore_settings(self) -> None:
        s = self.settings
        if s.value("version", 0, int) == SETTINGS_VERSION:
            geom = s.value("window/geometry")
            if geom is not None:
                self.restoreGeometry(geom)
            state = s.value("window/state")
            if state is not None:
                self.restoreState(state, SETTINGS_VERSION)
            self.fit_to_screen(only_if_too_big=True)  # the screen may be smaller than last time
        else:
            self.fit_to_screen()
            self._first_layout_pending = True  # dock split once the window has its real size
            self._first_start_layout()
        self.teleop.set_section(int(s.value("teleop/section", 2)))
        self._section_changed(self.teleop.section)
        self.pad.set_speed_percent(int(s.value("teleop/speed_percent", 50)))
        self.teleop.set_speed(self.pad.speed.value() / 100.0)
        window = int(s.value("plots/window_s", 20))
        self.tensions.set_window(window if window in WINDOWS_S else 20)
        rot = int(s.value("video/rotation", 0))
        self.video.set_rotation(rot if rot in (0, 90, 180, 270) else 0)

    def _first_start_layout(self) -> None:
        """Dock split of a first start, in proportion to the window (1366x768 upwards)."""
        h = max(self.height(), 600)
        tensions = max(190, min(320, int(h * 0.25)))
        pad = max(150, min(220, int(h * 0.22)))
        self.resizeDocks(
            [self.docks["sections"], self.docks["arcs"]], [320, 425], Qt.Orientation.Horizontal
        )
        self.resizeDocks([self.docks["tensions"]], [tensions], Qt.Orientation.Vertical)
        self.resizeDocks(
            [self.docks["arcs"], self.docks["pad"]],
            [h - tensions - pad, pad],
            Qt.Orientation.Vertical,
        )

    def showEvent(self, event) -> None:
        super().showEvent(event)
        if getattr(self, "_first_layout_pending", False):
            self._first_layout_pending = False
            QTimer.singleShot(0, self._first_start_layout)  # now the layout has real sizes

    def fit_to_screen(self, *, only_if_too_big: bool = False) -> QRect:
        """Size the window to the available screen area (task bars excluded), centred.

        ``PREFERRED_SIZE`` where it fits; on smaller screens (1366x768 upwards) the docks share
        what is left, as their contents scroll or shrink rather than push the status bar off.
        """
        screen = self.screen() or QApplication.primaryScreen()
        if screen is None:
            self.resize(PREFERRED_SIZE)
            return self.geometry()
        avail = screen.availableGeometry()
        frame = self.frameGeometry().size() - self.geometry().size()
        room = QSize(avail.width() - frame.width(), avail.height() - frame.height())
        current = self.size()
        if (
            only_if_too_big
            and current.width() <= room.width()
            and current.height() <= room.height()
        ):
            return self.geometry()
        size = PREFERRED_SIZE.boundedTo(room)
        self.resize(size)
        x = avail.x() + max(0, (avail.width() - size.width() - frame.width()) // 2)
        y = avail.y() + max(0, (avail.height() - size.height() - frame.height()) // 2)
        self.move(x, y)
        return self.geometry()

    def save_settings(self) -> None:
        s = self.settings
        s.setValue("version", SETTINGS_VERSION)
        s.setValue("window/geometry", self.saveGeometry())
        s.setValue("window/state", self.saveState(SETTINGS_VERSION))
        s.setValue("teleop/section", self.teleop.section)
        s.setValue("teleop/speed_percent", self.pad.speed.value())
        s.setValue("plots/window_s", self.tensions.window_s)
        s.setValue("video/rotation", self.video.rotation)
        s.sync()

    # ------------------------------------------------------------------ the tick
    def tick(self) -> None:
        t_start = time.perf_counter()
        snaps = self.bridge.poll()
        for snap in snaps:
            smp = snap.samples
            self.tensions.add_samples(smp.t, smp.tension_n)
            self.sections.add_samples(smp.t, smp.kappa, smp.kappa_cmd)
            if self.recorder is not None and not self.recorder.write_samples(smp):
                self._recording_ended()
        latest = self.bridge.latest
        self.hub.set_snapshot(latest)  # the modes steer on the newest snapshot (poller thread)
        section = self.teleop.section
        slow = self.ticks % SLOW_EVERY == 0
        if slow:
            js = self.hub.joystick_state
            self.status.show_joystick(js.device, js.connected, self.hub.poller_error)
            if self.hub.mode == "retract" and self.hub.retraction_done:
                self.statusBar().showMessage("retract: recorded path used up (back at start)", 2000)
        if latest is not None:
            if snaps:
                self.tensions.refresh(latest.tendon_tension_n, numbers=slow)
                self.sections.show_snapshot(
                    latest.configuration, latest.commanded, numbers=slow, plot=self.ticks % 2 == 0
                )
                if slow:
                    self.arcs.show_shape(latest.configuration, latest.commanded, latest.tip_pose)
                    self.view3d.show_snapshot(latest, scene_of(self.camera_spec))  # view14
                self.grippers.show_grippers(latest.grippers)
            # a snapshot drained after the loss must not show the dead link as ok again
            if snaps and (slow or latest.safe_stop is not None) and not self.control_loss.lost:
                self.status.show_snapshot(latest, self.config.control.rate_hz)
                self.calibration.show_view(latest.calibration)
            age = time.perf_counter() - latest.t
            if age > STALE_SNAPSHOT_S and not self.control_loss.lost:
                self.status.set_field(
                    self.status.link, f"NO DATA from control loop ({age:.1f} s)", theme.DANGER
                )
            if slow:
                self.video.show_state(
                    section,
                    latest.configuration,
                    latest.tip_pose,
                    mode=self.hub.mode,
                )
        else:
            self.video.show_state(section, None, None, mode=self.hub.mode)
        if self.camera is not None:
            if latest is not None:
                self.camera.set_tip_pose(latest.tip_pose)
            st = self.camera.stats()
            self.video.show_frame(self.camera.latest(), st.age_s, self.camera.source.description)
            if slow:
                self.status.show_camera(self.camera.source.description, st.fps, st.age_s, st.error)
        else:
            self.video.show_frame(None, math.inf, "no camera")
        self.ticks += 1
        done = time.perf_counter()
        self.tick_seconds = done - t_start
        if snaps:
            self.last_paint_latency_s = done - latest.t

    # ------------------------------------------------------------------ operator actions
    def emergency_stop(self) -> None:
        self.teleop.stop_all()
        self.bridge.send(EmergencyStop("operator emergency stop (console)"))
        self.statusBar().showMessage("EMERGENCY STOP sent", 5000)

    def acknowledge(self) -> None:
        self.bridge.send(AcknowledgeSafeStop())

    def straighten(self) -> None:
        self.bridge.send(Straighten())

    def calibrate(self) -> None:
        if not self.bridge.send(StartCalibration()):
            self.statusBar().showMessage("not connected: calibration not started", 5000)
            return
        self.calibration.open()

    def capture(self) -> None:
        frame = self.video.current_frame()
        if frame is None:
            self.statusBar().showMessage("capture: no camera frame yet", 5000)
            return
        latest = self.bridge.latest
        extra = {
            "camera": self.camera.source.description if self.camera else "",
            "frame_seq": frame.seq,
            "display": {"rotation_cw_deg": self.video.rotation, "frozen": self.video.frozen},
            "selected_section": self.teleop.section,
        }
        if latest is not None:
            meta = sidecar_from_snapshot(latest, **extra)
            if time.perf_counter() - latest.t > STALE_SNAPSHOT_S:
                meta["warning"] = "robot state older than the frame: control loop stalled"
        else:
            meta = {"backend": "disconnected", "warning": "no robot state", **extra}
        extra["mode"] = self.hub.mode
        session = self.inspection.session
        try:
            if session is not None:
                cap = self._session_capture(session, frame, latest, extra)
            else:
                cap = self.writer.save(frame.image, meta)
        except (CaptureError, InspectionError, OSError) as exc:
            QMessageBox.warning(self, "Capture failed", str(exc))
            return
        self.last_capture = cap
        self.strip.add_capture(frame.image, cap.image_path)
        self.statusBar().showMessage(f"captured {cap.image_path}", 5000)

    def _session_capture(self, session, frame, latest, extra: dict) -> Capture:
        """Capture through the inspection session: its naming, folder and index."""
        camera = {
            "source": extra.pop("camera"),
            "frame_seq": extra["frame_seq"],
            "rotation_cw_deg": self.video.rotation,
            "frozen": self.video.frozen,
        }
        rec = session.capture(frame.image, latest, scene=self.scene(), camera=camera, extra=extra)
        self.inspection.panel.refresh()
        return Capture(
            len(session.captures), session.folder / rec.image, session.folder / rec.sidecar
        )

    def annotate(self, path: str | Path) -> bool:
        """Open the observation editor on a capture (its session's when it belongs to one)."""
        session = self.inspection.session
        saved = annotate_capture(self, Path(path), session)
        if saved and session is not None:
            self.inspection.panel.refresh()
        return saved

    def go_to_view(self, path: str | Path) -> bool:
        """Drive back to the configuration stored with a capture (shape, then lengths)."""
        sidecar = Path(path).with_suffix(".json")
        try:
            command = goto_saved_view(sidecar, self.config)
        except (InspectionError, OSError, ValueError) as exc:
            self.statusBar().showMessage(f"go to view: {exc}", 8000)
            return False
        self.bridge.send(command)
        self.statusBar().showMessage(f"driving back to the view of {sidecar.stem}", 5000)
        return True

    def write_report(self) -> ReportJob | None:
        """Start the HTML report in the background (the dock shows progress and the result)."""
        if self.inspection.session is None:
            self.statusBar().showMessage("report: no inspection session open", 5000)
            return None
        return self.inspection.panel.write_report("html")

    def _session_changed(self, session) -> None:
        self.act_report.setEnabled(session is not None)

    # ------------------------------------------------------------------ modes and inputs
    def edit_joystick_mapping(self) -> MappingDialog:
        """Open the mapping editor on the joystick's mapping (or the generic one)."""
        mapper = self.hub.joystick
        state = self.hub.joystick_state
        mapping = mapper.mapping or mapping_for(state.device, mapper.mappings)
        dialog = MappingDialog(
            self, mapping, lambda: self.hub.joystick_state, file_stem=Path(mapping.source).stem
        )
        dialog.saved.connect(self._mapping_saved)
        dialog.open()
        return dialog

    def _mapping_saved(self, path: str) -> None:
        mappings, errors = load_mappings()
        self.hub.joystick.set_mappings(mappings)
        self.statusBar().showMessage(f"joystick mapping saved: {path}", 5000)
        for error in errors:
            self.statusBar().showMessage(error, 10000)

    def set_mode(self, mode: str) -> None:
        """Teleoperation mode for keyboard, pad and joystick alike (each stops first)."""
        try:
            self.hub.set_mode(mode)
        except ValueError as exc:
            self.statusBar().showMessage(str(exc), 8000)
        self._show_mode()

    def _show_mode(self) -> None:
        mode = self.hub.mode
        self.pad.set_mode(mode)
        self.mode_actions[mode].setChecked(True)
        self.video.show_state(self.teleop.section, None, None, mode=mode)
        if mode == "retract":
            n = len(self.hub.recorder)
            self.statusBar().showMessage(
                f"retract: {n} recorded points; pull back (E/PgDn or the stick) to follow them",
                8000,
            )

    def _from_poller(self, source: str, action: str) -> None:
        self.joystickAction.emit(source, action)  # never touch widgets from the poller thread

    def _joystick_action(self, source: str, action: str) -> None:
        if action.startswith("select_"):
            self.teleop.set_section(self.hub.section)
        elif action == "mode_next":
            self._show_mode()
        elif action == "capture":
            self.capture()
        elif action == "straighten":
            self.straighten()
        elif action == "emergency_stop":
            self.teleop.stop_all()
            self.statusBar().showMessage(f"EMERGENCY STOP sent ({source})", 5000)

    # ------------------------------------------------------------------ camera
    def set_camera(self, spec: str) -> bool:
        """Switch the camera (View > Camera); the choice is saved for the next start."""
        try:
            cam = CameraThread(console_camera(spec))
            cam.start()
        except Exception as exc:  # a camera failure must never stop the console
            self.statusBar().showMessage(f"camera {spec}: {exc}", 15000)
            self.show_problem("Camera not opened", str(exc))
            self._check_camera_action()
            return False
        old, self.camera = self.camera, cam
        self._own_cameras.append(cam)
        if old is not None:
            old.stop(1.0)
            if old in self._own_cameras:
                self._own_cameras.remove(old)
        self.camera_spec = spec
        self.settings.setValue("camera/spec", spec)
        self._check_camera_action()
        return True

    def refresh_camera_menu(self) -> None:
        """Test pattern, simulated scenes, the cameras the OS reports now, and "Other…"."""
        menu = self.camera_menu
        for act in self.camera_group.actions():
            self.camera_group.removeAction(act)
        menu.clear()
        self.camera_actions = {}
        choices = [("test", "Test pattern")]
        choices += [(f"sim:{name}", f"Scene: {name} (simulated endoscope)") for name in SCENES]
        try:
            devices = list_cameras()
        except OSError:
            devices = []
        choices += [(d.spec, f"Camera {d.spec}: {d.label}") for d in devices]
        known = {spec for spec, _ in choices}
        if (
            self.camera_spec
            and self.camera_spec not in known
            and scene_of(self.camera_spec) is None
        ):
            choices.append((self.camera_spec, f"Last used: {self.camera_spec}"))
        for spec, label in choices:
            act = menu.addAction(label, lambda spec=spec: self.set_camera(spec))
            act.setCheckable(True)
            self.camera_group.addAction(act)
            self.camera_actions[spec] = act
        if not devices:
            none = menu.addAction("(no camera device found)")
            none.setEnabled(False)
        menu.addSeparator()
        menu.addAction("Other: URL, file or GStreamer pipeline…", self._ask_camera)
        self._check_camera_action()

    def _ask_camera(self) -> None:
        text, ok = QInputDialog.getText(
            self, "Camera", f"Camera: {SPEC_HELP}", text=self.camera_spec or "rtsp://"
        )
        if ok and text.strip():
            self.set_camera(text.strip())

    def _check_camera_action(self) -> None:
        name = scene_of(self.camera_spec)
        act = self.camera_actions.get(self.camera_spec if name is None else f"sim:{name}")
        if act is not None:
            act.setChecked(True)
        elif self.camera_group.checkedAction() is not None:
            self.camera_group.checkedAction().setChecked(False)

    def scene(self):
        """The simulated endoscope's scene (for capture naming), None for a real camera."""
        name = scene_of(self.camera_spec) if self.camera is not None else None
        if name is None:
            return None
        if name != self._scene_name:
            from ppcm_gui.devices.sim.scene import Scene

            try:
                self._scene = Scene.load(name)
            except Exception:  # naming falls back to the session defaults
                self._scene = None
            self._scene_name = name
        return self._scene

    def save_window_screenshot(self) -> Path | None:
        img = qimage_to_rgb(self.grab().toImage())
        try:
            cap = self.screenshots.save(img, {"kind": "window screenshot"})
        except CaptureError as exc:
            QMessageBox.warning(self, "Screenshot failed", str(exc))
            return None
        self.statusBar().showMessage(f"window screenshot {cap.image_path}", 5000)
        return cap.image_path

    def set_recording(self, on: bool) -> None:
        if on and self.recorder is None:
            try:
                self.recorder = TelemetryRecorder(self.capture_dir / "telemetry")
            except OSError as exc:
                self.act_record.setChecked(False)
                QMessageBox.warning(self, "Recording failed", str(exc))
                return
            self.statusBar().showMessage(f"recording telemetry to {self.recorder.path}", 5000)
        elif not on and self.recorder is not None:
            self._recording_ended()

    def _recording_ended(self) -> None:
        """Publish the CSV; a recording a full disk stopped says so until the next message."""
        rec, self.recorder = self.recorder, None
        path = rec.stop()
        self.act_record.setChecked(False)
        if rec.failure:
            self.statusBar().showMessage(f"{rec.failure}; {rec.rows} rows saved: {path}")
        else:
            self.statusBar().showMessage(f"telemetry saved: {path}", 8000)

    def toggle_full_screen(self) -> None:
        if self.isFullScreen():
            self.showNormal()
            if self._pre_fullscreen_state is not None:
                self.restoreState(self._pre_fullscreen_state, SETTINGS_VERSION)
        else:
            self._pre_fullscreen_state = self.saveState(SETTINGS_VERSION)
            for key, dock in self.docks.items():
                if key != "pad":
                    dock.hide()
            self.showFullScreen()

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

    # ------------------------------------------------------------------ events
    def _section_changed(self, section: int) -> None:
        self.pad.set_section(section)
        self.sections.select(section)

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

    def _app_state(self, state) -> None:
        if state != Qt.ApplicationState.ApplicationActive:
            self.teleop.stop_all()

    def _mine(self, obj: QObject) -> bool:
        return isinstance(obj, QWidget) and obj.window() is self

    def eventFilter(self, obj: QObject, event: QEvent) -> bool:
        et = event.type()
        if et in (QEvent.Type.KeyPress, QEvent.Type.KeyRelease) and self._mine(obj):
            key = event.key()
            mods = event.modifiers() & ~Qt.KeyboardModifier.KeypadModifier
            if key in KEY_ACTIONS and mods in (
                Qt.KeyboardModifier.NoModifier,
                Qt.KeyboardModifier.ShiftModifier,
            ):
                if not event.isAutoRepeat():
                    if et == QEvent.Type.KeyPress:
                        self.keys.press(KEY_ACTIONS[key])
                    else:
                        self.keys.release(KEY_ACTIONS[key])
                    self.teleop.update()
                return True
            if key in KEY_SECTIONS and et == QEvent.Type.KeyPress and not mods:
                self.teleop.set_section(KEY_SECTIONS[key])
                return True
        elif et == QEvent.Type.WindowDeactivate and obj is self:
            self.teleop.stop_all()
        return super().eventFilter(obj, event)

    def focusOutEvent(self, event) -> None:
        self.teleop.stop_all()
        super().focusOutEvent(event)

    def show_problem(self, title: str, text: str) -> QMessageBox:
        """A non-modal warning that stays until dismissed (the console keeps running)."""
        box = QMessageBox(
            QMessageBox.Icon.Warning, title, text, QMessageBox.StandardButton.Ok, self
        )
        box.setModal(False)
        box.setAttribute(Qt.WidgetAttribute.WA_DeleteOnClose)
        box.show()
        self.last_problem = box
        return box

    def open_log_folder(self) -> bool:
        folder = Path(self.log_dir or paths.log_dir())
        folder.mkdir(parents=True, exist_ok=True)
        ok = QDesktopServices.openUrl(QUrl.fromLocalFile(str(folder)))
        if not ok:
            self.statusBar().showMessage(f"log folder: {folder}", 15000)
        return ok

    def choose_data_root(self) -> Path | None:
        """The one setting for the inspection data root; used from the next start."""
        folder = QFileDialog.getExistingDirectory(
            self, "Inspection data folder (captures, sessions, reports)", str(self.capture_dir)
        )
        if not folder:
            return None
        return self.set_data_root(Path(folder))

    def set_data_root(self, folder: Path) -> Path:
        self.settings.setValue(paths.DATA_ROOT_KEY, str(folder))
        self.settings.sync()
        self.statusBar().showMessage(
            f"inspection data folder: {folder} (used from the next start; now {self.capture_dir})",
            15000,
        )
        return folder

    def _show_paths(self) -> None:
        from ppcm_gui.core.config import user_config_path

        QMessageBox.information(
            self,
            "Where files go",
            f"Inspection data: {self.capture_dir}\n"
            f"Logs: {self.log_dir or paths.log_dir()}\n"
            f"User configuration: {user_config_path()}\n"
            f"Settings: {self.settings.fileName()}\n"
            f"CAN: {self.can_source or 'see the log'}",
        )

    def _show_keys(self) -> None:
        QMessageBox.information(
            self,
            "Keys",
            "1 / 2 / 3  select proximal / middle / distal\n"
            "W S  or  ↑ ↓    bend (κ) + / −\n"
            "A D  or  ← →    rotate bending plane (φ) − / +\n"
            "Q E  or  PgUp PgDn   push / pull (s)\n"
            "Hold to move; release stops at once.\n"
            "Modes (toolbar, Teleoperation panel): in Camera the arrows steer the picture,\n"
            "in Platform they move the distal base, in Retract Pull (E) follows the path back.\n\n"
            "Space / Esc   EMERGENCY STOP\n"
            "Ctrl+Return   acknowledge safe stop\n"
            "Ctrl+S capture,  Ctrl+Shift+S window screenshot,  Ctrl+R record\n"
            "F freeze,  R rotate,  F11 full screen,  Ctrl+H straighten",
        )

    def closeEvent(self, event) -> None:
        self.hub.stop_joystick()
        self.teleop.shutdown()
        for cam in self._own_cameras:
            cam.stop(1.0)
        self.timer.stop()
        if self.recorder is not None:
            self.set_recording(False)
        self.save_settings()
        QApplication.instance().removeEventFilter(self)
        self.closing.emit()
        super().closeEvent(event)
