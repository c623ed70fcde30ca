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
from ppcm_gui.measurement.stereo import StereoPair
from ppcm_gui.measurement.uncertainty import MeasuredValue

KINDS = ("length", "polyline", "depth", "area")


class _Canvas(QLabel):
    clicked = Signal(float, float)  # image pixel coordinates

    def __init__(self, image: np.ndarray) -> None:
        super().__init__()
        rgb = np.ascontiguousarray(image[..., ::-1] if image.ndim == 3 else image)
        fmt = QImage.Format.Format_RGB888 if rgb.ndim == 3 else QImage.Format.Format_Grayscale8
        h, w = rgb.shape[:2]
        self._img = QImage(rgb.data, w, h, rgb.strides[0], fmt).copy()
        self.marks: list[tuple[float, float]] = []
        self.setMinimumSize(320, 180)
        self.setAlignment(Qt.AlignmentFlag.AlignCenter)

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
        p.end()


class MeasureView(QWidget):
    """View A with marks, a measurement kind and the result in mm."""

    measured = Signal(object)  # MeasuredValue

    def __init__(self, pair: StereoPair, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.pair = pair
        self.canvas = _Canvas(pair.image_a)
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
        self.canvas.marks.append((float(u), float(v)))
        self.canvas.update()

    def clear(self) -> None:
        self.canvas.marks.clear()
        self.result.setText("Mark points on the image")
        self.canvas.update()

    def measure(self) -> MeasuredValue | None:
        marks = np.array(self.canvas.marks, dtype=float).reshape(-1, 2)
        kind = self.kind.currentText()
        need = {"length": 2, "polyline": 2, "depth": 4, "area": 3}[kind]
        if len(marks) < need:
            self.result.setText(f"{kind}: mark at least {need} points ({len(marks)} so far)")
            return None
        ps = PointSet.mark(self.pair, marks)
        idx = list(range(len(marks)))
        if kind == "length":
            res = ps.length(0, 1) if len(marks) == 2 else ps.polyline(idx)
        elif kind == "polyline":
            res = ps.polyline(idx)
        elif kind == "depth":
            res = ps.depth(idx[:-1], idx[-1])
        else:
            res = ps.area(idx)
        self.points, self.last = ps, res
        text = f"{kind}: {res.text()}  (accuracy index {res.accuracy_index:.0f} %)"
        if res.advice:
            text += f" — {res.advice}"
        self.result.setText(text)
        self.measured.emit(res)
        return res
