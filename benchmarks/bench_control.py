"""Control-loop benchmark: tick compute time, achieved rate and period jitter at 500 Hz.

    .venv/bin/python benchmarks/bench_control.py [--seconds 5]

1. ``Controller.step`` and a whole ``ControlWorker.tick`` (fake station, no threads): median
   and p99 microseconds; baseline: one 9x9 matrix-vector product + 3x3 copy in the same process.
2. The threaded worker at 500 Hz against the embedded simulator (CAN on the virtual bus, the
   station node and plant threads in the same process): achieved rate, |period - 2 ms| p50/p99,
   overruns; baseline: a bare deadline loop (same scheduler, no work) next to the same simulator.
Targets: tick < 200 us median, p99 jitter < 0.5 ms. Machine load changes the second part a
lot (Python threads share one GIL): compare the ratio to the baseline, not only the figures.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from fakes import FakeStation

from ppcm_gui.control.controller import Controller
from ppcm_gui.control.worker import ControlWorker
from ppcm_gui.core import commands as cmd
from ppcm_gui.core.config import load_config


def _times_us(fn, n: int) -> np.ndarray:
    out = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        fn()
        out[i] = (time.perf_counter() - t0) * 1e6
    return out


def bench_compute(n: int = 3000) -> None:
    cfg = load_config(use_user_file=False)
    station = FakeStation(cfg, auto=False)
    c = np.array([[0.012, 0.5, 60.0], [0.01, -1.0, 70.0], [0.008, 2.0, 100.0]])
    station.set_configuration(c)
    ctl = Controller(cfg, station.model)
    ctl.calibrate(np.zeros(9))
    ctl.measure(station.positions, station.tensions)
    ctl._cmd = ctl.measured.copy()
    ctl.set_velocity(np.array([[0.002, 0.1, 0.0], [0.0, 0.0, 0.0], [0.001, 0.0, 0.0]]))
    p, t = station.positions.copy(), station.tensions + 0.3

    jac, vec = np.random.default_rng(0).random((9, 9)), np.ones(9)
    base = _times_us(lambda: (jac @ vec, c.copy()), n)
    step = _times_us(lambda: ctl.step(0.002, p, t), n)

    w_station = FakeStation(cfg, auto=False)
    worker = ControlWorker(cfg, w_station, backend="bench", model=w_station.model)
    clock = [0.0]

    def tick() -> None:
        if int(clock[0] * 500) % 25 == 0:
            worker.send(cmd.SetSectionVelocity(1, kappa_dot=0.004))
        worker.tick(clock[0])
        w_station.advance(0.002)
        clock[0] += 0.002

    whole = _times_us(tick, n)
    b = float(np.median(base))
    print(f"baseline (9x9 matvec + copy): median {b:7.1f} us")
    for name, arr in (("Controller.step", step), ("ControlWorker.tick", whole)):
        med, p99 = float(np.median(arr)), float(np.percentile(arr, 99))
        print(f"{name:22s}: median {med:7.1f} us  p99 {p99:7.1f} us  ratio {med / b:6.1f}x")


def _jitter(periods_s: np.ndarray, nominal: float) -> tuple[float, float, float]:
    j = np.abs(periods_s - nominal) * 1e3
    return 1.0 / float(np.mean(periods_s)), float(np.percentile(j, 50)), float(np.percentile(j, 99))


def bench_loop(seconds: float) -> None:
    from ppcm_gui.control import worker as worker_mod
    from ppcm_gui.devices.factory import open_station

    cfg = load_config(use_user_file=False)
    period = 1.0 / cfg.control.rate_hz

    # baseline: the same sleep-then-spin deadline loop doing nothing, beside the simulator
    with open_station(cfg) as handle:
        time.sleep(0.3)
        starts = []
        next_t = time.perf_counter()
        end = next_t + seconds
        while next_t < end:
            remaining = next_t - time.perf_counter()
            if remaining > worker_mod._SPIN_S:
                time.sleep(remaining - worker_mod._SPIN_S)
            while time.perf_counter() < next_t:
                time.sleep(0)
            starts.append(time.perf_counter())
            next_t += period
        handle.station.send_heartbeat()
    base = _jitter(np.diff(starts), period)

    periods: list[float] = []
    computes: list[float] = []

    def on_tick(rec) -> None:
        periods.append(rec.period_s)
        computes.append(rec.compute_s)

    with open_station(cfg) as handle:
        worker = ControlWorker(cfg, handle.station, backend=handle.description, on_tick=on_tick)
        worker.start()
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            worker.send(cmd.SetSectionVelocity(0, kappa_dot=0.002, phi_dot=0.0))
            time.sleep(0.05)
            worker.drain_snapshots()
        worker.send(cmd.StopMotion())
        snap = worker.latest_snapshot()
        worker.stop()
    run = _jitter(np.array(periods[10:]), period)
    print(
        f"bare deadline loop + simulator : {base[0]:6.1f} Hz  jitter p50 {base[1]:.3f} ms  "
        f"p99 {base[2]:.3f} ms"
    )
    print(
        f"ControlWorker + simulator      : {run[0]:6.1f} Hz  jitter p50 {run[1]:.3f} ms  "
        f"p99 {run[2]:.3f} ms  (ratio p99 {run[2] / max(base[2], 1e-6):.2f}x baseline)"
    )
    print(
        f"  tick compute in the loop: median {np.median(computes) * 1e6:.0f} us, "
        f"overruns {snap.loop.overruns if snap else '?'}, safe stop "
        f"{snap.safe_stop.cause.value if snap and snap.safe_stop else 'none'}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    args = ap.parse_args()
    bench_compute()
    bench_loop(args.seconds)


if __name__ == "__main__":
    main()
