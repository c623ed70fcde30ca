"""The observation editor: classification, disposition, sign-off and marks drawn on a capture.

Marks are drawn in image pixels over the untouched capture and stored in its sidecar only.
"""

import math
from pathlib import Path

from PySide6.QtCore import QPointF, QRectF, Qt, Signal
from PySide6.QtGui import (
    QBrush,
    QColor,
    QImage,
    QPainterPath,
    QPen,
    QPixmap,
    QPolygonF,
)
from PySide6.QtWidgets import (
    QButtonGroup,
    QCheckBox,
    QComboBox,
    QDialog,
    QDialogButtonBox,
    QFormLayout,
    QGraphicsItem,
    QGraphicsPathItem,
    QGraphicsPixmapItem,
    QGraphicsScene,
    QGraphicsSimpleTextItem,
    QGraphicsView,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QMessageBox,
    QPlainTextEdit,
    QPushButton,
    QVBoxLayout,
    QWidget,
)

from ppcm_gui.inspection import (
    CLASSIFICATIONS,
    DISPOSITIONS,
    InspectionError,
    Mark,
    Observation,
    Session,
    blade_label,
    classification_label,
    read_sidecar,
    write_observation,
)
from ppcm_gui.measurement.record import result_lines
from ppcm_gui.widgets.session_dialog import parse_blade
from ppcm_gui.widgets.theme import ACCENT, DANGER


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
        # meas16 hook: the capture's stereo measurements in mm with +/- (issue 16).
        measured = result_lines(data)
        if measured:
            where.setText(where.text() + "\n" + "\n".join(measured))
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
            blade = parse_blade(self.blade.text(), "capture")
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
