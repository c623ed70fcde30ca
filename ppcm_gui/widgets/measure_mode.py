"""Measure mode in the main window (issue 16): mark on the live view, the robot takes view B.

Tool bar / View menu "Measure" (M) freezes the live picture as view A and opens the Measure
dock: the inspector marks points, picks the measurement (length, polyline, depth, area) and
presses "Take view B". From then on this module only relays: every GUI tick the Qt-free
:class:`~ppcm_gui.measurement.acquisition.StereoAcquisition` gets the newest snapshot and
camera frame and returns the commands to send through the bridge (GoToConfiguration for the
baseline and the return; StopMotion on a failure). The result is drawn on view A in mm with
its +/- and accuracy index; an unreliable one says what to do. "Save" writes the stereo pair
(re-measurable) and a capture of view A whose sidecar holds the results; "Open pair…"
re-measures a saved pair without the robot. View > "Undistort" is the live/capture toggle.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
from PySide6.QtCore import QObject, Qt, QTimer
from PySide6.QtGui import QAction, QKeySequence
from PySide6.QtWidgets import (
    QComboBox,
    QDockWidget,
    QDoubleSpinBox,
    QFileDialog,
    QHBoxLayout,
    QLabel,
    QPushButton,
    QVBoxLayout,
    QWidget,
)

from ppcm_gui.console.camera_service import Frame
from ppcm_gui.console.capture_service import CaptureContext
from ppcm_gui.core import paths
from ppcm_gui.inspection import InspectionError
from ppcm_gui.inspection.capture import CaptureError
from ppcm_gui.measurement import record
from ppcm_gui.measurement.acquisition import AcquisitionSettings, Phase, StereoAcquisition
from ppcm_gui.measurement.baseline import MAX_BASELINE_MM, MIN_BASELINE_MM
from ppcm_gui.measurement.lens import LensChoice, UndistortedCapture, choose_lens
from ppcm_gui.measurement.measure import PointSet
from ppcm_gui.measurement.motion_error import TendonErrorModel
from ppcm_gui.measurement.multiview import MultiPointSet, mark_views
from ppcm_gui.measurement.uncertainty import MeasuredValue
from ppcm_gui.widgets.measure import KINDS, NEED, MarkCanvas, compute
from ppcm_gui.widgets.scrolling import scrolling

TICK_MS = 20


def calibration_dir() -> Path:
    return paths.config_dir() / "calibrations"


class MeasurePanel(QWidget):
    """View A with marks and the result, the kind, and the measure-mode buttons."""

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.canvas = MarkCanvas(np.zeros((180, 320, 3), np.uint8))
        self.kind = QComboBox()
        self.kind.addItems(KINDS)
        self.baseline = QDoubleSpinBox()
        self.baseline.setRange(MIN_BASELINE_MM, MAX_BASELINE_MM)
        self.baseline.setSingleStep(0.5)
        self.baseline.setValue(2.5)
        self.baseline.setSuffix(" mm")
        self.baseline.setToolTip("Sideways move of the tip for view B: larger is more precise")
        self.take = QPushButton("Take view B")
        self.take.setToolTip("Move the tip by a small sideways baseline, grab view B, return")
        self.cancel = QPushButton("Cancel")
        self.undo = QPushButton("Undo mark")
        self.save = QPushButton("Save")
        self.save.setToolTip("Save the stereo pair and a capture of view A with the results")
        self.open_pair = QPushButton("Open pair…")
        self.status = QLabel("Measure: press M on the live view")
        self.status.setWordWrap(True)
        self.result = QLabel("")
        self.result.setWordWrap(True)
        self.result.setObjectName("measure_result")
        row = QHBoxLayout()
        for w in (
            self.kind, self.baseline, self.take, self.cancel, self.undo, self.save, self.open_pair
        ):  # fmt: skip
            row.addWidget(w)
        lay = QVBoxLayout(self)
        lay.addWidget(self.canvas, 1)
        lay.addLayout(row)
        lay.addWidget(self.status)
        lay.addWidget(self.result)


class MeasureMode(QObject):
    """The window's measure mode (see the module docstring)."""

    def __init__(self, window: Any) -> None:
        super().__init__(window)
        self.window = window
        self.panel = MeasurePanel()
        self.dock = QDockWidget("Measure", window)
        self.dock.setObjectName("dock_measure")
        self.dock.setWidget(scrolling(self.panel, "measure"))  # fits a 1366x768 screen
        window.addDockWidget(Qt.DockWidgetArea.RightDockWidgetArea, self.dock)
        window.tabifyDockWidget(window.docks["arcs"], self.dock)
        window.docks["arcs"].raise_()
        window.docks["measure"] = self.dock
        self.acquisition: StereoAcquisition | None = None
        self._ignored0 = 0  # window.teleop_ignored when the lock began
        self.points: PointSet | MultiPointSet | None = None
        # The matching runs here, off the GUI thread; the sequence's update (GUI timer) collects
        # its result (0.3-0.7 s per view for a handful of marks).
        self.executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="measure-match")
        self.result: MeasuredValue | None = None
        self.image_a: np.ndarray | None = None
        self.lens: LensChoice | None = None
        self.undistort: UndistortedCapture | None = None
        self._undistorted: tuple[Frame, Frame] | None = None  # (raw, shown) of the newest
        self.timer = QTimer(self)
        self.timer.setInterval(TICK_MS)
        self.timer.timeout.connect(self.tick)
        p = self.panel
        p.take.clicked.connect(self.take_view_b)
        p.cancel.clicked.connect(lambda: self.cancel())
        p.undo.clicked.connect(self.undo_mark)
        p.save.clicked.connect(self.save)
        p.open_pair.clicked.connect(self.open_pair)
        p.kind.currentTextChanged.connect(lambda _k: self.remeasure())
        p.canvas.clicked.connect(self._clicked)
        self.act_measure = self._action(
            "Measure", self.enter, "M", "Measure in mm on the live view (M)"
        )
        self.act_undistort = QAction("Undistort", window)
        self.act_undistort.setCheckable(True)
        self.act_undistort.setShortcut(QKeySequence("U"))
        self.act_undistort.setToolTip("Show and capture undistorted pictures (calibrated lens) (U)")
        self.act_undistort.toggled.connect(self.set_undistort)
        window.addAction(self.act_undistort)
        window.toolbar.insertAction(window.act_freeze, self.act_measure)
        view = next(a.menu() for a in window.menuBar().actions() if a.text() == "&View")
        view.insertAction(view.actions()[0], self.act_undistort)
        view.insertAction(self.act_undistort, self.act_measure)
        # An emergency stop or a dead worker ends the sequence with nothing but the stop.
        window.estop_button.clicked.connect(lambda: self.cancel(return_tip=False))
        for sc in window.estop_shortcuts:
            sc.activated.connect(lambda: self.cancel(return_tip=False))
        window.bridge.workerDied.connect(lambda *_a: self.cancel(return_tip=False))
        self._buttons()

    def _action(self, text: str, slot: Any, key: str, tip: str) -> QAction:
        act = QAction(text, self.window)
        act.setShortcut(QKeySequence(key))
        act.setShortcutContext(Qt.ShortcutContext.WindowShortcut)
        act.setToolTip(tip)
        act.triggered.connect(slot)
        self.window.addAction(act)
        return act

    def _say(self, text: str) -> None:
        self.panel.status.setText(text)

    def _buttons(self) -> None:
        busy = self.acquisition is not None and self.acquisition.busy
        p = self.panel
        p.take.setEnabled(not busy and self.image_a is not None and self.points is None)
        p.cancel.setEnabled(busy)
        p.undo.setEnabled(not busy and bool(p.canvas.marks))
        p.save.setEnabled(not busy and self.result is not None)

    # ------------------------------------------------------------------ lens
    def choose_lens(self, size: tuple[int, int]) -> LensChoice:
        return choose_lens(calibration_dir(), self.window.camera.spec, size)

    # ------------------------------------------------------------------ entering, marking
    def enter(self) -> bool:
        """Freeze the live view as view A and start marking."""
        if self.acquisition is not None and self.acquisition.busy:
            return False
        frame = self.window.camera.latest()
        if frame is None:
            self._say("Measure: no camera frame yet")
            self.dock.show()
            return False
        h, w = frame.image.shape[:2]
        self.lens = self.choose_lens((w, h))
        self.window.act_freeze.setChecked(True)
        self.image_a = np.array(frame.image)
        self.points = self.result = None
        self.acquisition = None
        c = self.panel.canvas
        c.set_image(self.image_a)
        c.marks.clear()
        c.overlay = []
        self.panel.result.setText("")
        self.dock.show()
        self.dock.raise_()
        if not self.lens.ok:
            self._say(f"Measure: {self.lens.source}")
        else:
            self._say(
                f"Mark the points on view A ({self.lens.source}), then Take view B. "
                "Hold the robot still."
            )
        self._buttons()
        return True

    def _clicked(self, u: float, v: float) -> None:
        busy = self.acquisition is not None and self.acquisition.busy
        if busy or self.image_a is None:
            return
        self.panel.canvas.add_mark(u, v)
        if self.points is not None:
            self.points = mark_views(self.points.views, np.array(self.panel.canvas.marks))
            self.remeasure()
        self._buttons()

    def undo_mark(self) -> None:
        c = self.panel.canvas
        if c.marks:
            c.marks.pop()
            c.update()
        if self.points is not None and c.marks:
            self.points = mark_views(self.points.views, np.array(c.marks))
            self.remeasure()
        self._buttons()

    # ------------------------------------------------------------------ the robot's part
    def take_view_b(self) -> bool:
        w = self.window
        marks = np.array(self.panel.canvas.marks, dtype=float).reshape(-1, 2)
        kind = self.panel.kind.currentText()
        if self.image_a is None or self.lens is None or self.lens.lens is None:
            self._say("Measure: press M first (and calibrate the camera)")
            return False
        if len(marks) < NEED[kind]:
            self._say(f"{kind}: mark at least {NEED[kind]} points ({len(marks)} so far)")
            return False
        if w.bridge.latest is None:
            self._say("Measure: not connected to the robot")
            return False
        scene = w.camera.scene
        clearance = getattr(scene, "clearance", None)
        cfg = w.config
        self.acquisition = StereoAcquisition(
            w.model,
            self.lens.lens,
            TendonErrorModel.from_config(cfg),
            self.image_a,
            marks,
            time.perf_counter(),
            clearance=clearance,
            settings=AcquisitionSettings(baseline_mm=self.panel.baseline.value()),
            kappa_max=np.array([s.kappa_max_per_mm for s in cfg.sections]),
            log=self._say,
            executor=self.executor,
        )
        self._lock_teleop()
        self.timer.start()
        self._buttons()
        return True

    # While the sequence moves the robot, teleoperation is ignored (its commands would override
    # the GoToConfiguration and the pair would be measured with a pose it did not plan).
    TELEOP_NOTE = "Teleoperation locked while measure mode moves the robot (Cancel ends it)"

    def _lock_teleop(self) -> None:
        w = self.window
        w.teleop_lock = "measure"
        self._ignored0 = w.teleop_ignored
        w.statusBar().showMessage(self.TELEOP_NOTE)

    def _unlock_teleop(self) -> None:
        """Release the lock; inputs held through it must return to neutral first (a stick
        still deflected must not move the robot the moment the sequence ends)."""
        w = self.window
        if w.teleop_lock is None:
            return
        for device in w.teleop.devices:
            device.release_all()
        w.hub.arbiter.block("joystick")  # unblocked by the hub once the stick is neutral
        w.hub.arbiter.release("keyboard")
        w.teleop_lock = None
        w.statusBar().clearMessage()

    def _teleop_note(self) -> str:
        n = self.window.teleop_ignored - self._ignored0
        return f"; teleoperation locked ({n} inputs ignored)" if n else "; teleoperation locked"

    def tick(self) -> None:
        acq = self.acquisition
        if acq is None:
            self.timer.stop()
            self._unlock_teleop()
            return
        frame = self.window.camera.latest()
        for command in acq.update(self.window.bridge.latest, frame, time.perf_counter()):
            self.window.bridge.send(command)
        if acq.busy:
            if acq.phase is not Phase.RETURNING:
                self.panel.status.setText(f"Measure: {acq.phase.value}…{self._teleop_note()}")
            return
        self.timer.stop()
        self._unlock_teleop()
        if acq.phase is Phase.FAILED:
            self._say(f"Measure failed: {acq.failure}")
        else:
            self.points = acq.points
            self.remeasure()
            self._say(acq.log[-1] if acq.log else "done")
        self._buttons()

    def cancel(self, *, return_tip: bool = True) -> None:
        acq = self.acquisition
        if acq is None or not acq.busy:
            return
        for command in acq.cancel(return_tip=return_tip):
            self.window.bridge.send(command)
        self.timer.stop()
        self._unlock_teleop()
        self._say(f"Measure: {acq.failure}")
        self._buttons()

    # ------------------------------------------------------------------ results
    def remeasure(self) -> MeasuredValue | None:
        """The chosen measurement on the matched points (no robot: a kind change or new mark)."""
        if self.points is None:
            return None
        kind = self.panel.kind.currentText()
        res, text = compute(self.points, kind)
        self.result = res
        self.panel.result.setText(text)
        self.panel.canvas.overlay = [text] if res is None else overlay_lines(res)
        self.panel.canvas.overlay_ok = res is not None and res.reliable
        self.panel.canvas.update()
        self._buttons()
        return res

    def save(self) -> Path | None:
        """The pair under ``<folder>/measurements`` and a capture of view A with the results."""
        w = self.window
        if self.points is None or self.result is None:
            return None
        session = w.inspection.session
        folder = session.folder if session is not None else w.capture_dir
        stem = "meas_" + datetime.now().strftime("%Y%m%d_%H%M%S_%f")
        try:
            pair_path = record.save_views(folder / "measurements", stem, self.points.views)
            entry = record.sidecar_entry(
                str(pair_path.relative_to(folder)), self.points, [self.result]
            )
            context = CaptureContext(
                camera=w.camera.description,
                frame_seq=0,
                rotation_cw_deg=w.video.rotation,
                frozen=True,
                section=w.teleop.section,
                mode=w.hub.mode,
            )
            cap = w.captures.capture(
                self.points.pair.image_a, w.bridge.latest, context, session,
                extra={"measurement": entry},
            )  # fmt: skip
        except (CaptureError, InspectionError, OSError) as exc:
            self._say(f"Measure: not saved: {exc}")
            return None
        if session is not None:
            w.inspection.panel.refresh()
        w.strip.add_capture(self.points.pair.image_a, cap.image_path)
        self._say(f"saved {cap.image_path.name} and {pair_path.name}")
        return Path(cap.image_path)

    def open_pair(self, path: str | Path | None = None) -> bool:
        """Re-measure a saved pair (its marks are placed again by the inspector)."""
        if path is None:
            path, _ = QFileDialog.getOpenFileName(
                self.window, "Open stereo pair", str(self.window.capture_dir), "*.pair.json"
            )
            if not path:
                return False
        try:
            views = record.load_views(path)
        except record.PairFileError as exc:
            self._say(f"Measure: {exc}")
            return False
        self.acquisition = None
        self.image_a = np.array(views[0].image_a)
        self.panel.canvas.set_image(self.image_a)
        self.panel.canvas.marks.clear()
        none = np.zeros((0, 2))
        self.points = (
            PointSet(views[0], none, [])
            if len(views) == 1
            else MultiPointSet(views, none, [[] for _ in views])
        )
        self.result = None
        self.dock.show()
        self.dock.raise_()
        self._say(f"re-measuring {Path(path).name}: mark the points")
        self._buttons()
        return True

    # ------------------------------------------------------------------ undistortion
    def set_undistort(self, on: bool) -> None:
        self.undistort = None
        self._undistorted = None
        if not on:
            return
        frame = self.window.camera.latest()
        if frame is None:
            self.window.statusBar().showMessage("undistort: no camera frame yet", 5000)
            self.act_undistort.setChecked(False)
            return
        h, w = frame.image.shape[:2]
        choice = self.choose_lens((w, h))
        if not choice.ok:
            self.window.statusBar().showMessage(f"undistort: {choice.source}", 8000)
            self.act_undistort.setChecked(False)
            return
        self.undistort = UndistortedCapture(choice)
        self.window.statusBar().showMessage(f"undistorted view: {choice.source}", 5000)

    def live_frame(self, frame: Frame | None) -> Frame | None:
        """The frame the live view shows: undistorted when the toggle is on (cached per frame)."""
        und = self.undistort
        if und is None or frame is None:
            return frame
        if self._undistorted is not None and self._undistorted[0].seq == frame.seq:
            return self._undistorted[1]
        try:
            out = Frame(und.image(frame.image), frame.seq, frame.t)
        except ValueError as exc:  # the camera changed size: the lens no longer fits
            self.window.statusBar().showMessage(f"undistort off: {exc}", 8000)
            self.act_undistort.setChecked(False)
            return frame
        self._undistorted = (frame, out)
        return out

    def raw_image(self, shown: Frame) -> np.ndarray:
        """The raw (distorted) image of the frame the live view shows."""
        if self._undistorted is not None and self._undistorted[1] is shown:
            return self._undistorted[0].image
        return shown.image

    def for_capture(self, raw: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        """(image to save, sidecar extra) of a capture; the raw frame is kept beside it."""
        und = self.undistort
        if und is None:
            return raw, {"undistortion": {"undistorted": False}}
        return und.image(raw), {"undistortion": und.sidecar()}


def overlay_lines(res: MeasuredValue) -> list[str]:
    """What view A shows of a result: value +/- in mm with its accuracy index, then the
    reliability and, when unreliable, the advice (short lines: the canvas is small)."""
    lines = [
        f"{res.kind} {res.value:.2f} ± {res.plus_minus:.2f} {res.unit}",
        f"accuracy index {res.accuracy_index:.0f} %" + ("" if res.reliable else "  UNRELIABLE"),
    ]
    if not res.reliable and res.advice:
        lines += [part.strip() for part in res.advice.split(":", 1)]
    return lines


def install_measure(window: Any) -> MeasureMode:
    return MeasureMode(window)
