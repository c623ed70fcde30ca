"""Measure mode on a saved (or just taken) stereo pair: click points on view A, read mm.

The widget only shows and collects marks; everything numeric is ``ppcm_gui.measurement``
(Qt-free): each click is matched into view B, and the chosen measurement (length, polyline,
depth from >= 3 plane points + 1, area) is shown as value +/- in mm with its accuracy index
and, when unreliable, what to do. Marks are in full-resolution image pixels whatever the
widget's size.
"""

from __future__ import annotations

import itertools

import numpy as np
from PySide6.QtCore import QPointF, Qt, Signal
from PySide6.QtGui import QColor, QImage, QMouseEvent, QPainter, QPen, QPixmap
from PySide6.QtWidgets import QComboBox, QHBoxLayout, QLabel, QPushButton, QVBoxLayout, QWidget

from ppcm_gui.measurement.measure import PointSet
from ppcm_gui.measurement.multiview import MultiPointSet
from ppcm_gui.measurement.stereo import StereoPair
from ppcm_gui.measurement.uncertainty import MeasuredValue

KINDS = ("length", "polyline", "depth", "area")
NEED = {"length": 2, "polyline": 2, "depth": 4, "area": 3}  # marks each kind needs


def compute(ps: PointSet | MultiPointSet, kind: str) -> tuple[MeasuredValue | None, str]:
    """The measurement ``kind`` on all marked points and its one-line text (mm, +/-, accuracy
    index, advice when unreliable); (None, what is missing) with too few marks."""
    n = ps.n
    if n < NEED[kind]:
        return None, f"{kind}: mark at least {NEED[kind]} points ({n} so far)"
    idx = list(range(n))
    if kind == "length":
        res = ps.length(0, 1) if n == 2 else ps.polyline(idx)
    elif kind == "polyline":
        res = ps.polyline(idx)
    elif kind == "depth":
        res = ps.depth(idx[:-1], idx[-1])
    else:
        res = ps.area(idx)
    text = f"{kind}: {res.text()}  (accuracy index {res.accuracy_index:.0f} %)"
    if res.advice:
        text += f" — {res.advice}"
    return res, text


def _qimage(image: np.ndarray) -> QImage:
    rgb = np.ascontiguousarray(image)
    fmt = QImage.Format.Format_RGB888 if rgb.ndim == 3 else QImage.Format.Format_Grayscale8
    h, w = rgb.shape[:2]
    return QImage(rgb.data, w, h, rgb.strides[0], fmt).copy()


class MarkCanvas(QLabel):
    """An image (RGB, as camera frames are) with numbered marks and result lines over it."""

    clicked = Signal(float, float)  # image pixel coordinates

    def __init__(self, image: np.ndarray) -> None:
        super().__init__()
        self._img = _qimage(image)
        self.marks: list[tuple[float, float]] = []
        self.overlay: list[str] = []  # result lines drawn on the image (the annotation view)
        self.overlay_ok = True
        self.setMinimumSize(320, 180)
        self.setAlignment(Qt.AlignmentFlag.AlignCenter)

    def set_image(self, image: np.ndarray) -> None:
        self._img = _qimage(image)
        self.update()

    def add_mark(self, u: float, v: float) -> None:
        self.marks.append((float(u), float(v)))
        self.update()

    def _scale(self) -> float:
        return min(self.width() / self._img.width(), self.height() / self._img.height())

    def _offset(self) -> tuple[float, float]:
        s = self._scale()
        return (self.width() - s * self._img.width()) / 2, (
            self.height() - s * self._img.height()
        ) / 2

    def to_image(self, x: float, y: float) -> tuple[float, float]:
        s = self._scale()
        ox, oy = self._offset()
        return (x - ox) / s - 0.5, (y - oy) / s - 0.5

    def to_widget(self, u: float, v: float) -> QPointF:
        s = self._scale()
        ox, oy = self._offset()
        return QPointF(ox + (u + 0.5) * s, oy + (v + 0.5) * s)

    def mousePressEvent(self, ev: QMouseEvent) -> None:
        if ev.button() == Qt.MouseButton.LeftButton:
            u, v = self.to_image(ev.position().x(), ev.position().y())
            if 0 <= u < self._img.width() and 0 <= v < self._img.height():
                self.clicked.emit(u, v)

    def paintEvent(self, _ev) -> None:
        p = QPainter(self)
        s = self._scale()
        ox, oy = self._offset()
        pm = QPixmap.fromImage(self._img).scaled(
            round(s * self._img.width()), round(s * self._img.height())
        )
        p.drawPixmap(round(ox), round(oy), pm)
        p.setPen(QPen(QColor(255, 200, 0), 2))
        pts = [self.to_widget(u, v) for u, v in self.marks]
        for a, b in itertools.pairwise(pts):
            p.drawLine(a, b)
        for i, q in enumerate(pts):
            p.drawEllipse(q, 4, 4)
            p.drawText(q + QPointF(6, -6), str(i + 1))
        if self.overlay:
            p.setPen(QPen(QColor(80, 230, 120) if self.overlay_ok else QColor(255, 120, 60), 2))
            font = p.font()
            font.setPointSizeF(max(font.pointSizeF(), 11.0))
            font.setBold(True)
            p.setFont(font)
            for k, line in enumerate(self.overlay):
                p.drawText(QPointF(ox + 8, oy + 22 + 20 * k), line)
        p.end()


_Canvas = MarkCanvas  # the earlier name


class MeasureView(QWidget):
    """View A with marks, a measurement kind and the result in mm."""

    measured = Signal(object)  # MeasuredValue

    def __init__(self, pair: StereoPair, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.pair = pair
        self.canvas = MarkCanvas(pair.image_a)
        self.kind = QComboBox()
        self.kind.addItems(KINDS)
        self.measure_button = QPushButton("Measure")
        self.clear_button = QPushButton("Clear marks")
        self.result = QLabel("Mark points on the image")
        self.result.setWordWrap(True)
        row = QHBoxLayout()
        for w in (self.kind, self.measure_button, self.clear_button):
            row.addWidget(w)
        lay = QVBoxLayout(self)
        lay.addWidget(self.canvas, 1)
        lay.addLayout(row)
        lay.addWidget(self.result)
        self.canvas.clicked.connect(self.add_mark)
        self.measure_button.clicked.connect(self.measure)
        self.clear_button.clicked.connect(self.clear)
        self.last: MeasuredValue | None = None
        self.points: PointSet | None = None

    def add_mark(self, u: float, v: float) -> None:
        self.canvas.add_mark(u, v)

    def clear(self) -> None:
        self.canvas.marks.clear()
        self.result.setText("Mark points on the image")
        self.canvas.update()

    def measure(self) -> MeasuredValue | None:
        marks = np.array(self.canvas.marks, dtype=float).reshape(-1, 2)
        kind = self.kind.currentText()
        if len(marks) < NEED[kind]:
            self.result.setText(compute(PointSet(self.pair, marks, []), kind)[1])
            return None
        ps = PointSet.mark(self.pair, marks)
        res, text = compute(ps, kind)
        assert res is not None
        self.points, self.last = ps, res
        self.result.setText(text)
        self.measured.emit(res)
        return res
