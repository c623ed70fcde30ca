"""Inspection widgets: new-session dialog, plan dock, observation/annotation editor.

Views only: every change goes through :mod:`ppcm_gui.inspection` (which writes atomically), so
the widgets hold no state that a crash could lose. The console wires them in with
``InspectionDock(store)`` (signals ``sessionChanged``, ``currentPointChanged``,
``reportWritten``) and ``annotate_capture(parent, path, session)``. Reports are written by a
:class:`~ppcm_gui.inspection.report_job.ReportJob` thread; the dock shows its progress and result.
"""

from __future__ import annotations

import html
import math
from pathlib import Path

from PySide6.QtCore import QObject, QPointF, QRectF, Qt, QUrl, Signal
from PySide6.QtGui import (
    QBrush,
    QColor,
    QDesktopServices,
    QImage,
    QPainterPath,
    QPen,
    QPixmap,
    QPolygonF,
)
from PySide6.QtWidgets import (
    QAbstractItemView,
    QButtonGroup,
    QCheckBox,
    QComboBox,
    QDialog,
    QDialogButtonBox,
    QDockWidget,
    QFormLayout,
    QGraphicsItem,
    QGraphicsPathItem,
    QGraphicsPixmapItem,
    QGraphicsScene,
    QGraphicsSimpleTextItem,
    QGraphicsView,
    QHBoxLayout,
    QHeaderView,
    QInputDialog,
    QLabel,
    QLineEdit,
    QListWidget,
    QListWidgetItem,
    QMessageBox,
    QPlainTextEdit,
    QProgressBar,
    QPushButton,
    QTableWidget,
    QVBoxLayout,
    QWidget,
)

from ppcm_gui.inspection import (
    CLASSIFICATIONS,
    DISPOSITIONS,
    LOCATIONS,
    MODULES,
    InspectionError,
    Mark,
    Observation,
    PlanPoint,
    Session,
    SessionInfo,
    SessionStore,
    blade_label,
    classification_label,
    read_sidecar,
    write_observation,
)
from ppcm_gui.inspection.report_job import ReportJob
from ppcm_gui.widgets.theme import ACCENT, DANGER, OK, TEXT_DIM

FREE = -1  # "no plan point": captures are named from the session defaults


def _parse_percent(text: str) -> float | None:
    text = text.strip().rstrip("%").strip()
    if not text:
        return None
    try:
        return float(text)
    except ValueError:
        raise InspectionError(
            f"percent inspected = {text!r}: expected a number [0, 100] or empty (not stated)"
        ) from None


def _parse_blade(text: str, where: str) -> int | None:
    text = text.strip()
    if not text:
        return None
    try:
        return int(text)
    except ValueError:
        raise InspectionError(
            f"{where} blade = {text!r}: expected a whole number [0, 9999] or empty"
        ) from None


# ----------------------------------------------------------------- new session


class SessionDialog(QDialog):
    """ESN, module, default stage/blade/location, operator and the plan of points to visit."""

    PLAN_COLUMNS = ("Stage", "Blade", "Location", "Note")

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setWindowTitle("New inspection session")
        self.esn = QLineEdit()
        self.esn.setPlaceholderText("engine serial number")
        self.module = QComboBox()
        self.module.setEditable(True)
        self.module.addItems(MODULES)
        self.module.setCurrentText("HPC")
        self.stage = QLineEdit()
        self.blade = QLineEdit()
        self.blade.setPlaceholderText("empty: not a single blade")
        self.location = QComboBox()
        self.location.addItems(LOCATIONS)
        self.operator = QLineEdit()
        self.engine_model = QLineEdit()
        self.engine_model.setPlaceholderText("e.g. V2500-A5")
        self.work_order = QLineEdit()
        self.scope = QLineEdit()
        self.scope.setPlaceholderText("what the task card asks to inspect")
        self.percent = QLineEdit()
        self.percent.setPlaceholderText("percent of the component inspected (empty: not stated)")
        form = QFormLayout()
        form.addRow("Engine model", self.engine_model)
        form.addRow("Engine serial (ESN)", self.esn)
        form.addRow("Module", self.module)
        form.addRow("Stage", self.stage)
        form.addRow("Blade", self.blade)
        form.addRow("Location", self.location)
        form.addRow("Operator", self.operator)
        form.addRow("Work order", self.work_order)
        form.addRow("Inspection scope", self.scope)
        form.addRow("Percent inspected", self.percent)

        self.plan = QTableWidget(0, len(self.PLAN_COLUMNS))
        self.plan.setHorizontalHeaderLabels(self.PLAN_COLUMNS)
        self.plan.horizontalHeader().setSectionResizeMode(3, QHeaderView.ResizeMode.Stretch)
        self.plan.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        add, remove = QPushButton("Add point"), QPushButton("Remove point")
        add.clicked.connect(lambda: self.add_point())
        remove.clicked.connect(self.remove_selected)
        row = QHBoxLayout()
        row.addWidget(add)
        row.addWidget(remove)
        row.addStretch(1)

        self.error = QLabel()
        self.error.setStyleSheet(f"color: {DANGER};")
        self.error.setWordWrap(True)
        buttons = QDialogButtonBox(
            QDialogButtonBox.StandardButton.Ok | QDialogButtonBox.StandardButton.Cancel
        )
        buttons.accepted.connect(self.accept)
        buttons.rejected.connect(self.reject)
        lay = QVBoxLayout(self)
        lay.addLayout(form)
        lay.addWidget(QLabel("Plan (points to visit, in order)"))
        lay.addWidget(self.plan, 1)
        lay.addLayout(row)
        lay.addWidget(self.error)
        lay.addWidget(buttons)
        self.resize(620, 520)
        self._info: SessionInfo | None = None

    def add_point(self, point: PlanPoint | None = None) -> None:
        r = self.plan.rowCount()
        self.plan.insertRow(r)
        p = point or PlanPoint(self.stage.text().strip() or "1", None, "LE")
        for col, text in ((0, p.stage), (1, "" if p.blade is None else str(p.blade)), (3, p.note)):
            self.plan.setCellWidget(r, col, QLineEdit(text))
        loc = QComboBox()
        loc.addItems(LOCATIONS)
        loc.setCurrentText(p.location)
        self.plan.setCellWidget(r, 2, loc)

    def remove_selected(self) -> None:
        for r in sorted({i.row() for i in self.plan.selectedIndexes()}, reverse=True):
            self.plan.removeRow(r)

    def _cell(self, r: int, c: int) -> str:
        w = self.plan.cellWidget(r, c)
        return w.currentText() if isinstance(w, QComboBox) else w.text()

    def session_info(self) -> SessionInfo:
        """The entered fields, validated (raises InspectionError naming the bad field)."""
        plan = []
        for r in range(self.plan.rowCount()):
            where = f"plan point {r + 1}"
            try:
                plan.append(
                    PlanPoint(
                        self._cell(r, 0).strip(),
                        _parse_blade(self._cell(r, 1), where),
                        self._cell(r, 2),
                        self._cell(r, 3).strip(),
                    )
                )
            except InspectionError as exc:
                raise InspectionError(f"{where}: {exc}") from None
        return SessionInfo(
            esn=self.esn.text().strip(),
            module=self.module.currentText().strip(),
            stage=self.stage.text().strip(),
            blade=_parse_blade(self.blade.text(), "session"),
            location=self.location.currentText(),
            operator=self.operator.text().strip(),
            plan=tuple(plan),
            engine_model=self.engine_model.text().strip(),
            work_order=self.work_order.text().strip(),
            scope=self.scope.text().strip(),
            percent_inspected=_parse_percent(self.percent.text()),
        )

    def accept(self) -> None:
        try:
            self._info = self.session_info()
        except InspectionError as exc:
            self.error.setText(str(exc))
            return
        super().accept()

    @property
    def info(self) -> SessionInfo | None:
        """The accepted fields (None until OK succeeded)."""
        return self._info


def new_session(parent: QWidget | None, store: SessionStore) -> Session | None:
    dlg = SessionDialog(parent)
    if dlg.exec() != QDialog.DialogCode.Accepted or dlg.info is None:
        return None
    return store.create(dlg.info)


# ----------------------------------------------------------------- plan dock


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
            self._session, kind, on_progress=signals.progress.emit, on_done=signals.done.emit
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


def _mark_items(mark: Mark, pen: QPen, scale: float) -> list[QGraphicsItem]:
    """Graphics items drawing one mark in image coordinates (arrow head sized to the view)."""
    p0, p1 = QPointF(mark.x0, mark.y0), QPointF(mark.x1, mark.y1)
    path = QPainterPath()
    if mark.kind == "rect":
        path.addRect(QRectF(p0, p1).normalized())
    else:
        path.moveTo(p0)
        path.lineTo(p1)
        if mark.kind == "arrow" and mark.length_px > 0:
            ang = math.atan2(mark.y1 - mark.y0, mark.x1 - mark.x0)
            head = 12.0 * scale
            pts = [p1] + [
                QPointF(p1.x() - head * math.cos(ang + a), p1.y() - head * math.sin(ang + a))
                for a in (0.4, -0.4)
            ]
            path.addPolygon(QPolygonF([*pts, p1]))
    item = QGraphicsPathItem(path)
    item.setPen(pen)
    items: list[QGraphicsItem] = [item]
    if mark.kind == "line":
        text = QGraphicsSimpleTextItem(f"{mark.length_px:.0f} px")
        text.setBrush(QBrush(pen.color()))
        text.setScale(scale)
        text.setPos(p1 + QPointF(4 * scale, 4 * scale))
        items.append(text)
    return items


class MarkCanvas(QGraphicsView):
    """The untouched capture with the marks drawn over it; drag to add a mark."""

    marksChanged = Signal()

    def __init__(self, image: QImage, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setScene(QGraphicsScene(self))
        self.pixmap = QGraphicsPixmapItem(QPixmap.fromImage(image))
        self.scene().addItem(self.pixmap)
        self.image_size = (image.width(), image.height())
        self.setSceneRect(QRectF(0, 0, *self.image_size))
        self.tool = "line"
        self.marks: list[Mark] = []
        self._items: list[QGraphicsItem] = []
        self._start: QPointF | None = None
        self._preview: list[QGraphicsItem] = []
        self.pen = QPen(QColor(ACCENT))
        self.pen.setCosmetic(True)
        self.pen.setWidthF(2.0)

    def _scale(self) -> float:
        """Image pixels per screen pixel, so labels and arrow heads keep a readable size."""
        m = self.transform().m11()
        return 1.0 / m if m > 0 else 1.0

    def resizeEvent(self, event) -> None:
        super().resizeEvent(event)
        self.fitInView(self.pixmap, Qt.AspectRatioMode.KeepAspectRatio)
        self._redraw()

    def image_point(self, view_pos) -> QPointF:
        """Scene (= image pixel) coordinates of a viewport position, clamped to the image."""
        p = self.mapToScene(view_pos)
        w, h = self.image_size
        return QPointF(min(max(p.x(), 0.0), w), min(max(p.y(), 0.0), h))

    def set_marks(self, marks: list[Mark]) -> None:
        self.marks = list(marks)
        self._redraw()
        self.marksChanged.emit()

    def add_mark(self, mark: Mark) -> None:
        mark.check_inside(*self.image_size)
        self.marks.append(mark)
        self._redraw()
        self.marksChanged.emit()

    def undo(self) -> None:
        if self.marks:
            self.marks.pop()
            self._redraw()
            self.marksChanged.emit()

    def _redraw(self) -> None:
        for it in self._items:
            self.scene().removeItem(it)
        self._items = []
        for m in self.marks:
            for it in _mark_items(m, self.pen, self._scale()):
                self.scene().addItem(it)
                self._items.append(it)

    def _clear_preview(self) -> None:
        for it in self._preview:
            self.scene().removeItem(it)
        self._preview = []

    def mousePressEvent(self, event) -> None:
        if event.button() == Qt.MouseButton.LeftButton:
            self._start = self.image_point(event.position().toPoint())
            event.accept()
            return
        super().mousePressEvent(event)

    def mouseMoveEvent(self, event) -> None:
        if self._start is not None:
            p = self.image_point(event.position().toPoint())
            self._clear_preview()
            m = Mark(self.tool, self._start.x(), self._start.y(), p.x(), p.y())
            for it in _mark_items(m, self.pen, self._scale()):
                self.scene().addItem(it)
                self._preview.append(it)
            event.accept()
            return
        super().mouseMoveEvent(event)

    def mouseReleaseEvent(self, event) -> None:
        if event.button() == Qt.MouseButton.LeftButton and self._start is not None:
            p = self.image_point(event.position().toPoint())
            start, self._start = self._start, None
            self._clear_preview()
            if math.hypot(p.x() - start.x(), p.y() - start.y()) >= 2.0:  # ignore clicks
                self.add_mark(Mark(self.tool, start.x(), start.y(), p.x(), p.y()))
            event.accept()
            return
        super().mouseReleaseEvent(event)


def sidecar_for(capture_path: Path | str) -> Path:
    """The sidecar of a capture given its PNG or its sidecar path."""
    p = Path(capture_path)
    return p if p.suffix == ".json" else p.with_suffix(".json")


class ObservationDialog(QDialog):
    """Classification, comment and marks for one capture; saves into its sidecar only."""

    def __init__(
        self,
        capture_path: Path | str,
        session: Session | None = None,
        parent: QWidget | None = None,
    ) -> None:
        super().__init__(parent)
        self.sidecar_path = sidecar_for(capture_path)
        self.session = session
        data = read_sidecar(self.sidecar_path)  # raises InspectionError before any widget work
        self.image_path = self.sidecar_path.parent / data["image"]["file"]
        image = QImage(str(self.image_path))
        if image.isNull():
            raise InspectionError(f"capture image {self.image_path}: cannot be read")
        obs = Observation.from_dict(data.get("observation", {}))
        self._loaded = obs
        ins = data.get("inspection", {})
        ins = ins if isinstance(ins, dict) else {}
        self._blade0 = ins.get("blade") if isinstance(ins.get("blade"), int) else None
        self.setWindowTitle(f"Observation - {self.image_path.name}")

        self.canvas = MarkCanvas(image, self)
        self.canvas.set_marks(list(obs.marks))
        self.classification = QComboBox()
        for slug in CLASSIFICATIONS:
            self.classification.addItem(classification_label(slug), slug)
        self.classification.setCurrentIndex(CLASSIFICATIONS.index(obs.classification))
        self.comment = QPlainTextEdit(obs.comment)
        self.comment.setPlaceholderText("observation, size estimate…")
        self.comment.setMaximumHeight(90)

        tools = QHBoxLayout()
        self.tool_buttons = QButtonGroup(self)
        for kind, text in (("line", "Line (length)"), ("rect", "Rectangle"), ("arrow", "Arrow")):
            b = QPushButton(text)
            b.setCheckable(True)
            b.setChecked(kind == "line")
            b.clicked.connect(lambda _=False, k=kind: setattr(self.canvas, "tool", k))
            self.tool_buttons.addButton(b)
            tools.addWidget(b)
        undo, clear = QPushButton("Undo mark"), QPushButton("Clear marks")
        undo.clicked.connect(self.canvas.undo)
        clear.clicked.connect(lambda: self.canvas.set_marks([]))
        tools.addWidget(undo)
        tools.addWidget(clear)
        tools.addStretch(1)
        self.mark_list = QLabel()
        self.mark_list.setWordWrap(True)
        self.canvas.marksChanged.connect(self._list_marks)

        where = QLabel(
            f"stage {ins.get('stage', '-')}, blade {blade_label(self._blade0)}, "
            f"{ins.get('location', '-')} - original image is never modified"
        )
        self.where = where
        self.blade = QLineEdit("" if self._blade0 is None else str(self._blade0))
        self.blade.setPlaceholderText("unknown - enter the blade number if you know it")
        self.disposition = QComboBox()
        self.disposition.addItem("not dispositioned", "")
        for d in DISPOSITIONS:
            self.disposition.addItem(d, d)
        self.disposition.setCurrentIndex(self.disposition.findData(obs.disposition))
        self.limit = QLineEdit(obs.limit)
        self.limit.setPlaceholderText("the limit judged against, e.g. EM 72-31-00 fig 601")
        default_name = obs.inspector or (session.info.operator if session is not None else "")
        self.inspector = QLineEdit(default_name)
        self.licence = QLineEdit(obs.licence)
        self.sign = QCheckBox(
            f"Signed off {obs.signed_off_utc[:16]}" if obs.signed_off else "Sign off on save"
        )
        self.sign.setChecked(obs.signed_off)
        form = QFormLayout()
        form.addRow("Blade", self.blade)
        form.addRow("Classification", self.classification)
        form.addRow("Comment", self.comment)
        form.addRow("Disposition", self.disposition)
        form.addRow("Limit", self.limit)
        form.addRow("Inspector", self.inspector)
        form.addRow("Licence no.", self.licence)
        form.addRow("", self.sign)
        self.error = QLabel()
        self.error.setStyleSheet(f"color: {DANGER};")
        buttons = QDialogButtonBox(
            QDialogButtonBox.StandardButton.Save | QDialogButtonBox.StandardButton.Cancel
        )
        buttons.accepted.connect(self.accept)
        buttons.rejected.connect(self.reject)
        lay = QVBoxLayout(self)
        lay.addWidget(where)
        lay.addWidget(self.canvas, 1)
        lay.addLayout(tools)
        lay.addWidget(self.mark_list)
        lay.addLayout(form)
        lay.addWidget(self.error)
        lay.addWidget(buttons)
        self.resize(900, 700)
        self._list_marks()

    def _list_marks(self) -> None:
        self.mark_list.setText(
            "  ".join(
                f"{k}: {m.kind} {m.length_px:.0f} px" for k, m in enumerate(self.canvas.marks, 1)
            )
            or "no marks (drag on the image to draw)"
        )

    def observation(self) -> Observation:
        """The entered verdict; a kept sign-off keeps its date unless the verdict changed."""
        obs = Observation(
            classification=self.classification.currentData(),
            comment=self.comment.toPlainText().strip(),
            marks=tuple(self.canvas.marks),
            disposition=self.disposition.currentData(),
            limit=self.limit.text().strip(),
            inspector=self.inspector.text().strip(),
            licence=self.licence.text().strip(),
        )
        return obs.signed_like(self._loaded, self.sign.isChecked())

    def accept(self) -> None:
        try:
            obs = self.observation()
            blade = _parse_blade(self.blade.text(), "capture")
            in_session = self.session is not None and any(
                c.sidecar == self.sidecar_path.name for c in self.session.captures
            )
            if blade != self._blade0:
                if not in_session:
                    raise InspectionError("the blade can only be set in the capture's session")
                self.session.set_blade(self.sidecar_path.name, blade)
                self._blade0 = blade
            if in_session:
                self.session.set_observation(self.sidecar_path.name, obs)
            else:
                write_observation(self.sidecar_path, obs)
        except (InspectionError, OSError) as exc:
            self.error.setText(str(exc))
            return
        super().accept()


def annotate_capture(
    parent: QWidget | None, capture_path: Path | str, session: Session | None = None
) -> bool:
    """Open the editor on a capture (PNG or sidecar path); True when an observation was saved."""
    try:
        dlg = ObservationDialog(capture_path, session, parent)
    except InspectionError as exc:
        QMessageBox.warning(parent, "Annotate capture", str(exc))
        return False
    return dlg.exec() == QDialog.DialogCode.Accepted
