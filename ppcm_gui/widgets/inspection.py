"""Inspection widgets: new-session dialog, plan dock, observation/annotation editor.

Views only: every change goes through :mod:`ppcm_gui.inspection` (which writes atomically), so
the widgets hold no state that a crash could lose. The console wires them in with
``InspectionDock(store)`` (signals ``sessionChanged``, ``currentPointChanged``,
``reportWritten``) and ``annotate_capture(parent, path, session)``. Reports are written by a
:class:`ppcm_gui.inspection.report_job.ReportJob` thread; the dock only shows its progress and
result.
"""

import html
from pathlib import Path

from PySide6.QtCore import QObject, Qt, QUrl, Signal
from PySide6.QtGui import (
    QBrush,
    QColor,
    QDesktopServices,
)
from PySide6.QtWidgets import (
    QDockWidget,
    QHBoxLayout,
    QInputDialog,
    QLabel,
    QListWidget,
    QListWidgetItem,
    QMessageBox,
    QProgressBar,
    QPushButton,
    QVBoxLayout,
    QWidget,
)

from ppcm_gui.inspection import (
    InspectionError,
    Session,
    SessionStore,
    blade_label,
    classification_label,
)
from ppcm_gui.inspection.report_job import ReportJob
from ppcm_gui.widgets.observation import ObservationDialog, annotate_capture
from ppcm_gui.widgets.report_pdf import write_report_pdf
from ppcm_gui.widgets.session_dialog import FREE, SessionDialog, new_session
from ppcm_gui.widgets.theme import DANGER, OK, TEXT_DIM

__all__ = [
    "FREE",
    "InspectionDock",
    "InspectionPanel",
    "ObservationDialog",
    "SessionDialog",
    "annotate_capture",
    "new_session",
]


class InspectionPanel(QWidget):
    """Session header, the plan with visited marks, the session's captures and the actions."""

    sessionChanged = Signal(object)  # Session | None
    currentPointChanged = Signal(int)  # plan index, FREE (-1) for free captures
    reportWritten = Signal(str)  # path of the report just written

    def __init__(self, store: SessionStore, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.store = store
        self._session: Session | None = None
        self.header = QLabel("No inspection session")
        self.header.setWordWrap(True)
        self.points = QListWidget()
        self.points.currentRowChanged.connect(self._row_changed)
        self.captures = QListWidget()
        self.captures.itemDoubleClicked.connect(self._annotate_item)
        self.btn_new = QPushButton("New…")
        self.btn_open = QPushButton("Open…")
        self.btn_close = QPushButton("Close")
        self.btn_next = QPushButton("Next point")
        self.btn_report = QPushButton("Report")
        self.btn_report.setToolTip("Write the self-contained HTML report (in the background)")
        self.btn_pdf = QPushButton("PDF")
        self.btn_pdf.setToolTip("Write the report as PDF (in the background)")
        self.btn_new.clicked.connect(self.new_session)
        self.btn_open.clicked.connect(self.open_session)
        self.btn_close.clicked.connect(self.close_session)
        self.btn_next.clicked.connect(self.next_point)
        self.btn_report.clicked.connect(lambda: self.write_report("html"))
        self.btn_pdf.clicked.connect(lambda: self.write_report("pdf"))
        row = QHBoxLayout()
        for b in (self.btn_new, self.btn_open, self.btn_close):
            row.addWidget(b)
        row2 = QHBoxLayout()
        row2.addWidget(self.btn_next)
        row2.addWidget(self.btn_report)
        row2.addWidget(self.btn_pdf)
        self.progress = QProgressBar()
        self.progress.setFormat("report: %v of %m captures")
        self.progress.hide()
        self.notice = ReportNotice(self)
        self.notice.hide()
        self._job: ReportJob | None = None
        self._job_signals: _JobSignals | None = None
        lay = QVBoxLayout(self)
        lay.addWidget(self.header)
        lay.addLayout(row)
        lay.addWidget(QLabel("Plan"))
        lay.addWidget(self.points, 2)
        lay.addLayout(row2)
        lay.addWidget(self.progress)
        lay.addWidget(self.notice)
        lay.addWidget(QLabel("Captures (double-click to annotate)"))
        lay.addWidget(self.captures, 1)
        self._updating = False
        self.refresh()

    # ----- session
    @property
    def session(self) -> Session | None:
        return self._session

    def set_session(self, session: Session | None) -> None:
        self._session = session
        self.refresh()
        self.sessionChanged.emit(session)

    def reopen_last(self) -> Session | None:
        """Reopen the session a crash (or a plain exit) left open; call once at start-up."""
        session = self.store.reopen_last()
        if session is not None:
            self.set_session(session)
        return session

    def new_session(self) -> None:
        session = new_session(self, self.store)
        if session is not None:
            self.set_session(session)

    def open_session(self) -> None:
        summaries = self.store.list_sessions()
        if not summaries:
            QMessageBox.information(self, "Open session", f"No sessions in {self.store.root}")
            return
        labels = [
            f"{s.esn} {s.module} - {s.created_utc[:16]} - {s.captures} captures"
            + (" (closed)" if s.closed else "")
            for s in summaries
        ]
        label, ok = QInputDialog.getItem(self, "Open session", "Session", labels, 0, False)
        if not ok:
            return
        try:
            session = self.store.open(summaries[labels.index(label)].folder)
            if session.closed:
                session.reopen()
        except (InspectionError, OSError) as exc:
            QMessageBox.warning(self, "Open session", str(exc))
            return
        self.set_session(session)

    def close_session(self) -> None:
        if self._session is not None:
            self._session.close()
            self.set_session(None)

    # ----- plan
    def _row_changed(self, row: int) -> None:
        if self._updating or self._session is None:
            return
        index = None if row <= 0 else row - 1
        try:
            self._session.set_current_point(index)
        except (InspectionError, OSError) as exc:
            QMessageBox.warning(self, "Plan", str(exc))
            return
        self.currentPointChanged.emit(FREE if index is None else index)
        self._refresh_header()

    def select_point(self, index: int) -> None:
        """Make plan point ``index`` (FREE for none) the target of the next capture."""
        self.points.setCurrentRow(0 if index == FREE else index + 1)

    def next_point(self) -> None:
        """Go to the first unvisited point after the current one (wrapping), if any."""
        s = self._session
        if s is None or not s.plan:
            return
        visited = s.visited()
        start = -1 if s.current_point is None else s.current_point
        n = len(s.plan)
        for step in range(1, n + 1):
            k = (start + step) % n
            if not visited[k]:
                self.select_point(k)
                return
        self.select_point((start + 1) % n)

    # ----- display
    def _refresh_header(self) -> None:
        s = self._session
        if s is None:
            self.header.setText("No inspection session")
            return
        visited = sum(s.visited())
        stage, blade, loc = s.target()
        e = html.escape
        self.header.setText(
            f"<b>{e(s.info.esn)}</b> {e(s.info.module)} - {len(s.captures)} captures, "
            f"{visited}/{len(s.plan)} points visited<br>next capture: {s.stem()}"
            f" (stage {e(stage or '-')}, blade {blade_label(blade)}, {loc})"
        )

    def refresh(self) -> None:
        """Redraw from the session (after a capture or an observation)."""
        s = self._session
        for b in (self.btn_close, self.btn_next):
            b.setEnabled(s is not None)
        for b in (self.btn_report, self.btn_pdf):
            b.setEnabled(s is not None and not self.report_running)
        self._updating = True
        try:
            self.points.clear()
            self.captures.clear()
            if s is not None:
                self.points.addItem("Free capture (session defaults)")
                for k, (p, v) in enumerate(zip(s.plan, s.visited(), strict=True)):
                    item = QListWidgetItem(f"{'✓' if v else '○'} {k + 1}. {p.label()}")
                    item.setForeground(QBrush(QColor(OK if v else TEXT_DIM)))
                    self.points.addItem(item)
                self.points.setCurrentRow(0 if s.current_point is None else s.current_point + 1)
                for c in reversed(s.captures):
                    item = QListWidgetItem(f"{c.image} - {classification_label(c.classification)}")
                    item.setData(Qt.ItemDataRole.UserRole, str(s.folder / c.image))
                    if c.classification != "no_finding":
                        item.setForeground(QBrush(QColor(DANGER)))
                    self.captures.addItem(item)
        finally:
            self._updating = False
        self._refresh_header()

    def _annotate_item(self, item: QListWidgetItem) -> None:
        if annotate_capture(self, Path(item.data(Qt.ItemDataRole.UserRole)), self._session):
            self.refresh()

    @property
    def report_running(self) -> bool:
        return self._job is not None and self._job.running

    def write_report(self, kind: str = "html") -> ReportJob | None:
        """Start writing the report (``html`` or ``pdf``) in the background; None if busy."""
        if self._session is None or self.report_running:
            return None
        signals = _JobSignals(self)  # lives in the GUI thread: the job's emits are queued
        signals.progress.connect(self._report_progress)
        signals.done.connect(self._report_done)
        self._job_signals = signals
        self._job = ReportJob(
            self._session,
            kind,
            on_progress=signals.progress.emit,
            on_done=signals.done.emit,
            pdf_writer=write_report_pdf if kind == "pdf" else None,
        )
        self.progress.setRange(0, max(1, len(self._session.captures)))
        self.progress.setValue(0)
        self.progress.show()
        self.notice.hide()
        for b in (self.btn_report, self.btn_pdf):
            b.setEnabled(False)
        return self._job.start()

    def _report_progress(self, done: int, total: int) -> None:
        self.progress.setRange(0, max(1, total))
        self.progress.setValue(done)

    def _report_done(self, path: Path | None, error: str) -> None:
        self.progress.hide()
        for b in (self.btn_report, self.btn_pdf):
            b.setEnabled(self._session is not None)
        self.notice.show_result(path, error)
        if path is not None and not error:
            self.reportWritten.emit(str(path))


class _JobSignals(QObject):
    """Carries a ReportJob's callbacks from its thread into the GUI thread."""

    progress = Signal(int, int)
    done = Signal(object, str)


class ReportNotice(QWidget):
    """The result of the last report; stays until dismissed, offers to open the file."""

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.path: Path | None = None
        self.text = QLabel()
        self.text.setWordWrap(True)
        self.text.setTextInteractionFlags(Qt.TextInteractionFlag.TextSelectableByMouse)
        self.btn_open = QPushButton("Open report")
        self.btn_open.clicked.connect(self.open_report)
        self.btn_dismiss = QPushButton("Dismiss")
        self.btn_dismiss.clicked.connect(self.hide)
        row = QHBoxLayout()
        row.addStretch(1)
        row.addWidget(self.btn_open)
        row.addWidget(self.btn_dismiss)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addWidget(self.text)
        lay.addLayout(row)

    def show_result(self, path: Path | None, error: str) -> None:
        self.path = None if error else path
        if error:
            self.text.setStyleSheet(f"color: {DANGER};")
            self.text.setText(error)
        else:
            self.text.setStyleSheet(f"color: {OK};")
            self.text.setText(f"Report written: {path}")
        self.btn_open.setVisible(self.path is not None)
        self.show()

    def open_report(self) -> bool:
        """Open the report in the desktop's viewer (browser / PDF reader)."""
        if self.path is None:
            return False
        return QDesktopServices.openUrl(QUrl.fromLocalFile(str(self.path)))


class InspectionDock(QDockWidget):
    """The plan panel as a dock; signals forward :class:`InspectionPanel`'s."""

    sessionChanged = Signal(object)
    currentPointChanged = Signal(int)
    reportWritten = Signal(str)

    def __init__(self, store: SessionStore, parent: QWidget | None = None) -> None:
        super().__init__("Inspection", parent)
        self.setObjectName("dock_inspection")
        self.panel = InspectionPanel(store, self)
        self.setWidget(self.panel)
        self.panel.sessionChanged.connect(self.sessionChanged)
        self.panel.currentPointChanged.connect(self.currentPointChanged)
        self.panel.reportWritten.connect(self.reportWritten)

    @property
    def session(self) -> Session | None:
        return self.panel.session


# ----------------------------------------------------------------- observation editor
