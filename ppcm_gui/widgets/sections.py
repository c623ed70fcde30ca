"""Section cards (kappa, phi, s, bending angle against their ranges) and curvature history.

The bending angle is theta = kappa (s - n h): the n disks of height h do not bend, only the arc
between them does, and theta is what ``bend_capability_deg`` limits. So the curvature a section
may reach depends on its length: |kappa| <= min(kappa_max, bend_max / (s - n h)); the kappa bar
marks that length-dependent limit (amber ticks) inside its fixed [-kappa_max, kappa_max] scale,
and a value beyond either limit turns the bar red and the number into a filled red label.

The selected section's card carries a thick frame in its colour and a "SELECTED" tag so the
operator cannot mistake which section the inputs drive. The curvature plot mirrors the paper's
Fig. validation (d): measured (solid) and commanded (dashed) curvature of each section.
"""

from __future__ import annotations

import math

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QRectF, Qt, Signal
from PySide6.QtGui import QColor, QPainter, QPen
from PySide6.QtWidgets import QFrame, QGridLayout, QHBoxLayout, QLabel, QVBoxLayout, QWidget

from ppcm_gui.core import limits
from ppcm_gui.widgets import theme
from ppcm_gui.widgets.plot_speed import BoundedCurve, cache_axes, curve_bounds
from ppcm_gui.widgets.ring import RingBuffer, peak_decimate

HISTORY_S = 30.0
STRAIGHT_DEG = 1.0  # below this bend the bending-plane angle phi is meaningless
#: Out of range means beyond the limit by more than this fraction of the scale (about the last
#: digit shown): sensor noise at a limit (s = s_min at rest) is not an alarm.
OUT_OF_RANGE_TOL = 1e-3


class RangeBar(QWidget):
    """A value against [lo, hi]: fill from the range origin, commanded value as a tick."""

    def __init__(self, lo: float, hi: float, colour: str, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        if not hi > lo:
            raise ValueError(f"range bar [{lo}, {hi}]: hi must exceed lo")
        self.lo, self.hi, self.colour = lo, hi, QColor(colour)
        self.value: float | None = None
        self.commanded: float | None = None
        self.limits: tuple[float, float] | None = None  # tighter, value-dependent limits
        self.setMinimumHeight(12)
        self.setMaximumHeight(14)

    def fraction(self, v: float) -> float:
        return (v - self.lo) / (self.hi - self.lo)

    def set_values(
        self,
        value: float | None,
        commanded: float | None = None,
        limits: tuple[float, float] | None = None,
    ) -> None:
        if value != self.value or commanded != self.commanded or limits != self.limits:
            self.value, self.commanded, self.limits = value, commanded, limits
            self.update()

    def out_of_range(self, v: float | None = None) -> bool:
        """``v`` (default: the value) beyond the scale or the tighter limits."""
        v = self.value if v is None else v
        if v is None or not math.isfinite(v):
            return False
        lo, hi = self.limits if self.limits is not None else (self.lo, self.hi)
        tol = OUT_OF_RANGE_TOL * (self.hi - self.lo)
        return not (max(lo, self.lo) - tol <= v <= min(hi, self.hi) + tol)

    def paintEvent(self, event) -> None:
        p = QPainter(self)
        r = QRectF(self.rect()).adjusted(0.5, 1.5, -0.5, -1.5)
        p.setPen(QPen(QColor(theme.GRID), 1))
        p.setBrush(QColor(theme.BACKGROUND))
        p.drawRect(r)
        if self.value is not None and math.isfinite(self.value):
            f = self.fraction(self.value)
            out = self.out_of_range()
            origin = min(max(self.fraction(0.0), 0.0), 1.0) if self.lo < 0 < self.hi else 0.0
            a, b = sorted((origin, min(max(f, 0.0), 1.0)))
            fill = QColor(theme.DANGER) if out else QColor(self.colour)
            if not out and f > 0.95 and self.lo >= 0:
                fill = QColor(theme.WARNING)
            p.setPen(Qt.PenStyle.NoPen)
            p.setBrush(fill)
            p.drawRect(
                QRectF(r.x() + a * r.width(), r.y(), max(1.5, (b - a) * r.width()), r.height())
            )
        if self.limits is not None:
            p.setPen(QPen(QColor(theme.WARNING), 2))
            for lim in self.limits:
                if self.lo < lim < self.hi:
                    x = r.x() + self.fraction(lim) * r.width()
                    p.drawLine(int(x), int(r.top()), int(x), int(r.bottom()))
        if self.commanded is not None and math.isfinite(self.commanded):
            f = min(max(self.fraction(self.commanded), 0.0), 1.0)
            x = r.x() + f * r.width()
            p.setPen(QPen(QColor(theme.TEXT), 2))
            p.drawLine(int(x), int(r.top()) - 1, int(x), int(r.bottom()) + 1)
        p.end()


class SectionCard(QFrame):
    clicked = Signal(int)

    def __init__(
        self, index: int, section_cfg, disk_length_mm: float = 0.0, parent: QWidget | None = None
    ) -> None:
        super().__init__(parent)
        self.setObjectName("card")
        self.index = index
        self.disk_length_mm = float(disk_length_mm)  # n h: the part of s that does not bend
        self.kappa_max = section_cfg.kappa_max_per_mm
        self.bend_max = limits.bend_max(section_cfg)
        colour = theme.SECTION_COLOURS[index]
        self.colour = colour
        kmax = section_cfg.kappa_max_per_mm
        self.rows: dict[str, tuple[QLabel, RangeBar, str]] = {}
        grid = QGridLayout(self)
        grid.setContentsMargins(8, 6, 8, 6)
        grid.setVerticalSpacing(2)
        head = QHBoxLayout()
        self.title = QLabel(theme.SECTION_LABELS[index])
        self.title.setStyleSheet(
            f"color: {colour}; font-weight: bold; font-size: 11pt; background: transparent;"
        )
        self.tag = QLabel("")
        self.tag.setStyleSheet("background: transparent;")
        head.addWidget(self.title)
        head.addStretch(1)
        head.addWidget(self.tag)
        grid.addLayout(head, 0, 0, 1, 3)
        specs = (
            ("kappa", "κ", -kmax, kmax, "1/mm"),
            ("phi", "φ", -180.0, 180.0, "°"),
            ("s", "s", section_cfg.s_min_mm, section_cfg.s_max_mm, "mm"),
            ("bend", "θ", -section_cfg.bend_capability_deg, section_cfg.bend_capability_deg, "°"),
        )
        for row, (key, sym, lo, hi, unit) in enumerate(specs, start=1):
            name = QLabel(sym)
            name.setStyleSheet("background: transparent;")
            tip = f"range [{lo:g}, {hi:g}] {unit}"
            if key == "kappa":
                tip += "; amber ticks: the limit at this length, min(κmax, θmax / (s − n h))"
            elif key == "bend":
                tip += f"; θ = κ (s − n h), n h = {self.disk_length_mm:g} mm of disks"
            name.setToolTip(tip)
            value = QLabel("—")
            value.setMinimumWidth(96)
            value.setAlignment(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)
            value.setStyleSheet("background: transparent; font-family: monospace;")
            bar = RangeBar(lo, hi, colour)
            grid.addWidget(name, row, 0)
            grid.addWidget(bar, row, 1)
            grid.addWidget(value, row, 2)
            self.rows[key] = (value, bar, unit)
        grid.setColumnStretch(1, 1)
        self.set_selected(False)

    def kappa_limit(self, s: float) -> float:
        """Largest |kappa| at length ``s``: the curvature limit or the bending-angle limit."""
        return float(limits.curvature_limit(s, self.kappa_max, self.bend_max, self.disk_length_mm))

    def set_selected(self, selected: bool) -> None:
        self.selected = selected
        width = 3 if selected else 1
        border = self.colour if selected else theme.GRID
        bg = theme.PANEL_RAISED if selected else theme.PANEL
        self.setStyleSheet(
            f"QFrame#card {{ background: {bg}; border: {width}px solid {border};"
            " border-radius: 6px; }"
        )
        self.tag.setText("◀ SELECTED" if selected else "")
        self.tag.setStyleSheet(f"background: transparent; color: {self.colour}; font-weight: bold;")

    def show_values(self, c: np.ndarray, cmd: np.ndarray | None) -> None:
        kappa, phi, s = (float(v) for v in c)
        values = {
            "kappa": (kappa, f"{kappa:+.4f}"),
            "phi": (math.degrees(math.remainder(phi, 2 * math.pi)), None),
            "s": (s, f"{s:.1f}"),
            "bend": (math.degrees(kappa * (s - self.disk_length_mm)), None),
        }
        cmd_vals = None
        if cmd is not None:
            ck, cp, cs = (float(v) for v in cmd)
            cmd_vals = {
                "kappa": ck,
                "phi": math.degrees(math.remainder(cp, 2 * math.pi)),
                "s": cs,
                "bend": math.degrees(ck * (cs - self.disk_length_mm)),
            }
        straight = abs(values["bend"][0]) < STRAIGHT_DEG
        k_lim = self.kappa_limit(s)
        for key, (v, text) in values.items():
            label, bar, unit = self.rows[key]
            label.setText(f"{text if text is not None else f'{v:+.1f}'} {unit}")
            limits = (-k_lim, k_lim) if key == "kappa" else None
            bar.set_values(v, None if cmd_vals is None else cmd_vals[key], limits)
            self._mark(label, bar.out_of_range())
        # The bending plane of a straight section is undefined: say so instead of a number.
        label, bar, _ = self.rows["phi"]
        if straight:
            label.setText("straight")
            bar.set_values(None)
        label.setEnabled(not straight)

    @staticmethod
    def _mark(label: QLabel, out: bool) -> None:
        """Out of range: a filled red label with the value (never a red line alone)."""
        style = "background: transparent; font-family: monospace;"
        if out:
            style = (
                f"background: {theme.DANGER}; color: {theme.TEXT}; font-weight: bold;"
                " font-family: monospace; border-radius: 3px;"
            )
        if label.styleSheet() != style:
            label.setStyleSheet(style)

    def mousePressEvent(self, event) -> None:
        self.clicked.emit(self.index)
        super().mousePressEvent(event)


class SectionsPanel(QWidget):
    sectionClicked = Signal(int)

    def __init__(self, config, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        theme.configure_pyqtgraph()
        rate = config.control.rate_hz
        self.ring = RingBuffer(int(HISTORY_S * rate) + 64, 6)
        self._t0: float | None = None
        h = config.geometry.disk_height_mm
        self.cards = [
            SectionCard(i, config.sections[i], config.sections[i].n_segments * h) for i in range(3)
        ]
        layout = QVBoxLayout(self)
        layout.setContentsMargins(4, 4, 4, 4)
        for card in self.cards:
            card.clicked.connect(self.sectionClicked.emit)
            layout.addWidget(card)
        self.plot_widget = pg.PlotWidget()
        plot = self.plot_widget.getPlotItem()
        plot.setTitle("κ [1/mm]: measured —, commanded - -", size="9pt")
        plot.showGrid(x=True, y=True, alpha=0.15)
        plot.setMenuEnabled(False)
        plot.hideButtons()
        cache_axes(plot)
        plot.setLabel("bottom", "t − now [s]")
        plot.setXRange(-HISTORY_S, 0.0, padding=0)
        self.plot = plot
        self.curves: list[BoundedCurve] = []  # bare curves: setData ~8x cheaper than plot()'s
        for dash in (False, True):
            for s in range(3):
                style = Qt.PenStyle.DashLine if dash else Qt.PenStyle.SolidLine
                curve = BoundedCurve(pen=pg.mkPen(theme.SECTION_COLOURS[s], width=1, style=style))
                plot.addItem(curve)
                self.curves.append(curve)
        self.plot_widget.setMinimumHeight(140)
        layout.addWidget(self.plot_widget, 1)
        self.select(2)

    def select(self, section: int) -> None:
        for card in self.cards:
            card.set_selected(card.index == section)

    def add_samples(self, t: np.ndarray, kappa: np.ndarray, kappa_cmd: np.ndarray) -> None:
        if len(t) == 0:
            return
        if self._t0 is None:
            self._t0 = float(t[0])
        self.ring.extend(np.asarray(t) - self._t0, np.hstack((kappa, kappa_cmd)))

    def show_snapshot(
        self,
        configuration: np.ndarray,
        commanded: np.ndarray | None,
        *,
        numbers: bool = True,
        plot: bool = True,
    ) -> None:
        if numbers:
            for i, card in enumerate(self.cards):
                card.show_values(configuration[i], None if commanded is None else commanded[i])
        if plot and len(self.ring):
            t, v = self.ring.last()
            x, y = peak_decimate(t - t[-1], v, 300)
            x_bounds, y_bounds = curve_bounds(x, y)
            for i, curve in enumerate(self.curves):
                curve.set_bounded(x, y[i], x_bounds, y_bounds[i])
