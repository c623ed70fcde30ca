"""The main window's actions, tool bars, menus and shortcuts (built once, at start-up).

A mixin of :class:`~ppcm_gui.widgets.main_window.MainWindow`: it only builds and connects; the
slots it connects live in the window and its other mixins.
"""

from __future__ import annotations

from collections.abc import Callable

from PySide6.QtCore import QSize, Qt
from PySide6.QtGui import QAction, QActionGroup, QIcon, QKeySequence, QShortcut
from PySide6.QtWidgets import QLabel, QPushButton, QSizePolicy, QToolBar, QWidget

from ppcm_gui.console.teleop import MODES
from ppcm_gui.core.resources import resources_dir
from ppcm_gui.widgets.pad import MODE_LABELS, MODE_TIPS
from ppcm_gui.widgets.tensions import WINDOWS_S


def icon(name: str) -> QIcon:
    path = resources_dir() / "icons" / f"{name}.svg"
    return QIcon(str(path)) if path.exists() else QIcon()


class WindowMenus:
    """Tool bar (with the E-STOP), mode bar, menus and the E-STOP shortcuts."""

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
        m.addSeparator()
        self._build_override_action()  # type: ignore[attr-defined]  # widgets/clearance_override
        m.addAction(self.act_override)  # type: ignore[attr-defined]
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
