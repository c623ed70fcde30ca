"""Cost of one simulator plant step (target: median under 0.5 ms at the 500 Hz station tick).

Run: ``.venv/bin/python benchmarks/bench_plant.py [--steps N]``. Prints median and p99 of
``Plant.step`` in four regimes (tendons moving with all grippers closed; idle, where the settled
equilibrium is reused; pushing the proximal tube in Table I row 1, which adds the tube sliding
check; a cold equilibrium solve), each with its ratio to a baseline measured in the same process:
one 6x6 ``np.linalg.solve``.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from ppcm_gui.core.config import load_config
from ppcm_gui.devices.sim.plant import Plant

DT = 0.002


def _stats(samples: list[float]) -> tuple[float, float]:
    arr = np.array(samples) * 1e6
    return float(np.median(arr)), float(np.percentile(arr, 99))


def _baseline(n: int) -> float:
    rng = np.random.default_rng(0)
    a = rng.normal(size=(6, 6)) + 6 * np.eye(6)
    b = rng.normal(size=6)
    samples = []
    for _ in range(n):
        t0 = time.perf_counter()
        np.linalg.solve(a, b)
        samples.append(time.perf_counter() - t0)
    return _stats(samples)[0]


def _time_steps(plant: Plant, n: int, grip: tuple, ballscrew: float) -> list[float]:
    samples = []
    for i in range(n):
        phase = 2 * math.pi * i * DT
        vel = 3.0 * np.sin(phase * 0.5 + np.arange(9))  # every motor moving, smoothly
        t0 = time.perf_counter()
        plant.step(DT, vel, ballscrew, grip)
        samples.append(time.perf_counter() - t0)
    return samples


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5000)
    args = parser.parse_args()
    config = load_config(use_user_file=False)
    base = _baseline(20000)
    print(f"baseline 6x6 np.linalg.solve: median {base:.2f} us")

    plant = Plant(config)
    _time_steps(plant, 200, (True,) * 4, 0.0)  # warm-up
    med, p99 = _stats(_time_steps(plant, args.steps, (True,) * 4, 0.0))
    print(
        f"step, tendons moving, all closed : median {med:7.1f} us  p99 {p99:7.1f} us  "
        f"ratio {med / base:6.1f}x baseline"
    )

    samples = []
    for _ in range(args.steps):  # nothing moves: the settled equilibrium is reused
        t0 = time.perf_counter()
        plant.step(DT, np.zeros(9), 0.0, (True,) * 4)
        samples.append(time.perf_counter() - t0)
    med, p99 = _stats(samples[10:])
    print(
        f"step, idle (settled)             : median {med:7.1f} us  p99 {p99:7.1f} us  "
        f"ratio {med / base:6.1f}x baseline"
    )

    plant = Plant(config)
    row1 = (False, False, False, True)
    for _ in range(150):
        plant.step(DT, np.zeros(9), 0.0, row1)
    n = min(args.steps, 2500)  # 5 s at 2 mm/s stays inside area I
    med, p99 = _stats(_time_steps(plant, n, row1, 2.0))
    print(
        f"step, pushing tube 1 (row 1)     : median {med:7.1f} us  p99 {p99:7.1f} us  "
        f"ratio {med / base:6.1f}x baseline"
    )

    cold = []
    rng = np.random.default_rng(1)
    for _ in range(200):
        model = plant.model
        start = rng.uniform(-0.02, 0.02, 6)
        t0 = time.perf_counter()
        model.solve(start, 200)
        cold.append(time.perf_counter() - t0)
    med, p99 = _stats(cold)
    print(
        f"cold equilibrium solve           : median {med:7.1f} us  p99 {p99:7.1f} us  "
        f"ratio {med / base:6.1f}x baseline"
    )


if __name__ == "__main__":
    main()
