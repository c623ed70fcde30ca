"""Planning time to every scripted view (target < 2 s per plan), against a baseline.

Baseline measured in the same process: one batched clearance query of the straight robot (the
unit of work the planner repeats), so the ratio says how many such queries a plan costs and is
comparable across loads. The time budget is lifted (30 s) so every plan does its full search
and the time is the work, not the budget. Prints the median of 3 seeded plans per view, the
outcome (planned / refused: the refusal is also planning work) and ``uptime``'s load.
Run: ``.venv/bin/python benchmarks/bench_planner.py``.
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from planning_engines import open_engine

from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.core.resources import resource_path
from ppcm_gui.planning.engine_model import ConsoleEngine
from ppcm_gui.planning.experiment import load_experiment
from ppcm_gui.planning.job import PlanningJob
from ppcm_gui.planning.planner import Planner
from ppcm_gui.planning.views import PlanRefused, ViewTarget

TARGET_S = 2.0
START = np.array([[0.0, 0.0, 38.0], [0.0, 0.0, 44.0], [0.0, 0.0, 78.0]])


def views():
    for name in ("experiment_turbine.toml", "experiment_compressor.toml"):
        data = load_experiment(resource_path("scripts", name))
        engine = ConsoleEngine.load(data["experiment"]["engine"])
        margin = float(data["experiment"].get("margin_mm", 0.5))
        for v in data["view"]:
            t = ViewTarget(v["stage"], v["blade"], v["side"], v.get("span", 0.6))
            yield f"{engine.name}: {v.get('label', '')[:48]}", engine, margin, t
    yield (
        "open test engine: feed + middle + distal bend",
        open_engine(),
        1.0,
        ViewTarget(0, 22, "aft", 0.3),
    )


def main() -> int:
    model = ManipulatorModel()
    base_engine = ConsoleEngine.load("turbine")
    pts = model.backbone_points(START, 60).reshape(-1, 3)
    t0 = time.perf_counter()
    for _ in range(50):
        base_engine.point_clearance(pts, 4.0, 11.0)
    base_ms = (time.perf_counter() - t0) / 50 * 1e3
    print(f"load (1 min) {os.getloadavg()[0]:.2f}; baseline clearance query {base_ms:.2f} ms")
    worst = 0.0
    every: list[float] = []
    for label, engine, margin, target in views():
        planner = Planner(engine, model, margin_mm=margin)
        times, outcome, ok = [], "", 0
        for seed in range(3):
            t0 = time.perf_counter()
            try:
                plan = planner.plan(target, START, seed=seed, budget_s=30.0)
                outcome = f"{len(plan.waypoints)} waypoints, {plan.min_clearance_mm:.2f} mm"
                ok += 1
            except PlanRefused as exc:
                outcome = f"refused ({str(exc)[:60]}...)"
            times.append(time.perf_counter() - t0)
        med = statistics.median(times)
        worst = max(worst, med)
        every += times
        print(
            f"{label:58s} {med:5.2f} s (max {max(times):5.2f} s, {med * 1e3 / base_ms:4.0f} x "
            f"base) planned {ok}/3: {outcome}"
        )
    # The console's path: the same plan through the background job (planning/job.py).
    label, engine, margin, target = list(views())[-1]
    job_times, job_ok = [], 0
    for seed in range(3):
        t0 = time.perf_counter()
        job = PlanningJob(Planner(engine, model, margin_mm=margin), target, START, seed=seed)
        while job.outcome() is None:  # the GUI's poll, at its 50 ms timer period
            time.sleep(0.05)
        job_times.append(time.perf_counter() - t0)
        job_ok += job.outcome() is not None and job.outcome().plan is not None  # type: ignore[union-attr]
    print(
        f"{label} through PlanningJob (2 s budget, 50 ms poll): median "
        f"{statistics.median(job_times):.2f} s, max {max(job_times):.2f} s, planned {job_ok}/3"
    )
    print(
        f"all plans: median {statistics.median(every):.2f} s, max {max(every):.2f} s; "
        f"load now {os.getloadavg()[0]:.2f}"
    )
    print(
        f"worst median {worst:.2f} s, target {TARGET_S:g} s: {'ok' if worst < TARGET_S else 'OVER'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
