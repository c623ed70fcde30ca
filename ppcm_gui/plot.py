"""The headless run's curvature plot, drawn by pyqtgraph and saved with its ImageExporter.

pyqtgraph chooses the ticks and formats their labels for the data's range (a hand-drawn
``cv2.putText`` axis printed "0.000" on every tick of a 1e-4 /mm run). It renders offscreen,
so the headless run needs no display: Qt's offscreen platform is used unless one is set.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ppcm_gui.core.config import SECTION_NAMES

#: Proximal, middle, distal, as in the console's tension plots.
COLOURS = ("#d0403a", "#2f9a45", "#2f6fc4")


def save_curvature_plot(
    path: Path,
    t: np.ndarray,
    kappa: np.ndarray,
    kappa_cmd: np.ndarray | None = None,
    *,
    size: tuple[int, int] = (900, 420),
    title: str = "curvature per section",
) -> Path:
    """Write a PNG of curvature (n, 3) over time, commanded dashed; OSError if not saved."""
    import pyqtgraph.exporters as exporters

    plot = curvature_plot_widget(t, kappa, kappa_cmd, size=size, title=title)
    try:
        exporter = exporters.ImageExporter(plot.getPlotItem().scene())
        exporter.parameters()["width"] = size[0]
        exporter.parameters()["height"] = size[1]
        path = Path(path)
        if not exporter.export(str(path)) and not path.exists():
            raise OSError(f"pyqtgraph could not write {path}")
    finally:
        plot.close()
        plot.deleteLater()
    return path


def axis_labels(plot, axis: str = "left") -> list[str]:
    """The tick labels the axis draws now (major and minor levels)."""
    ax = plot.getPlotItem().getAxis(axis)
    lo, hi = ax.range
    length = ax.height() if axis in ("left", "right") else ax.width()
    out: list[str] = []
    for spacing, values in ax.tickValues(lo, hi, length):
        out += ax.tickStrings(values, ax.autoSIPrefixScale * ax.scale, spacing)
    return out


def curvature_plot_widget(
    t: np.ndarray,
    kappa: np.ndarray,
    kappa_cmd: np.ndarray | None = None,
    *,
    size: tuple[int, int] = (900, 420),
    title: str = "curvature per section",
):
    """The laid-out pyqtgraph PlotWidget (offscreen); the caller closes it."""
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    import pyqtgraph as pg

    pg.mkQApp()
    t = np.asarray(t, dtype=float)
    t = t - (t[0] if t.size else 0.0)
    kappa = np.asarray(kappa, dtype=float)
    plot = pg.PlotWidget(background="w")
    plot.resize(*size)
    item = plot.getPlotItem()
    item.setTitle(title, color="k")
    item.showGrid(x=True, y=True, alpha=0.25)
    for axis in ("left", "bottom"):
        ax = item.getAxis(axis)
        ax.setPen("k")
        ax.setTextPen("k")
        ax.enableAutoSIPrefix(False)  # "1/mm" takes no SI prefix
    item.setLabel("left", "κ [1/mm]")
    item.setLabel("bottom", "t [s]")
    legend = item.addLegend(offset=(10, 10), labelTextColor="k")
    for k, name in enumerate(SECTION_NAMES):
        colour = COLOURS[k]
        if kappa_cmd is not None:
            cmd = np.asarray(kappa_cmd, dtype=float)[:, k]
            item.plot(t, cmd, pen=pg.mkPen(colour, width=1, style=pg.QtCore.Qt.PenStyle.DashLine))
        item.plot(t, kappa[:, k], pen=pg.mkPen(colour, width=2), name=name)
    if kappa_cmd is not None:
        dashed = pg.mkPen("k", width=1, style=pg.QtCore.Qt.PenStyle.DashLine)
        legend.addItem(pg.PlotDataItem(pen=dashed), "commanded")
    item.getAxis("left").setWidth(72)  # room for labels such as 0.00025
    plot.show()  # offscreen: lays out the axes so their tick labels are sized and drawn
    pg.QtWidgets.QApplication.processEvents()
    return plot
