"""Plant step medians of two source trees, alternated in fresh processes (issue 14: < 0.5 ms).

Each round runs one child process per tree (``PYTHONPATH=<tree>``), in alternating order, and
each child steps three plants interleaved step by step so the load hits them alike: the free
plant (no scene, no gravity), the turbine scene (gravity + contact broad phase, tendons
moving) and pressed on a plate (contact + gravity every step). It prints every round's
medians, the medians over rounds, the ratios tree B / tree A and the load. Extract the
baseline first, e.g. ``git archive 050cfea | tar -x -C /tmp/base``:

    .venv/bin/python benchmarks/bench_plant_step_ab.py /tmp/base . [--rounds 5] [--steps 400]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

# the child: plain plant steps; only the public Plant API, so any tree runs it
_CHILD = r"""
import json, sys, time
import numpy as np
from ppcm_gui.core.config import load_config
from ppcm_gui.devices.sim.fixtures import wall_scene
from ppcm_gui.devices.sim.plant import Plant
from ppcm_gui.devices.sim.scene import Scene

steps = int(sys.argv[1])
cfg = load_config(use_user_file=False)
free_cfg = load_config(use_user_file=False, overrides={"sim": {"gravity_m_s2": 0.0}})
plants = {
    "free": Plant(free_cfg),
    "turbine": Plant(cfg, scene=Scene.load("turbine")),
    "plate": Plant(cfg, scene=Scene.from_dict(wall_scene(gravity_m_s2=9.81))),
}
moving = np.zeros(9)
moving[[6, 8]] = -2.0
pressing = np.zeros(9)
pressing[[6, 8]] = -4.0
vel = {"free": moving, "turbine": moving, "plate": pressing}
for _ in range(200):
    plants["plate"].step(0.002, pressing, 0.0, (True,) * 4)
assert plants["plate"].sim_contacts(), "expected contact with the plate"
times = {name: [] for name in plants}
for _ in range(steps):
    for name, plant in plants.items():
        t0 = time.perf_counter()
        plant.step(0.002, vel[name], 0.0, (True,) * 4)
        times[name].append(time.perf_counter() - t0)
out = {name: 1e6 * float(np.median(ts)) for name, ts in times.items()}
out["u_plate"] = plants["plate"].sim_curvature_vectors().ravel().tolist()
out["u_turbine"] = plants["turbine"].sim_curvature_vectors().ravel().tolist()
print(json.dumps(out))
"""

_CASES = ("free", "turbine", "plate")


def _run(tree: Path, steps: int) -> dict[str, object]:
    env = dict(os.environ, PYTHONPATH=str(tree))
    done = subprocess.run(
        [sys.executable, "-c", _CHILD, str(steps)],
        env=env,
        cwd=tree,
        capture_output=True,
        text=True,
        check=True,
    )
    result: dict[str, object] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("tree_a", type=Path, help="the baseline tree")
    parser.add_argument("tree_b", type=Path, help="the tree under test")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=400)
    args = parser.parse_args()
    trees = {"A": args.tree_a.resolve(), "B": args.tree_b.resolve()}
    print(f"A = {trees['A']}\nB = {trees['B']}")
    runs: dict[str, list[dict[str, object]]] = {"A": [], "B": []}
    for r in range(args.rounds):
        order = ("A", "B") if r % 2 == 0 else ("B", "A")
        for key in order:
            res = _run(trees[key], args.steps)
            runs[key].append(res)
            cells = "  ".join(f"{c} {float(res[c]):6.0f} us" for c in _CASES)  # type: ignore[arg-type]
            print(f"round {r + 1} {key}: {cells}   load {os.getloadavg()[0]:.2f}")
    print()
    for c in _CASES:
        a = statistics.median(float(x[c]) for x in runs["A"])  # type: ignore[arg-type]
        b = statistics.median(float(x[c]) for x in runs["B"])  # type: ignore[arg-type]
        lo_b = min(float(x[c]) for x in runs["B"])  # type: ignore[arg-type]
        hi_b = max(float(x[c]) for x in runs["B"])  # type: ignore[arg-type]
        print(
            f"{c:8s}: A {a:6.0f} us  B {b:6.0f} us (B range {lo_b:.0f}-{hi_b:.0f})  "
            f"B/A {b / a:.2f}  ({a / b:.2f}x faster)"
        )
    for key in ("A", "B"):
        free = statistics.median(float(x["free"]) for x in runs[key])  # type: ignore[arg-type]
        rel = "  ".join(
            f"{c} {statistics.median(float(x[c]) for x in runs[key]) / free:.2f}x"  # type: ignore[arg-type]
            for c in ("turbine", "plate")
        )
        print(f"tree {key} relative to its free plant: {rel}")
    for name in ("u_plate", "u_turbine"):
        ua = runs["A"][-1][name]
        ub = runs["B"][-1][name]
        diff = max(abs(x - y) for x, y in zip(ua, ub, strict=True))  # type: ignore[call-overload]
        print(f"final {name[2:]} curvature, largest difference A vs B: {diff:.1e} 1/mm")
    print(f"load average at the end {os.getloadavg()}")


if __name__ == "__main__":
    main()
