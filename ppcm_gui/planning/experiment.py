"""The paper's inspection experiment (Sec. IV-B) as a scripted, headless, lock-step run.

A script (``resources/scripts/experiment_*.toml``) names the engine model and a list of views.
For each view: plan from where the robot is (planner), drive the plan on the lock-step simulator
(executor, real worker and plant), then record the figures from the plant's ground truth: the
minimum clearance of the true shape along the way, contact samples (target 0), time to reach the
view, rows crossed and the stages whose blades the camera sees (rays over the lens's field), and
a captured endoscope image of the true pose. A refused view is recorded with the planner's
reason; the run goes on with the next view. ``python -m ppcm_gui.planning.experiment SCRIPT
--out DIR [--reduced]`` writes ``DIR/results.json`` and the images.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ppcm_gui.planning.views import PlanRefused, ViewTarget

if TYPE_CHECKING:
    from ppcm_gui.planning.engine_model import ConsoleEngine

_EXPERIMENT_KEYS = {"name", "engine", "margin_mm", "budget_s", "max_s", "description"}
_VIEW_KEYS = {"label", "stage", "blade", "side", "span", "distance_mm"}


@dataclass
class ViewResult:
    label: str
    target: str
    planned: bool
    reason: str = ""
    plan_time_s: float = 0.0
    planned_clearance_mm: float = math.nan
    crossings: list[str] = field(default_factory=list)
    phases: list[str] = field(default_factory=list)
    reached: bool = False
    time_to_view_s: float = math.nan
    min_clearance_mm: float = math.nan
    contact_samples: int = 0
    plant_contact_samples: int = 0  # the plant touching its scene (the world), ground truth
    stages_seen: dict[str, list[int]] = field(default_factory=dict)
    image: str = ""


def load_experiment(path: str | Path) -> dict[str, Any]:
    """The script as a dict, validated: errors name the key, the value and what is allowed."""
    with open(path, "rb") as f:
        data = tomllib.load(f)
    exp = data.get("experiment")
    if not isinstance(exp, dict):
        raise ValueError(f"{path}: [experiment] table missing")
    unknown = sorted(set(exp) - _EXPERIMENT_KEYS)
    if unknown:
        raise ValueError(
            f"{path}: experiment.{unknown[0]}: unknown key; allowed {sorted(_EXPERIMENT_KEYS)}"
        )
    views = data.get("view")
    if not isinstance(views, list) or not views:
        raise ValueError(f"{path}: expected at least one [[view]] table")
    for i, v in enumerate(views):
        bad = sorted(set(v) - _VIEW_KEYS)
        if bad:
            raise ValueError(
                f"{path}: view[{i}].{bad[0]}: unknown key; allowed {sorted(_VIEW_KEYS)}"
            )
    return data


def seen_blades(
    engine: ConsoleEngine, pose: np.ndarray, fov_deg: float = 120.0
) -> dict[str, list[int]]:
    """Blades (per stage name) that rays over the lens's field of view meet first."""
    rot, o = pose[:3, :3], pose[:3, 3]
    out: dict[str, set[int]] = {}
    for th in np.linspace(0.0, math.radians(0.5 * fov_deg), 13):
        for ph in np.linspace(0.0, 2 * math.pi, 36, endpoint=False):
            d = rot @ np.array(
                [math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), math.cos(th)]
            )
            hit = engine.blade_at_ray(o, d)
            if hit is not None:
                out.setdefault(engine.stages[hit.stage].name, set()).add(int(hit.blade))
    return {k: sorted(v) for k, v in sorted(out.items())}


def run(
    script: str | Path,
    out_dir: str | Path,
    *,
    reduced: bool = False,
    seed: int = 0,
    free_space: bool = False,
    guard: bool = True,
) -> dict[str, Any]:
    """Run every view of ``script``; results (and images) in ``out_dir``. As in the console's
    world, the plant lives in the engine's scene (contact and gravity) unless ``free_space``,
    and the worker's clearance guard keeps clear of the engine unless ``guard`` is False."""
    from ppcm_gui.control.kinematics import ManipulatorModel
    from ppcm_gui.core.config import load_config
    from ppcm_gui.planning.engine_model import ConsoleEngine
    from ppcm_gui.planning.executor import PlanExecutor, State
    from ppcm_gui.planning.lockstep_run import LockstepRig, run_executor
    from ppcm_gui.planning.planner import Planner

    data = load_experiment(script)
    exp = data["experiment"]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    world = "none" if free_space else str(exp["engine"])
    guarded = str(exp["engine"]) if guard else "none"
    config = load_config(
        use_user_file=False,
        overrides={"sim": {"scene": world}, "guard": {"engine_model": guarded}},
    )
    model = ManipulatorModel(config)
    engine = ConsoleEngine.load(exp["engine"])
    radius = 0.5 * config.geometry.disk_outer_diameter_mm
    planner = Planner(
        engine, model, margin_mm=float(exp.get("margin_mm", 0.5)), disk_mm=2.0 * radius
    )
    max_s = float(exp.get("max_s", 300.0)) * (0.5 if reduced else 1.0)
    results: list[ViewResult] = []
    t_wall = time.perf_counter()
    with LockstepRig(config, seed=seed) as rig:
        for _ in range(50):  # the first snapshots
            rig.step()
        for i, v in enumerate(data["view"]):
            target = ViewTarget(
                int(v["stage"]),
                int(v["blade"]),
                str(v["side"]),
                float(v.get("span", 0.6)),
                float(v.get("distance_mm", 10.0)),
            )
            label = str(v.get("label", f"view {i + 1}"))
            res = ViewResult(
                label, f"stage {target.stage} blade {target.blade} {target.side}", False
            )
            start = np.array(rig.worker.controller.commanded)
            try:
                plan = planner.plan(
                    target, start, budget_s=float(exp.get("budget_s", 2.0)), seed=seed
                )
            except PlanRefused as exc:
                res.reason = str(exc)
                results.append(res)
                continue
            res.planned = True
            res.plan_time_s = plan.plan_time_s
            res.planned_clearance_mm = plan.min_clearance_mm
            res.crossings = list(plan.crossings)
            res.phases = [name for name, _ in plan.phases]
            ex = PlanExecutor(plan)
            ex.start()
            r = run_executor(rig, ex, engine, model, radius_mm=radius, max_s=max_s)
            res.reached = r.state is State.DONE
            res.reason = r.failure
            res.time_to_view_s = r.t_s
            res.min_clearance_mm = r.min_clearance_mm
            res.contact_samples = r.contact_samples
            res.plant_contact_samples = r.plant_contact_samples
            pose = model.tip_pose(r.final_configuration)
            res.stages_seen = seen_blades(engine, pose)
            res.image = _capture(exp["engine"], pose, out / f"{exp.get('name', 'run')}-{i + 1}.png")
            results.append(res)
    summary = {
        "experiment": exp.get("name", Path(script).stem),
        "engine": exp["engine"],
        "world": world,  # the scene the plant lived in ("none": free space)
        "guard": guarded,  # the clearance guard's engine model ("none": off)
        "margin_mm": planner.margin_mm,
        "reduced": reduced,
        "wall_s": time.perf_counter() - t_wall,
        "load": os.getloadavg()[0],
        "views": [asdict(r) for r in results],
    }
    tmp = out / "results.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2, default=float))
    tmp.replace(out / "results.json")
    return summary


def _capture(engine_name: str, pose: np.ndarray, path: Path) -> str:
    """The simulated endoscope's image of the true pose (written via a temp file)."""
    import cv2

    from ppcm_gui.devices.sim.endoscope import EndoscopeRenderer
    from ppcm_gui.devices.sim.scene import Scene

    frame = EndoscopeRenderer(Scene.load(engine_name), width=640, height=480).render(pose)
    tmp = path.with_suffix(".tmp.png")
    cv2.imwrite(str(tmp), frame)
    tmp.replace(path)
    return path.name


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("script")
    ap.add_argument("--out", required=True)
    ap.add_argument("--reduced", action="store_true", help="shorter time limits (CI)")
    ap.add_argument(
        "--free-space",
        action="store_true",
        help="the plant in free space (no contact, no gravity) instead of the engine's scene",
    )
    ap.add_argument("--no-guard", action="store_true", help="the clearance guard off")
    args = ap.parse_args(argv)
    summary = run(
        args.script,
        args.out,
        reduced=args.reduced,
        free_space=args.free_space,
        guard=not args.no_guard,
    )
    json.dump(summary, sys.stdout, indent=2, default=float)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
