"""Tendon tension plots: control-rate history of all nine tendons, grouped by section.

Curves are created once and fed from a preallocated ring buffer through min/max decimation,
which keeps a one-sample overload spike visible while drawing only ~2 points per pixel.
"""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QComboBox, QGridLayout, QHBoxLayout, QLabel, QVBoxLayout, QWidget

from ppcm_gui.widgets import theme
from ppcm_gui.widgets.plot_speed import BoundedCurve, cache_axes, curve_bounds
from ppcm_gui.widgets.ring import RingBuffer, peak_decimate

WINDOWS_S = (10, 20, 30)
DISPLAY_BINS = 400  # at most this many min/max pairs per curve
MIN_BINS = 100
# Section order on screen (proximal, middle, distal) and the tendons that bend each.
GROUPS = ((0, (6, 7, 8)), (1, (3, 4, 5)), (2, (0, 1, 2)))


def tension_state(value: float, slack_n: float, ceiling_n: float) -> str:
    """'overload' above the ceiling, 'high' above 90 % of it, 'slack' below the threshold."""
    if not np.isfinite(value):
        return "invalid"
    if value > ceiling_n:
        return "overload"
    if value < slack_n:
        return "slack"
    if value > 0.9 * ceiling_n:
        return "high"
    return "ok"


_STATE_STYLE = {
    "ok": f"color: {theme.TEXT}; background: transparent;",
    "high": f"color: {theme.WARNING}; background: transparent; font-weight: bold;",
    "slack": f"color: #1e2024; background: {theme.WARNING}; font-weight: bold;",
    "overload": f"color: white; background: {theme.DANGER}; font-weight: bold;",
    "invalid": f"color: white; background: {theme.DANGER}; font-weight: bold;",
}


class TensionPlots(QWidget):
    def __init__(
        self,
        *,
        rate_hz: float,
        tension_ref_n: float,
        ceiling_n: float,
        slack_n: float,
        parent: QWidget | None = None,
    ) -> None:
        super().__init__(parent)
        theme.configure_pyqtgraph()
        self.rate_hz = rate_hz
        self.ceiling_n = ceiling_n
        self.slack_n = slack_n
        self.ring = RingBuffer(int(max(WINDOWS_S) * rate_hz * 1.1) + 64, 9)
        self.window_s = 20
        self._t0: float | None = None
        self.updates = 0
        self.curves: list[BoundedCurve] = [None] * 9  # type: ignore[list-item]
        self.readouts: list[QLabel] = [None] * 9  # type: ignore[list-item]
        self._states = [""] * 9
        self.plots: list[pg.PlotItem] = []

        header = QHBoxLayout()
        title = QLabel(f"Tendon tension [N]   F_ref {tension_ref_n:g} N,  ceiling {ceiling_n:g} N")
        title.setStyleSheet(f"color: {theme.TEXT_DIM};")
        header.addWidget(title)
        header.addStretch(1)
        header.addWidget(QLabel("Window"))
        self.window_box = QComboBox()
        for w in WINDOWS_S:
            self.window_box.addItem(f"{w} s", w)
        self.window_box.setCurrentIndex(WINDOWS_S.index(self.window_s))
        self.window_box.currentIndexChanged.connect(
            lambda i: self.set_window(self.window_box.itemData(i))
        )
        header.addWidget(self.window_box)

        self.graphics = pg.GraphicsLayoutWidget()
        self.graphics.setMinimumHeight(170)
        grid = QGridLayout()
        grid.setSpacing(2)
        first: pg.PlotItem | None = None
        for col, (section, tendons) in enumerate(GROUPS):
            colour = theme.SECTION_COLOURS[section]
            plot = self.graphics.addPlot(row=0, col=col)
            plot.setTitle(
                f"<span style='color:{colour}'>{theme.SECTION_LABELS[section]}</span>"
                f" · T{tendons[0] + 1}–T{tendons[-1] + 1}",
                size="10pt",
            )
            plot.showGrid(x=True, y=True, alpha=0.15)
            plot.setMenuEnabled(False)
            plot.setMouseEnabled(x=False, y=False)
            plot.hideButtons()
            cache_axes(plot)
            plot.setYRange(0.0, ceiling_n * 1.15, padding=0)
            plot.getAxis("bottom").setLabel("t − now [s]")
            if first is None:
                first = plot
            else:
                plot.setYLink(first)
                plot.setXLink(first)
            plot.addItem(
                pg.InfiniteLine(
                    tension_ref_n,
                    angle=0,
                    pen=pg.mkPen(theme.TEXT_DIM, style=Qt.PenStyle.DashLine),
                    label="F_ref",
                    labelOpts={"position": 0.05, "color": theme.TEXT_DIM},
                )
            )
            plot.addItem(
                pg.InfiniteLine(
                    ceiling_n,
                    angle=0,
                    pen=pg.mkPen(theme.DANGER, width=1.5, style=Qt.PenStyle.DashLine),
                    label=f"{ceiling_n:g} N",
                    labelOpts={"position": 0.05, "color": theme.DANGER},
                )
            )
            for t in tendons:
                # PlotCurveItem, not plot()'s PlotDataItem: setData is ~8x cheaper (25 vs
                # 200 us, benchmarks/bench_gui.py), and these curves refresh every GUI tick
                self.curves[t] = BoundedCurve(
                    pen=pg.mkPen(theme.tendon_colour(t), width=1), name=f"T{t + 1}"
                )
                plot.addItem(self.curves[t])
                label = QLabel(f"T{t + 1}  --.- N")
                label.setAlignment(Qt.AlignmentFlag.AlignCenter)
                label.setMinimumWidth(84)
                label.setToolTip(f"tendon {t + 1}, bends the {theme.SECTION_LABELS[section]}")
                self.readouts[t] = label
                grid.addWidget(label, 0, col * 3 + tendons.index(t))
            self.plots.append(plot)
        self.set_window(self.window_s)
        for col in range(9):
            grid.setColumnStretch(col, 1)

        layout = QVBoxLayout(self)
        layout.setContentsMargins(4, 2, 4, 2)
        layout.addLayout(header)
        layout.addWidget(self.graphics, 1)
        layout.addLayout(grid)

    def set_window(self, seconds: int) -> None:
        if seconds not in WINDOWS_S:
            raise ValueError(f"tension window {seconds} s: allowed {WINDOWS_S}")
        self.window_s = seconds
        # Time runs relative to the newest sample: the axis never scrolls, so its ticks are
        # drawn once instead of on every frame.
        self.plots[0].setXRange(-float(seconds), 0.0, padding=0)
        idx = WINDOWS_S.index(seconds)
        if self.window_box.currentIndex() != idx:
            self.window_box.setCurrentIndex(idx)

    def add_samples(self, t: np.ndarray, tension_n: np.ndarray) -> None:
        if len(t) == 0:
            return
        if self._t0 is None:
            self._t0 = float(t[0])
        self.ring.extend(np.asarray(t) - self._t0, tension_n)

    def refresh(self, current: np.ndarray | None, *, numbers: bool = True) -> None:
        """Push the visible window to the curves (and the numbers when asked); once per tick."""
        if len(self.ring):
            t_now = float(self.ring.last(1)[0][0])
            t, v = self.ring.since(t_now - self.window_s)
            x, y = peak_decimate(t - t_now, v, self.display_bins())
            x_bounds, y_bounds = curve_bounds(x, y)
            for i, curve in enumerate(self.curves):
                curve.set_bounded(x, y[i], x_bounds, y_bounds[i])
            self.updates += 1
        if current is not None and numbers:
            for i, label in enumerate(self.readouts):
                value = float(current[i])
                state = tension_state(value, self.slack_n, self.ceiling_n)
                suffix = {"slack": " SLACK", "overload": " OVER", "invalid": " ?"}.get(state, "")
                label.setText(f"T{i + 1} {value:5.1f} N{suffix}")
                if state != self._states[i]:
                    self._states[i] = state
                    label.setStyleSheet(_STATE_STYLE[state] + " padding: 1px 4px;")

    def display_bins(self) -> int:
        """One min/max pair per pixel column of a plot: every extreme drawn, nothing more."""
        width = int(self.plots[0].vb.width())
        return min(DISPLAY_BINS, max(MIN_BINS, width))

    def states(self) -> list[str]:
        return list(self._states)
