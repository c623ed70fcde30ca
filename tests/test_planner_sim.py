"""A plan driven on the simulator in lock-step (real worker, CAN station, plant): the true shape
reaches the view and keeps the margin along the way (plant ground truth, not the controller)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from planning_engines import open_engine

from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.core.config import load_config
from ppcm_gui.planning.executor import PlanExecutor, State
from ppcm_gui.planning.lockstep_run import LockstepRig, run_executor
from ppcm_gui.planning.planner import Planner
from ppcm_gui.planning.views import ViewTarget, view_geometry

CFG = load_config(use_user_file=False)


def test_the_executed_plan_reaches_the_view_without_touching_metal():
    model = ManipulatorModel(CFG)
    engine = open_engine()
    target = ViewTarget(0, 22, "aft", span=0.3)
    with LockstepRig(CFG) as rig:
        for _ in range(50):
            rig.step()
        start = np.array(rig.worker.controller.commanded)
        plan = Planner(engine, model, margin_mm=1.0).plan(target, start, budget_s=30.0)
        ex = PlanExecutor(plan)
        ex.start()
        result = run_executor(rig, ex, engine, model, radius_mm=4.0, max_s=120.0)
    assert result.state is State.DONE, (result.failure, result.log)
    assert result.contact_samples == 0
    # The plant follows the commanded path within its tracking error: most of the margin stays.
    assert result.min_clearance_mm >= 0.5 * plan.margin_mm, result.min_clearance_mm
    true = result.final_configuration
    assert np.allclose(true[:, 2], plan.goal[:, 2], atol=1.0)
    pose = model.tip_pose(true)
    # the aim point, a hair inside the blade edge: a ray at the very edge meets the plate or
    # not by rounding (p14 found it missing by 9e-15 mm of chord)
    point = view_geometry(engine, target, 8.0, 1.0).aim
    ray = point - pose[:3, 3]
    assert math.degrees(math.acos(ray @ pose[:3, 2] / np.linalg.norm(ray))) <= 60.0  # in the lens
    hit = engine.blade_at_ray(pose[:3, 3], ray)
    assert hit is not None and (hit.stage, hit.blade) == (0, 22)
