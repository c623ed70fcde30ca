"""What keeps the console's history plots cheap to repaint every GUI tick.

A plot curve that is told its bounds instead of searching its data for them, and axes drawn
from a cached picture.

pyqtgraph's ``PlotCurveItem`` finds its bounding box with ``nanmin``/``nanmax`` over x and y
after every ``setData``, and a plot asks each curve several times per paint. The console's
history curves already know their bounds (x runs from the window's start to 0, y is the
min/max decimation's extremes, found for all curves in one call), so passing them in saves
~4 numpy reductions per curve and tick.
"""

from __future__ import annotations

import warnings

import numpy as np
import pyqtgraph as pg
from PySide6.QtWidgets import QGraphicsItem


class BoundedCurve(pg.PlotCurveItem):
    """A ``PlotCurveItem`` whose data bounds are given with the data (:meth:`set_bounded`)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._given: tuple[tuple[float, float], tuple[float, float]] | None = None

    def set_bounded(
        self,
        x: np.ndarray,
        y: np.ndarray,
        x_bounds: tuple[float, float],
        y_bounds: tuple[float, float],
    ) -> None:
        """``setData(x, y)`` where every finite x and y lies inside the given bounds."""
        self.setData(x, y, skipFiniteCheck=True)
        self._given = (x_bounds, y_bounds)

    def setData(self, *args, **kwargs) -> None:
        self._given = None  # data from anywhere else: the bounds are searched again
        super().setData(*args, **kwargs)

    def dataBounds(self, ax, frac=1.0, orthoRange=None):
        given = self._given
        if given is None or frac < 1.0 or orthoRange is not None:
            return super().dataBounds(ax, frac, orthoRange)
        return given[ax]


def curve_bounds(
    x: np.ndarray, y: np.ndarray
) -> tuple[tuple[float, float], list[tuple[float, float]]]:
    """The x bounds of sorted ``x`` and the y bounds of each row of ``y`` (NaN ignored)."""
    if len(x) == 0:
        return (0.0, 0.0), [(0.0, 0.0)] * len(y)
    with warnings.catch_warnings():  # an all-NaN row (no valid reading yet) is allowed
        warnings.simplefilter("ignore", RuntimeWarning)
        lo = np.nanmin(y, axis=1)
        hi = np.nanmax(y, axis=1)
    return (float(x[0]), float(x[-1])), [(float(a), float(b)) for a, b in zip(lo, hi, strict=True)]


def cache_axes(plot: pg.PlotItem) -> None:
    """Draw the plot's axes (ticks, labels, grid lines) from a device-pixel cache.

    An axis item replays its recorded picture on every repaint of the plot (~0.2 ms each with
    the grid); the cache is redrawn only when the axis itself changes (range, size, style).
    """
    for name in ("left", "bottom", "right", "top"):
        plot.getAxis(name).setCacheMode(QGraphicsItem.CacheMode.DeviceCoordinateCache)
