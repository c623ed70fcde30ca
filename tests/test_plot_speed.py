"""The history plots' speed-ups must not change what is drawn: the bounds a BoundedCurve is
given are the bounds pyqtgraph itself would find, and a cached axis still follows its range."""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.widgets.plot_speed import BoundedCurve, cache_axes, curve_bounds
from ppcm_gui.widgets.ring import peak_decimate


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(1, 3000),
    rows=st.integers(1, 9),
    nan_every=st.integers(0, 50),
    seed=st.integers(0, 2**31),
)
def test_given_bounds_equal_pyqtgraphs_own(qapp, n, rows, nan_every, seed):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(1e-4, 5e-3, n))
    v = rng.normal(10.0, 5.0, (rows, n))
    if nan_every:
        v[:, ::nan_every] = np.nan
    x, y = peak_decimate(t - t[-1], v, 400)
    x_bounds, y_bounds = curve_bounds(x, y)
    for i in range(rows):
        fast, plain = BoundedCurve(pen="w"), pg.PlotCurveItem(pen="w")
        fast.set_bounded(x, y[i], x_bounds, y_bounds[i])
        plain.setData(x, y[i])
        for ax in (0, 1):
            got, want = fast.dataBounds(ax), plain.dataBounds(ax)
            assert np.allclose(got, want, equal_nan=True), (ax, got, want)
        a, b = fast.boundingRect(), plain.boundingRect()
        assert np.allclose(a.getRect(), b.getRect(), equal_nan=True), (a, b)


def test_plain_set_data_searches_the_bounds_again(qapp):
    curve = BoundedCurve(pen="w")
    curve.set_bounded(np.array([0.0, 1.0]), np.array([0.0, 1.0]), (0.0, 1.0), (0.0, 1.0))
    curve.setData(np.array([-5.0, 2.0]), np.array([3.0, 7.0]))
    assert curve.dataBounds(0) == (-5.0, 2.0) and curve.dataBounds(1) == (3.0, 7.0)
    plain = pg.PlotCurveItem()
    plain.setData(np.array([-5.0, 2.0]), np.array([3.0, 7.0]))
    assert np.allclose(curve.dataBounds(1, frac=0.5), plain.dataBounds(1, frac=0.5))


def test_all_nan_rows_are_allowed(qapp):
    _, y_bounds = curve_bounds(np.arange(3.0), np.full((2, 3), np.nan))
    assert all(np.isnan(b).all() for b in y_bounds)


def test_a_cached_axis_still_shows_a_new_range(qapp):
    plot = pg.PlotWidget()
    plot.resize(300, 200)
    item = plot.getPlotItem()
    cache_axes(item)
    item.setYRange(0, 1, padding=0)
    plot.show()
    before = plot.grab().toImage()
    item.setYRange(0, 1000, padding=0)
    after = plot.grab().toImage()
    assert before != after, "new tick labels are drawn through the cache"
    plot.close()


def test_tension_plot_draws_one_pair_per_pixel_and_keeps_a_one_sample_spike(qapp):
    from ppcm_gui.widgets.tensions import MIN_BINS, TensionPlots

    w = TensionPlots(rate_hz=500, tension_ref_n=10, ceiling_n=40, slack_n=1)
    w.resize(1000, 260)
    w.show()
    qapp.processEvents()
    t = np.arange(0.0, 25.0, 0.002)
    v = np.full((len(t), 9), 10.0)
    v[len(t) // 2, 3] = 47.5  # one sample over the ceiling, mid-window
    v[len(t) // 3, 7] = 0.4  # one slack sample
    w.add_samples(t, v)
    w.refresh(v[-1], numbers=True)
    bins = w.display_bins()
    assert MIN_BINS <= bins <= int(w.plots[0].vb.width())
    x3, y3 = w.curves[3].getData()
    assert len(x3) == 2 * bins
    assert float(np.max(y3)) == 47.5 and float(np.min(w.curves[7].getData()[1])) == 0.4
    assert x3[0] >= -w.window_s - 1e-9 and x3[-1] == 0.0
    w.close()
