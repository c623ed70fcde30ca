"""What the GUI thread pays for measure mode's matching, before and after the worker thread.

A rendered compressor pair (18 mm, 2 mm baseline) with two marks, and a third view 2 mm across:
the matching and the length's propagation synchronously (what the GUI thread did before), the
GUI thread's part with the matching on a ``ThreadPoolExecutor`` (submit + the timer's done()
polls until the result is there), and the three-view matching + length.

    .venv/bin/python benchmarks/bench_measure_match.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from test_measurement_stereo import _compressor, _rendered_pair

from ppcm_gui.measurement.measure import PointSet
from ppcm_gui.measurement.multiview import MultiPointSet
from ppcm_gui.measurement.stereo import StereoPair


def _job(pair: StereoPair, marks: np.ndarray) -> float:
    return PointSet.mark(pair, marks).length().value


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    pair, uv_a, _, _ = _rendered_pair(1, 0.1)
    marks = np.stack([uv_a, uv_a + np.array([0.0, 40.0])])
    _, r = _compressor()
    pose_c = pair.pose_a.copy()
    pose_c[:3, 3] += 2.0 * pair.pose_a[:3, 1]
    view_c = StereoPair(pair.image_a, r.render(pose_c, index=2), pair.pose_a, pose_c,
                        pair.camera, pair.motion_cov)  # fmt: skip
    sync, gui, three, late, idle = [], [], [], [], []
    for _ in range(100):  # the baseline: the same ticks with nothing running beside them
        t1 = time.perf_counter()
        time.sleep(0.02)
        idle.append(time.perf_counter() - t1 - 0.02)
    with ThreadPoolExecutor(max_workers=1) as ex:
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            _job(pair, marks)
            sync.append(time.perf_counter() - t0)
            spent = 0.0
            t0 = time.perf_counter()
            fut = ex.submit(_job, pair, marks)
            spent += time.perf_counter() - t0
            while True:  # the GUI timer's 20 ms ticks, each one done() poll
                t0 = time.perf_counter()
                done = fut.done()
                spent += time.perf_counter() - t0
                if done:
                    break
                t1 = time.perf_counter()
                time.sleep(0.02)
                late.append(time.perf_counter() - t1 - 0.02)  # the GIL the worker holds
            fut.result()
            gui.append(spent)
            t0 = time.perf_counter()
            MultiPointSet.mark((pair, view_c), marks).length()
            three.append(time.perf_counter() - t0)
    print(f"matching + length in the GUI thread (before): median {np.median(sync) * 1e3:.0f} ms")
    print(f"GUI thread's part with the worker thread: median {np.median(gui) * 1e3:.3f} ms "
          f"(ratio {np.median(gui) / np.median(sync):.5f})")  # fmt: skip
    lm, l95, lx = (1e3 * f(late) for f in (np.median, lambda a: np.percentile(a, 95), np.max))
    print(f"20 ms GUI ticks while the worker matches: late by median {lm:.1f} ms, "
          f"p95 {l95:.1f} ms, max {lx:.1f} ms (idle: median {1e3 * np.median(idle):.1f}, "
          f"p95 {1e3 * np.percentile(idle, 95):.1f} ms)")  # fmt: skip
    print(f"three views (B, C) matching + length (worker thread): {np.median(three) * 1e3:.0f} ms")
    print(f"load average {os.getloadavg()}")


if __name__ == "__main__":
    main()
