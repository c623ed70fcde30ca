"""Coverage ring of one stage: a slot per blade, captured / flagged / missing (presents only).

The data is a :class:`~ppcm_gui.survey.coverage.StageCoverage` the window hands in; clicking a
slot emits the blade and its image (if any), so the window opens it or, for a missing blade,
asks the survey service to index the spool there. Blade 0 is at 12 o'clock, numbers run
clockwise; the blade the counter has in the region is outlined.
"""

from __future__ import annotations

import math

from PySide6.QtCore import QPointF, QRectF, QSize, Qt, Signal
from PySide6.QtGui import QColor, QMouseEvent, QPainter, QPainterPath, QPaintEvent, QPen
from PySide6.QtWidgets import QWidget

from ppcm_gui.survey.coverage import COLOURS, MISSING, StageCoverage, slot_wedge


class CoverageRing(QWidget):
    bladeClicked = Signal(int)  # any slot
    imageRequested = Signal(str)  # a captured or flagged slot: its image file name
    reshootRequested = Signal(int)  # a missing slot

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setObjectName("coverage_ring")
        self.setMinimumSize(160, 160)
        self.setMouseTracking(True)
        self._cov: StageCoverage | None = None
        self._current: int | None = None

    def sizeHint(self) -> QSize:
        return QSize(220, 220)

    @property
    def coverage(self) -> StageCoverage | None:
        return self._cov

    def set_coverage(self, cov: StageCoverage | None, current: int | None = None) -> None:
        self._cov, self._current = cov, current
        n = 0 if cov is None else cov.blade_count
        self.setToolTip("" if cov is None else f"stage {cov.stage}: {cov.seen} of {n} blades seen")
        self.update()

    def _geometry(self) -> tuple[QPointF, float, float]:
        side = min(self.width(), self.height()) - 8
        c = QPointF(self.width() / 2, self.height() / 2)
        return c, side / 2, side * 0.30

    def blade_at(self, pos: QPointF) -> int | None:
        """The blade whose slot is under a widget position, or None."""
        if self._cov is None:
            return None
        c, r1, r0 = self._geometry()
        dx, dy = pos.x() - c.x(), c.y() - pos.y()
        if not r0 <= math.hypot(dx, dy) <= r1:
            return None
        clockwise_from_top = (90.0 - math.degrees(math.atan2(dy, dx))) % 360.0
        pitch = 360.0 / self._cov.blade_count
        return int(((clockwise_from_top + 0.5 * pitch) // pitch) % self._cov.blade_count)

    def slot_centre(self, blade: int) -> QPointF:
        """Widget position of a slot's centre (tests click there)."""
        c, r1, r0 = self._geometry()
        n = 1 if self._cov is None else self._cov.blade_count
        a = math.radians(90.0 - blade * 360.0 / n)
        r = 0.5 * (r0 + r1)
        return QPointF(c.x() + r * math.cos(a), c.y() - r * math.sin(a))

    def paintEvent(self, event: QPaintEvent) -> None:
        p = QPainter(self)
        p.setRenderHint(QPainter.RenderHint.Antialiasing)
        cov = self._cov
        c, r1, r0 = self._geometry()
        if cov is None:
            p.setPen(self.palette().text().color())
            p.drawText(self.rect(), Qt.AlignmentFlag.AlignCenter, "no survey")
            return
        outer = QRectF(c.x() - r1, c.y() - r1, 2 * r1, 2 * r1)
        inner = QRectF(c.x() - r0, c.y() - r0, 2 * r0, 2 * r0)
        for s in cov.slots:
            start, span = slot_wedge(s.blade, cov.blade_count)
            path = QPainterPath()
            path.arcMoveTo(outer, start)
            path.arcTo(outer, start, span)
            path.arcTo(inner, start + span, -span)
            path.closeSubpath()
            fill = QColor(COLOURS[s.status])
            if s.status == MISSING:
                fill.setAlpha(110)
            pen = QPen(QColor("#ffffff"), 2.5) if s.blade == self._current else Qt.PenStyle.NoPen
            p.setPen(pen)
            p.setBrush(fill)
            p.drawPath(path)
        p.setPen(self.palette().text().color())
        p.drawText(
            inner, Qt.AlignmentFlag.AlignCenter, f"{cov.stage}\n{cov.seen}/{cov.blade_count}"
        )

    def mousePressEvent(self, event: QMouseEvent) -> None:
        blade = self.blade_at(event.position())
        if blade is None or self._cov is None:
            return super().mousePressEvent(event)
        self.bladeClicked.emit(blade)
        slot = self._cov.slots[blade]
        if slot.image is not None:
            self.imageRequested.emit(slot.image)
        else:
            self.reshootRequested.emit(blade)
