"""The 500 Hz loop in the console's world: free space against the compressor and turbine scenes.

The console's embedded simulator lives in the scene its endoscope shows (docs/simulator.md,
"The console's world"): the station's plant resolves contact and gravity, and the control
loop's clearance guard evaluates the engine model every 5 ticks. This starts the console's
default worker (child process, station in a third process) once per world, alternated round by
round so the load hits all alike, lets each settle, and prints per world the loop's own figures
(median over snapshots): achieved rate, tick compute, p99 jitter, and the rate the headroom
probe settled on, plus the ratio of tick compute to free space measured in the same run.

    python benchmarks/bench_world.py [--seconds 10] [--rounds 2]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

from ppcm_gui.control.process import WorkerProcess
from ppcm_gui.core.config import load_config

WORLDS = ("none", "compressor", "turbine")


def run(scene: str, seconds: float) -> dict[str, list[float]]:
    over = {} if scene == "none" else {"sim": {"scene": scene}, "guard": {"engine_model": scene}}
    worker = WorkerProcess(load_config(use_user_file=False, overrides=over))
    worker.start()
    out: dict[str, list[float]] = {"rate": [], "compute": [], "p99": []}
    try:
        time.sleep(2.0)  # link up, first evaluation
        worker.drain_snapshots()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            for snap in worker.drain_snapshots():
                out["rate"].append(snap.loop.rate_hz)
                out["compute"].append(snap.loop.tick_compute_us)
                out["p99"].append(snap.loop.jitter_p99_ms)
            time.sleep(0.05)
    finally:
        worker.stop()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    figures: dict[str, dict[str, list[float]]] = {
        w: {"rate": [], "compute": [], "p99": []} for w in WORLDS
    }
    for _ in range(args.rounds):
        for world in WORLDS:
            for key, values in run(world, args.seconds).items():
                figures[world][key] += values
    print(
        f"load average {load0:.2f} -> {os.getloadavg()[0]:.2f}; "
        f"{args.rounds} x {args.seconds:g} s per world"
    )
    free = statistics.median(figures["none"]["compute"])
    for world, f in figures.items():
        rate, comp = statistics.median(f["rate"]), statistics.median(f["compute"])
        p99 = statistics.median(f["p99"])
        print(
            f"  {world:>10}: loop {rate:6.1f} Hz, tick compute {comp:7.1f} us "
            f"({comp / free:.2f}x free space), jitter p99 {p99:.3f} ms, "
            f"rate < 490 Hz in {sum(r < 490 for r in f['rate'])} of {len(f['rate'])} snapshots"
        )


if __name__ == "__main__":
    main()
