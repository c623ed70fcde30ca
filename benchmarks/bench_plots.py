"""GUI-thread cost of the views refreshed every tick, new against the previous way (issue 12).

    .venv/bin/python benchmarks/bench_plots.py [--rounds 9] [--cycles 60]

Offscreen, one process, A/B interleaved round by round so a busy host slows both alike; the
figure is GUI-thread CPU (``time.thread_time``) per cycle, median over rounds, and the ratio:

1. Tension plots, one tick's cycle (append a sample, ``refresh``, paint): the previous way
   (plain ``setData`` whose bounds pyqtgraph searches, axes replayed from their pictures, a
   fixed 400 min/max pairs) against the current one (``plot_speed.BoundedCurve`` told its
   bounds, axes from a device-pixel cache, one pair per pixel column).
2. The video overlay over a new frame's repaint: drawn anew every time (the previous way)
   against blitted from its cached pixmap.

Baseline printed alongside: a numpy 3x3 matmul.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

import numpy as np
from PySide6.QtWidgets import QApplication, QGraphicsItem

from ppcm_gui.widgets.ring import peak_decimate

OLD_BINS = 400


def _tension_widget(app: QApplication, old: bool):
    from ppcm_gui.widgets.tensions import TensionPlots

    w = TensionPlots(rate_hz=500, tension_ref_n=5, ceiling_n=65, slack_n=1)
    w.resize(1366, 260)
    w.show()
    t = np.arange(0.0, 30.0, 0.002)
    v = 5.0 + np.random.default_rng(0).normal(0.0, 0.5, (len(t), 9))
    w.add_samples(t, v)
    if old:
        for plot in w.plots:
            for name in ("left", "bottom", "right", "top"):
                plot.getAxis(name).setCacheMode(QGraphicsItem.CacheMode.NoCache)

        def refresh(current, *, numbers: bool = True) -> None:  # the previous refresh
            tt, vv = w.ring.last()
            t_now = float(tt[-1])
            tt, vv = w.ring.since(t_now - w.window_s)
            x, y = peak_decimate(tt - t_now, vv, OLD_BINS)
            for i, curve in enumerate(w.curves):
                curve.setData(x, y[i], skipFiniteCheck=True)  # bounds searched by pyqtgraph

        w.refresh = refresh
    app.processEvents()
    return w, t[-1], v[-1]


def _tension_cycles(app, state, cycles: int) -> float:
    w, t_last, v_last = state
    costs = []
    for _ in range(cycles):
        c = time.thread_time()
        t_last += 0.002
        w.add_samples(np.array([t_last]), v_last[None, :])
        w.refresh(v_last, numbers=False)
        w.graphics.viewport().repaint()
        costs.append(time.thread_time() - c)
    state[1] = t_last
    return float(np.median(costs))


def _overlay_widget(app: QApplication):
    from ppcm_gui.widgets.endoscope import EndoscopeView

    view = EndoscopeView()
    view.resize(960, 560)
    view.show()
    view.show_state(2, np.array([[0, 0, 38.0], [0, 0, 44.0], [0.004, 0.3, 78.0]]), None)
    app.processEvents()
    return view


def _overlay_cycles(view, cycles: int, redraw: bool) -> float:
    costs = []
    for _ in range(cycles):
        c = time.thread_time()
        if redraw:
            view.overlay._cache = None  # the previous way: drawn anew on every repaint
        view.overlay.repaint()
        costs.append(time.thread_time() - c)
    return float(np.median(costs))


def _matmul_us() -> float:
    a = np.random.default_rng(1).normal(size=(3, 3))
    t0 = time.perf_counter()
    for _ in range(20000):
        a @ a
    return (time.perf_counter() - t0) / 20000 * 1e6


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--cycles", type=int, default=60)
    args = ap.parse_args(argv)
    if not 1 <= args.rounds <= 1000 or not 5 <= args.cycles <= 10000:
        ap.error("--rounds in [1, 1000], --cycles in [5, 10000]")
    app = QApplication.instance() or QApplication([])
    from ppcm_gui.widgets.theme import apply_theme

    apply_theme(app)
    print(f"load {os.getloadavg()[0]:.2f}; numpy 3x3 matmul {_matmul_us():.2f} us")
    old_w, new_w = list(_tension_widget(app, True)), list(_tension_widget(app, False))
    overlay = _overlay_widget(app)
    res: dict[str, list[float]] = {k: [] for k in ("t_old", "t_new", "o_old", "o_new")}
    for _ in range(args.rounds):
        res["t_old"].append(_tension_cycles(app, old_w, args.cycles))
        res["t_new"].append(_tension_cycles(app, new_w, args.cycles))
        res["o_old"].append(_overlay_cycles(overlay, args.cycles, redraw=True))
        res["o_new"].append(_overlay_cycles(overlay, args.cycles, redraw=False))
    med = {k: float(np.median(v)) * 1e3 for k, v in res.items()}
    t_ratio, o_ratio = med["t_new"] / med["t_old"], med["o_new"] / med["o_old"]
    print("tension plots, cycle (append + refresh + paint), GUI-thread CPU, ms:")
    print(f"  previous {med['t_old']:.2f}, now {med['t_new']:.2f}, ratio {t_ratio:.2f}")
    print(f"  ({new_w[0].display_bins()} min/max pairs per curve now, {OLD_BINS} before)")
    print("video overlay repaint, GUI-thread CPU, ms:")
    print(f"  drawn anew {med['o_old']:.3f}, cached {med['o_new']:.3f}, ratio {o_ratio:.2f}")
    print(f"load at the end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
