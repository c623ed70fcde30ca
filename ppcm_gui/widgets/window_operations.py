"""The operator's file operations: capture, annotate, go to a view, report, recording,
screenshots, data folder and the Help dialogs.

A mixin of the main window. Saving is the capture service's job
(:class:`~ppcm_gui.console.capture_service.CaptureService`); this module only collects what
the window shows (frame, rotation, section, mode) and reports the outcome.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PySide6.QtCore import Qt, QUrl
from PySide6.QtGui import QDesktopServices, QImage
from PySide6.QtWidgets import QFileDialog, QMessageBox

from ppcm_gui.console.capture_service import CaptureContext
from ppcm_gui.core import paths
from ppcm_gui.core.commands import StartCalibration, Straighten
from ppcm_gui.inspection import InspectionError, goto_saved_view
from ppcm_gui.inspection.capture import CaptureError, SnapshotTelemetryRecorder
from ppcm_gui.inspection.report_job import ReportJob
from ppcm_gui.widgets.inspection import annotate_capture


def qimage_to_rgb(image: QImage) -> np.ndarray:
    """A deep RGB copy of a QImage (for window screenshots)."""
    img = image.convertToFormat(QImage.Format.Format_RGB888)
    w, h, bpl = img.width(), img.height(), img.bytesPerLine()
    buf = np.frombuffer(img.constBits(), dtype=np.uint8, count=bpl * h).reshape(h, bpl)
    return buf[:, : 3 * w].reshape(h, w, 3).copy()


class WindowOperations:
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
        context = CaptureContext(
            camera=self.camera.description if self.camera.running else "",
            frame_seq=frame.seq,
            rotation_cw_deg=self.video.rotation,
            frozen=self.video.frozen,
            section=self.teleop.section,
            mode=self.hub.mode,
        )
        session = self.inspection.session
        raw_image = self.measure.raw_image(frame)
        image, extra = self.measure.for_capture(raw_image)  # s16: undistortion toggle
        try:
            cap = self.captures.capture(image, self.bridge.latest, context, session, extra=extra)
            if self.measure.undistort is not None:
                self.measure.undistort.save_raw(cap.image_path, raw_image)
        except (CaptureError, InspectionError, OSError) as exc:
            QMessageBox.warning(self, "Capture failed", str(exc))
            return
        if session is not None:
            self.inspection.panel.refresh()
        self.last_capture = cap
        self.strip.add_capture(image, cap.image_path)
        self.statusBar().showMessage(f"captured {cap.image_path}", 5000)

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

    def save_window_screenshot(self) -> Path | None:
        img = qimage_to_rgb(self.grab().toImage())
        try:
            cap = self.captures.screenshot(img)
        except CaptureError as exc:
            QMessageBox.warning(self, "Screenshot failed", str(exc))
            return None
        self.statusBar().showMessage(f"window screenshot {cap.image_path}", 5000)
        return cap.image_path

    def set_recording(self, on: bool) -> None:
        if on and self.recorder is None:
            try:
                self.recorder = SnapshotTelemetryRecorder(self.capture_dir / "telemetry")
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
