"""Survey dock: turning tool (connect, speed, jog, run, stop), blade counter (region,
sensitivity, zero blade), automatic survey and its coverage ring. Presents only: every action
goes to the window's :class:`~ppcm_gui.survey.console.SurveyConsole`; :meth:`SurveyDock.refresh`
shows its status. The tracking region is drawn over the video by :class:`TrackingRegionItem`.
"""

from __future__ import annotations

from collections.abc import Callable

from PySide6.QtCore import QPointF, Qt, Signal
from PySide6.QtGui import QColor, QPen, QPolygonF
from PySide6.QtWidgets import (
    QComboBox,
    QDockWidget,
    QDoubleSpinBox,
    QFormLayout,
    QGraphicsItem,
    QGraphicsPolygonItem,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QPushButton,
    QSlider,
    QSpinBox,
    QVBoxLayout,
    QWidget,
)

from ppcm_gui.inspection import LOCATIONS, Session
from ppcm_gui.survey.console import MAX_RPM, MIN_RPM, Direction, SurveyConsole, SurveyStatus
from ppcm_gui.survey.counter import TrackingRegion
from ppcm_gui.survey.survey import SurveyPlan
from ppcm_gui.widgets.scrolling import scrolling


class TrackingRegionItem(QGraphicsPolygonItem):
    """The counter's tracking region in frame pixels (child of the video's frame item)."""

    def __init__(self, parent: QGraphicsItem | None = None) -> None:
        super().__init__(parent)
        self.setPen(QPen(QColor("#00d0ff"), 2))
        self.setZValue(10)

    def show_region(self, region: TrackingRegion, width: int, height: int, ok: bool) -> None:
        pts = region.corners_px(width, height)
        self.setPolygon(QPolygonF([QPointF(float(x), float(y)) for x, y in pts]))
        pen = self.pen()
        pen.setColor(QColor("#00d0ff" if ok else "#ff9000"))
        pen.setCosmetic(True)
        self.setPen(pen)


class SurveyDock(QDockWidget):
    errorRaised = Signal(str)

    def __init__(
        self,
        console: SurveyConsole,
        session: Callable[[], Session | None],
        parent: QWidget | None = None,
    ) -> None:
        super().__init__("Blade survey", parent)
        self.setObjectName("dock_survey")
        self.console = console
        self._session = session
        from ppcm_gui.widgets.coverage import CoverageRing

        body = QWidget()
        lay = QVBoxLayout(body)
        # ----- turning tool
        tool = QGroupBox("Turning tool")
        tf = QFormLayout(tool)
        self.port = QLineEdit("sim")
        self.port.setToolTip("'sim' turns the simulated engine; else a serial port (/dev/ttyUSB0)")
        self.connect_button = QPushButton("Connect")
        row = QHBoxLayout()
        row.addWidget(self.port)
        row.addWidget(self.connect_button)
        tf.addRow("Port", row)
        self.rpm = QDoubleSpinBox()
        self.rpm.setRange(MIN_RPM, MAX_RPM)
        self.rpm.setDecimals(2)
        self.rpm.setSingleStep(0.05)
        self.rpm.setValue(0.35)
        self.rpm.setSuffix(" rpm")
        tf.addRow("Speed", self.rpm)
        jog = QHBoxLayout()
        self.jog_back = QPushButton("◀ 1 blade")
        self.run_rev = QPushButton("◀◀ run")
        self.stop_button = QPushButton("STOP")
        self.stop_button.setObjectName("tool_stop")
        self.run_fwd = QPushButton("run ▶▶")
        self.jog_fwd = QPushButton("1 blade ▶")
        for b in (self.jog_back, self.run_rev, self.stop_button, self.run_fwd, self.jog_fwd):
            jog.addWidget(b)
        tf.addRow(jog)
        self.tool_label = QLabel("not connected")
        tf.addRow(self.tool_label)
        lay.addWidget(tool)
        # ----- counter
        cnt = QGroupBox("Blade counter")
        cf = QFormLayout(cnt)
        self.blades = QSpinBox()
        self.blades.setRange(1, 500)
        self.blades.setValue(60)
        cf.addRow("Blades in stage", self.blades)
        self.sensitivity = QSlider(Qt.Orientation.Horizontal)
        self.sensitivity.setRange(0, 100)
        self.sensitivity.setValue(50)
        cf.addRow("Sensitivity", self.sensitivity)
        reg = QHBoxLayout()
        self.cx, self.cy, self.length, self.angle = (QDoubleSpinBox() for _ in range(4))
        for box, lo, hi, val, step in (
            (self.cx, 0.0, 1.0, 0.5, 0.02),
            (self.cy, 0.0, 1.0, 0.5, 0.02),
            (self.length, 0.05, 1.0, 0.8, 0.05),
            (self.angle, -180.0, 180.0, 0.0, 5.0),
        ):
            box.setRange(lo, hi)
            box.setSingleStep(step)
            box.setValue(val)
            reg.addWidget(box)
            box.valueChanged.connect(self._region_changed)
        cf.addRow("Region x, y, length, angle", reg)
        self.zero_button = QPushButton("Blade in region is blade 0")
        cf.addRow(self.zero_button)
        self.count_label = QLabel("no zero blade")
        self.count_label.setObjectName("blade_count")
        cf.addRow(self.count_label)
        lay.addWidget(cnt)
        # ----- survey
        sv = QGroupBox("Automatic survey")
        sf = QFormLayout(sv)
        self.stage = QLineEdit("R1")
        sf.addRow("Stage", self.stage)
        self.location = QComboBox()
        self.location.addItems([loc for loc in LOCATIONS if loc != "other"])
        sf.addRow("View", self.location)
        row = QHBoxLayout()
        self.survey_button = QPushButton("Start survey")
        self.cancel_button = QPushButton("Cancel")
        self.reshoot_button = QPushButton("Capture blade in view")
        self.reshoot_button.setToolTip("Re-shoot: capture the counted blade (click a missing slot)")
        row.addWidget(self.survey_button)
        row.addWidget(self.cancel_button)
        row.addWidget(self.reshoot_button)
        sf.addRow(row)
        self.ring = CoverageRing()
        sf.addRow(self.ring)
        lay.addWidget(sv)
        lay.addStretch(1)
        self.setWidget(scrolling(body, "survey"))  # scrolls on a small screen

        self.connect_button.clicked.connect(self._connect)
        self.stop_button.clicked.connect(lambda: self._do(self.console.stop))
        self.run_fwd.clicked.connect(lambda: self._run(Direction.FORWARD))
        self.run_rev.clicked.connect(lambda: self._run(Direction.REVERSE))
        self.jog_fwd.clicked.connect(lambda: self._jog(1))
        self.jog_back.clicked.connect(lambda: self._jog(-1))
        self.ring.reshootRequested.connect(self._reshoot)
        self.sensitivity.valueChanged.connect(
            lambda v: self._do(lambda: self.console.set_sensitivity(v / 100.0))
        )
        self.zero_button.clicked.connect(
            lambda: self._do(lambda: self.console.set_zero(self.blades.value()))
        )
        self.survey_button.clicked.connect(self._start_survey)
        self.cancel_button.clicked.connect(lambda: self._do(self.console.cancel_survey))
        self.reshoot_button.clicked.connect(self._capture_blade)

    # ----- actions
    def _do(self, fn: Callable[[], object]) -> None:
        try:
            fn()
        except Exception as exc:  # a tool or validation error is shown, never raised into Qt
            self.errorRaised.emit(str(exc))

    def _connect(self) -> None:
        self._do(lambda: self.tool_label.setText(self.console.connect_tool(self.port.text())))

    def _run(self, direction: Direction) -> None:
        self._do(lambda: self.console.run(self.rpm.value(), direction))

    def _jog(self, blades: int) -> None:
        self._do(lambda: self.console.jog(blades, self.blades.value(), self.rpm.value()))

    def _reshoot(self, blade: int) -> None:
        """A missing slot was clicked: index the spool by the blades to it."""
        c = self.console.status().count.count
        if c is None or not c.locked:
            self.errorRaised.emit("re-shoot: set the zero blade first")
            return
        n = self.blades.value()
        steps = (blade - c.blade) % n
        steps = steps - n if steps > n // 2 else steps
        if steps:
            self._jog_by(steps)

    def _jog_by(self, blades: int) -> None:
        self._do(lambda: self.console.jog(blades, self.blades.value(), self.rpm.value()))

    def region(self) -> TrackingRegion:
        return TrackingRegion(
            self.cx.value(), self.cy.value(), self.length.value(), 0.08, self.angle.value()
        )

    def _region_changed(self) -> None:
        self._do(lambda: self.console.set_region(self.region()))

    def plan(self) -> SurveyPlan:
        return SurveyPlan(
            self.stage.text().strip(), self.blades.value(), self.location.currentText()
        )

    def _capture_blade(self) -> None:
        session = self._session()
        if session is None:
            self.errorRaised.emit("capture blade: open an inspection session first")
            return
        self._do(lambda: self.console.capture_blade_in_view(session, self.plan()))

    def _start_survey(self) -> None:
        session = self._session()
        if session is None:
            self.errorRaised.emit("survey: open an inspection session first")
            return

        self._do(lambda: self.console.start_survey(session, self.plan(), self.rpm.value()))

    # ----- presentation
    def refresh(self, status: SurveyStatus) -> None:
        self.tool_label.setText("not connected" if status.tool is None else status.tool.label())
        v = status.count
        c = v.count
        if c is None:
            text = "no zero blade"
        elif not c.locked:
            text = f"counter: {c.fault or 'learning'}"
        else:
            arrow = {1: "fwd", -1: "rev", 0: "still"}[c.direction]
            text = f"blade {c.blade}  ({c.passes:+d} passed, {arrow})" + (
                f"  - {c.fault}" if c.fault else ""
            )
        if not v.still:
            text += f"  - probe not still: {v.still_reason}"
        if v.disagrees:
            text += f"  - DISAGREES with tool by {v.disagreement:+.1f}"
        if v.surveying:
            text += f"  - survey: {v.captured}/{self.blades.value()}"
        self.count_label.setText(text)
        session = self._session()
        if session is not None and self.stage.text().strip():
            try:
                cov = self.console.coverage(session, self.stage.text().strip(), self.blades.value())
            except ValueError:
                cov = None
            self.ring.set_coverage(cov, None if c is None or not c.locked else c.blade)


class SurveyHook:
    """Everything the main window needs for the survey, installed by one call
    (:func:`install_survey`) so ``main_window.py`` changes by two lines: the dock, the region
    over the video, a status-bar field, a refresh timer, and the stops: the e-stop button and
    shortcuts, a joystick e-stop, every safe stop and a dead control loop stop the spool."""

    def __init__(self, window) -> None:
        from PySide6.QtCore import QTimer

        self.window = window
        self.console = SurveyConsole(
            window.camera.latest,
            lambda: window.bridge.latest,
            scene=lambda: window.camera.scene,  # the one scene: rendered, turned, named
        )
        self.dock = SurveyDock(self.console, lambda: window.inspection.session, window)
        window.addDockWidget(Qt.DockWidgetArea.RightDockWidgetArea, self.dock)
        window.docks["survey"] = self.dock
        window.tabifyDockWidget(window.docks["arcs"], self.dock)
        window.docks["arcs"].raise_()
        self.dock.errorRaised.connect(lambda text: window.statusBar().showMessage(text, 8000))
        self.dock.ring.imageRequested.connect(self._open_image)
        self.region_item = TrackingRegionItem(window.video.image)
        self.label = QLabel("turning tool: none")
        self.label.setObjectName("survey_status")
        window.statusBar().addPermanentWidget(self.label)
        window.estop_button.clicked.connect(self.safe_stop)
        for sc in window.estop_shortcuts:
            sc.activated.connect(self.safe_stop)
        window.joystickAction.connect(
            lambda _source, action: self.safe_stop() if action == "emergency_stop" else None
        )
        window.bridge.safeStopChanged.connect(lambda s: self.safe_stop() if s is not None else None)
        window.bridge.workerDied.connect(self.safe_stop)
        window.closing.connect(self.close)
        self.timer = QTimer(window)
        self.timer.setInterval(200)
        self.timer.timeout.connect(self.refresh)
        self.timer.start()

    def safe_stop(self) -> None:
        self.console.safe_stop()

    def _open_image(self, name: str) -> None:
        """A captured slot was clicked: the observation editor on its image."""
        session = self.window.inspection.session
        if session is not None:
            self.window.annotate(session.folder / name)

    def refresh(self) -> None:
        status = self.console.status()
        self.dock.refresh(status)
        text = status.status_bar_text()
        self.label.setText(text)
        self.label.setStyleSheet("color: #d23c2c" if status.count.disagrees else "")
        frame = self.window.camera.latest()
        if frame is not None:
            h, w = frame.image.shape[:2]
            c = status.count.count
            self.region_item.show_region(status.count.region, w, h, c is not None and c.locked)

    def close(self) -> None:
        self.timer.stop()
        self.console.close()


def install_survey(window) -> SurveyHook:
    return SurveyHook(window)
