"""Arc shapes: the backbone in three orthogonal projections (the 3-D view is view3d.py).

The measured shape is drawn solid per section, the commanded shape ghosted behind it, the tip
frame on top with the camera direction highlighted. Shapes come from an injected
``shape_fn(C) -> (3, n, 3)`` (the kinematics model), so this widget never computes kinematics.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QGridLayout, QLabel, QWidget

from ppcm_gui.widgets import theme

ShapeFn = Callable[[np.ndarray], np.ndarray]
# (title, horizontal axis, vertical axis) in port-frame coordinates (0 X, 1 Y, 2 Z).
PROJECTIONS = (
    ("Side view (Z–Y, gravity down)", 2, 1),
    ("Top view (Z–X)", 2, 0),
    ("End view along the port (X–Y)", 0, 1),
)
CAMERA_ARROW_MM = 25.0
FRAME_AXIS_MM = 10.0


def _curve(plot: pg.PlotItem, pen: object, connect: str = "all") -> pg.PlotCurveItem:
    """A bare curve: its setData is ~8x cheaper than plot()'s PlotDataItem (25 vs 200 us),
    and the shapes redraw 24 curves on every changed snapshot."""
    curve = pg.PlotCurveItem(pen=pen, connect=connect)
    plot.addItem(curve)
    return curve


class ArcViews(QWidget):
    def __init__(
        self, shape_fn: ShapeFn, *, reach_mm: float = 500.0, parent: QWidget | None = None
    ) -> None:
        super().__init__(parent)
        theme.configure_pyqtgraph()
        self.shape_fn = shape_fn
        self._last_c: np.ndarray | None = None
        self._last_cmd: np.ndarray | None = None
        self.updates = 0
        self.plots: list[pg.PlotItem] = []
        self.measured: list[list[pg.PlotCurveItem]] = []
        self.ghost: list[list[pg.PlotCurveItem]] = []
        self.camera: list[pg.PlotCurveItem] = []
        self.frame_axes: list[pg.PlotCurveItem] = []
        grid = QGridLayout(self)
        grid.setContentsMargins(2, 2, 2, 2)
        grid.setSpacing(2)
        for k, (title, _, _) in enumerate(PROJECTIONS):
            w = pg.PlotWidget()
            p = w.getPlotItem()
            p.setTitle(title, size="9pt")
            p.setAspectLocked(True)
            p.showGrid(x=True, y=True, alpha=0.15)
            p.setMenuEnabled(False)
            p.hideButtons()
            p.setLabel("bottom", "mm")
            p.addItem(pg.ScatterPlotItem([0], [0], symbol="s", size=9, brush=theme.TEXT_DIM))
            ghosts, meas = [], []
            for s in range(3):
                colour = pg.mkColor(theme.SECTION_COLOURS[s])
                faded = pg.mkColor(colour)
                faded.setAlpha(110)
                ghosts.append(_curve(p, pg.mkPen(faded, width=2, style=Qt.PenStyle.DashLine)))
            for s in range(3):
                meas.append(_curve(p, pg.mkPen(theme.SECTION_COLOURS[s], width=3)))
            self.frame_axes.append(_curve(p, pg.mkPen(theme.TEXT, width=1), connect="pairs"))
            self.camera.append(_curve(p, pg.mkPen(theme.ACCENT, width=2), connect="pairs"))
            self.ghost.append(ghosts)
            self.measured.append(meas)
            self.plots.append(p)
            grid.addWidget(w, k // 2, k % 2)
        note = QLabel(
            "Three projections of the measured shape (solid) and the command (dashed).\n\n"
            "The 3-D view (View menu) shows the manipulator inside the engine model."
        )
        note.setWordWrap(True)
        note.setAlignment(Qt.AlignmentFlag.AlignCenter)
        note.setStyleSheet(f"color: {theme.TEXT_DIM}; border: 1px dashed {theme.GRID};")
        self.note = note
        grid.addWidget(note, 1, 1)
        for p in self.plots:
            p.setRange(xRange=(-50, reach_mm * 0.6), yRange=(-150, 150))

    def show_clearance(self, view) -> None:
        """metal14: colour each section's measured arc by its clearance (``ClearanceView``):
        its own colour when clear, orange inside the margin, red at the stop gap; mark the
        closest point. None (no engine model) restores the section colours."""
        if view is None and getattr(self, "_shown_none", False):
            return  # nothing to redo every tick when there is no engine model
        self._shown_none = view is None
        if view is None:
            colours = [theme.SECTION_COLOURS[s] for s in range(3)]
        else:
            colours = [
                theme.DANGER
                if g <= view.stop_gap_mm
                else theme.WARNING
                if g <= view.margin_mm
                else theme.SECTION_COLOURS[s]
                for s, g in enumerate(view.section_gap_mm)
            ]
        if getattr(self, "_arc_colours", None) != colours:
            self._arc_colours = colours
            for k in range(len(PROJECTIONS)):
                for s in range(3):
                    self.measured[k][s].setPen(pg.mkPen(colours[s], width=3))
        if not hasattr(self, "closest"):
            self.closest = [
                p.plot(pen=None, symbol="x", symbolSize=10, symbolPen=theme.DANGER)
                for p in self.plots
            ]
        for k, (_, h, v) in enumerate(PROJECTIONS):
            if view is None or view.gap_mm > view.margin_mm:
                self.closest[k].setData([], [])
            else:
                self.closest[k].setData([view.point[h]], [view.point[v]])

    def show_shape(
        self, configuration: np.ndarray, commanded: np.ndarray | None, tip_pose: np.ndarray
    ) -> None:
        """Redraw what changed: the measured shape and the commanded ghost separately (the shape
        model runs only on change; while nothing is commanded the ghost stays as it is)."""
        c = np.asarray(configuration, dtype=float)
        cmd = None if commanded is None else np.asarray(commanded, dtype=float)
        same = self._last_c is not None and np.array_equal(c, self._last_c)
        same_cmd = (cmd is None and self._last_cmd is None) or (
            cmd is not None and self._last_cmd is not None and np.array_equal(cmd, self._last_cmd)
        )
        if same and same_cmd:
            return
        if not same_cmd:
            ghost = None if cmd is None else np.asarray(self.shape_fn(cmd))
            for k, (_, h, v) in enumerate(PROJECTIONS):
                for s in range(3):
                    if ghost is not None:
                        self.ghost[k][s].setData(ghost[s, :, h], ghost[s, :, v])
                    else:
                        self.ghost[k][s].setData([], [])
            self._last_cmd = None if cmd is None else cmd.copy()
        if not same:
            self._show_measured(c, np.asarray(tip_pose, dtype=float))
            self._last_c = c.copy()
        self.updates += 1

    def _show_measured(self, c: np.ndarray, pose: np.ndarray) -> None:
        pts = np.asarray(self.shape_fn(c))
        origin, rot = pose[:3, 3], pose[:3, :3]
        axes = np.stack(
            [origin, origin + rot[:, 0] * FRAME_AXIS_MM, origin, origin + rot[:, 1] * FRAME_AXIS_MM]
        )
        cam = np.stack([origin, origin + rot[:, 2] * CAMERA_ARROW_MM])
        for k, (_, h, v) in enumerate(PROJECTIONS):
            for s in range(3):
                self.measured[k][s].setData(pts[s, :, h], pts[s, :, v])
            self.frame_axes[k].setData(axes[:, h], axes[:, v])
            self.camera[k].setData(cam[:, h], cam[:, v])
