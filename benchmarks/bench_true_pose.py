"""The simulated endoscope's true-pose query: its round trip and what it costs the 500 Hz loop.

The console's camera thread asks the plant for its true configuration once per frame
(``console/true_pose.py``): a call from the GUI process through the control process to the
station process and back. This starts the console's default worker (child process, simulator
in a third process), lets it settle, then alternates phases of ``--seconds`` each: without
queries (baseline) and with one query per 33 ms from a thread (a 30 frames/s camera). It prints
the round trip (median, p99) and, per phase, the loop's own rate and p99 jitter (median of
the per-snapshot values), and their ratio to the baseline measured in the same process.

    python benchmarks/bench_true_pose.py [--seconds 20] [--rounds 2]
"""

from __future__ import annotations

import argparse
import os
import statistics
import threading
import time

import numpy as np

from ppcm_gui.console.true_pose import TruePose
from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.control.process import WorkerProcess
from ppcm_gui.core.config import load_config


def _phase(worker: WorkerProcess, seconds: float, truth: TruePose | None) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {"rate": [], "p99": [], "rtt_ms": []}
    stop = threading.Event()

    def camera() -> None:
        assert truth is not None
        next_t = time.perf_counter()
        while not stop.is_set():
            t0 = time.perf_counter()
            if truth() is not None:
                out["rtt_ms"].append((time.perf_counter() - t0) * 1e3)
            next_t += 1 / 30
            stop.wait(max(0.0, next_t - time.perf_counter()))

    thread = threading.Thread(target=camera, daemon=True) if truth is not None else None
    if thread is not None:
        thread.start()
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for snap in worker.drain_snapshots():
            out["rate"].append(snap.loop.rate_hz)
            out["p99"].append(snap.loop.jitter_p99_ms)
        time.sleep(0.02)
    stop.set()
    if thread is not None:
        thread.join()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    config = load_config(use_user_file=False)
    model = ManipulatorModel(config)
    worker = WorkerProcess(config)
    worker.start()
    try:
        truth = TruePose(
            lambda name, timeout: worker.simulator_call(name, timeout=timeout),
            lambda: worker.has_simulator,
            model.tip_pose,
        )
        _phase(worker, 3.0, None)  # settle
        phases: dict[str, dict[str, list[float]]] = {
            "no queries": {"rate": [], "p99": [], "rtt_ms": []},
            "30 queries/s": {"rate": [], "p99": [], "rtt_ms": []},
        }
        for _ in range(args.rounds):
            for name, t in (("no queries", None), ("30 queries/s", truth)):
                for k, v in _phase(worker, args.seconds, t).items():
                    phases[name][k] += v
    finally:
        worker.stop()
    print(f"load average {os.getloadavg()[0]:.2f}, {args.rounds} x {args.seconds:g} s per phase")
    base = phases["no queries"]
    for name, p in phases.items():
        rate, p99 = statistics.median(p["rate"]), statistics.median(p["p99"])
        line = f"{name:>13}: loop {rate:6.1f} Hz ({rate / statistics.median(base['rate']):.3f}x)"
        line += f", jitter p99 {p99:.3f} ms ({p99 / statistics.median(base['p99']):.2f}x)"
        if p["rtt_ms"]:
            rtt = np.asarray(p["rtt_ms"])
            line += f", round trip median {np.median(rtt):.2f} ms, p99 {np.percentile(rtt, 99):.2f}"
            line += f" ms ({len(rtt)} calls, {truth.failures} failed)"
        print(line)


if __name__ == "__main__":
    main()
