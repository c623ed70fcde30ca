"""Uncommanded motion in lock-step: the soak's random operator on the simulator's virtual clock.

    .venv/bin/python benchmarks/idle_motion.py [--seconds 120] [--seed 0] [--gains 0,1]

The same seeded episodes as ``soak.py``/``loaded_host.py`` (bend, rotate, push-pull, idle,
straighten, refreshed every 50 ms), but the worker ticks against ``LockstepSimulator`` one
control period at a time, so the figures do not depend on the host's load. For every idle
episode the plant's ground-truth bend of each section is taken ``SETTLE_S`` after the episode
starts (the dead-man hold of the last command has run out) and at its end; the largest change
is that episode's uncommanded motion (issue 12 target: <= 0.5 deg). Run once per
``compliance_feedforward_gain`` in ``--gains`` for the side-by-side (docs/reliability.md).
"""

from __future__ import annotations

import argparse
import random
import statistics
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT))

from faults.campaign import Rig  # noqa: E402
from soak import RandomOperator  # noqa: E402

from ppcm_gui.core import commands as cmd  # noqa: E402
from ppcm_gui.core.config import load_config  # noqa: E402

SETTLE_S = 0.3  # as loaded_host.py
REFRESH_S = 0.05


def run(seconds: float, seed: int, gain: float) -> tuple[list[tuple[str, float, int]], int]:
    config = load_config(
        use_user_file=False, overrides={"control": {"compliance_feedforward_gain": gain}}
    )
    n_h = np.array([s.n_segments for s in config.sections]) * config.geometry.disk_height_mm

    def bend(c: np.ndarray) -> np.ndarray:
        return np.degrees(c[:, 0] * np.maximum(c[:, 2] - n_h, 0.0))

    episodes: list[tuple[str, float, int]] = []  # (kind before, worst deg, section)
    stops = 0
    with Rig(config, seed) as rig:
        rig.past_startup_grace()
        worker, plant = rig.worker, rig.sim.plant
        op = RandomOperator(config, random.Random(seed))
        kind, before, idle_t, ref, next_t = None, "start", None, None, 0.0
        end = rig.now + seconds
        while rig.now < end:
            now = rig.now
            if now >= next_t:
                next_t = now + REFRESH_S
                if worker.safe_stop is not None:
                    stops += 1
                    worker.send(cmd.AcknowledgeSafeStop())
                command = op.next_command(now, worker.latest_snapshot())
                if op.kind != kind:
                    if ref is not None:
                        change = np.abs(bend(np.asarray(plant.sim_configuration())) - ref)
                        episodes.append((before, float(change.max()), int(change.argmax())))
                        ref = None
                    before, kind = kind or "start", op.kind
                    idle_t = now if kind == "idle" else None
                if idle_t is not None and ref is None and now - idle_t >= SETTLE_S:
                    ref = bend(np.asarray(plant.sim_configuration()))
                if command is not None:
                    worker.send(command)
            rig.step()
    return episodes, stops


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=120.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--gains", default="0,1")
    args = ap.parse_args()
    print(f"lock-step, {args.seconds:g} s simulated per gain, seed {args.seed}")
    print(f"{'gain':>5} {'idle':>5} {'median deg':>11} {'worst deg':>10}  worst after   stops")
    for gain in (float(g) for g in args.gains.split(",")):
        eps, stops = run(args.seconds, args.seed, gain)
        worst = max(eps, key=lambda e: e[1], default=("-", 0.0, -1))
        med = statistics.median(e[1] for e in eps) if eps else float("nan")
        print(
            f"{gain:5.2f} {len(eps):5d} {med:11.3f} {worst[1]:10.3f}  "
            f"{worst[0]:<10} s{worst[2]}  {stops:5d}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
