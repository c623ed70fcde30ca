"""Calibration progress: a non-modal, cancellable dialog driven by the snapshots' view.

Non-modal on purpose: Space/Esc (emergency stop) and the rest of the window stay live while
the grippers are open and the tendons are being tensioned.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from PySide6.QtCore import Qt
from PySide6.QtWidgets import QProgressDialog, QWidget

from ppcm_gui.core.snapshot import CalibrationState, CalibrationView

START_GRACE_S = 2.0  # a worker that never reports RUNNING within this has refused the start


class CalibrationProgress:
    """Owns at most one progress dialog; :meth:`show_view` is called with every snapshot."""

    def __init__(
        self, parent: QWidget, on_cancel: Callable[[], object], on_done: Callable[[str], object]
    ) -> None:
        self._parent = parent
        self._on_cancel = on_cancel
        self._on_done = on_done
        self.dialog: QProgressDialog | None = None
        self._seen_running = False
        self._started = 0.0

    def open(self) -> None:
        self.close()
        dlg = QProgressDialog(
            "Constant-force calibration: grippers open, tendons to F_ref",
            "Cancel",
            0,
            100,
            self._parent,
        )
        dlg.setWindowTitle("Calibration")
        dlg.setWindowModality(Qt.WindowModality.NonModal)
        dlg.setAutoClose(False)
        dlg.setAutoReset(False)
        dlg.setMinimumDuration(0)
        dlg.canceled.connect(self._on_cancel)
        dlg.show()
        self.dialog = dlg
        self._seen_running = False
        self._started = time.perf_counter()

    def show_view(self, cal: CalibrationView) -> None:
        dlg = self.dialog
        if dlg is None:
            return
        if cal.state == CalibrationState.RUNNING:
            self._seen_running = True
            dlg.setValue(round(cal.progress * 100))
            if cal.message:
                dlg.setLabelText(cal.message)
        elif self._seen_running or time.perf_counter() - self._started > START_GRACE_S:
            self.close()
            self._on_done(f"calibration: {cal.state.value}. {cal.message}")

    def close(self) -> None:
        dlg, self.dialog = self.dialog, None
        if dlg is not None:
            dlg.close()
            dlg.deleteLater()
