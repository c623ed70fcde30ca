"""Planning off the GUI thread (planning/job.py, widgets/view3d_dock.py): the job returns what
a direct call returns, a superseded request is cancelled and its result dropped, and the
console's event loop keeps running while a deliberately slow planner works. Conditions are
waited for; no wall-clock duration is asserted."""

from __future__ import annotations

import sys
import threading
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from planning_engines import open_engine

from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.planning.job import PlanningJob, PlanningSlot
from ppcm_gui.planning.planner import Plan, PlanCancelled, Planner
from ppcm_gui.planning.views import PlanRefused, ViewTarget

MODEL = ManipulatorModel()
START = np.array([[0.0, 0.0, 38.0], [0.0, 0.0, 44.0], [0.0, 0.0, 78.0]])
TARGET = ViewTarget(0, 22, "aft", span=0.3)
WAIT_S = 120.0  # generous: the machine is shared; only a hang fails


class GatedPlanner:
    """Blocks until ``release`` is set (or it is cancelled), then returns ``result``."""

    def __init__(self, result: Plan | None = None, refusal: str = "") -> None:
        self.release = threading.Event()
        self.started = threading.Event()
        self.stopped_by_cancel = False
        self.result, self.refusal = result, refusal

    def plan(self, target, start, *, budget_s=1.8, seed=0, cancelled=None):
        self.started.set()
        while not self.release.wait(0.005):
            if cancelled is not None and cancelled():
                self.stopped_by_cancel = True
                raise PlanCancelled("planning cancelled: superseded by a newer request")
        if self.result is None:
            raise PlanRefused(self.refusal)
        return self.result


def test_the_job_returns_the_same_plan_as_a_direct_call():
    planner = Planner(open_engine(), MODEL, margin_mm=1.0)
    direct = planner.plan(TARGET, START, budget_s=30.0, seed=3)
    outcome = PlanningJob(planner, TARGET, START, budget_s=30.0, seed=3).wait(WAIT_S)
    assert outcome is not None and outcome.plan is not None and outcome.refusal == ""
    assert len(outcome.plan.waypoints) == len(direct.waypoints)
    for a, b in zip(outcome.plan.waypoints, direct.waypoints, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    np.testing.assert_allclose(outcome.plan.clearance_mm, direct.clearance_mm, atol=1e-12)


def test_a_refusal_comes_back_as_its_reason():
    from ppcm_gui.planning.engine_model import ConsoleEngine

    planner = Planner(ConsoleEngine.load("turbine"), MODEL, margin_mm=0.5)
    target = ViewTarget(1, 0, "aft")  # R1: behind the too-tight NGV2
    with pytest.raises(PlanRefused) as direct:
        planner.plan(target, START)
    outcome = PlanningJob(planner, target, START).wait(WAIT_S)
    assert outcome is not None and outcome.plan is None
    assert outcome.refusal == f"refused: {direct.value}" and "NGV2" in outcome.refusal


def test_a_planner_error_is_reported_not_raised():
    class Broken:
        def plan(self, *a, **k):
            raise ZeroDivisionError("boom")

    outcome = PlanningJob(Broken(), TARGET, START).wait(WAIT_S)
    assert outcome is not None and outcome.plan is None
    assert outcome.refusal == "planner error: ZeroDivisionError: boom"


def test_the_job_copies_its_start_and_never_blocks_the_caller():
    gate = GatedPlanner(refusal="no")
    start = START.copy()
    job = PlanningJob(gate, TARGET, start)
    assert gate.started.wait(WAIT_S)
    start[:] = 0.0  # the caller's array changes; the job keeps its own
    assert job.outcome() is None and not job.done()
    gate.release.set()
    assert job.wait(WAIT_S) is not None and job.outcome().refusal == "refused: no"


def test_a_superseded_request_is_cancelled_and_its_result_dropped():
    slot = PlanningSlot()
    old = GatedPlanner(refusal="old")
    new = GatedPlanner(refusal="new")
    first = slot.submit(old, TARGET, START)
    assert old.started.wait(WAIT_S) and slot.busy
    second = slot.submit(new, TARGET, START)
    assert first.cancelled and first.wait(WAIT_S) is not None and old.stopped_by_cancel
    assert slot.poll() is None  # the old one is done, but it is not the current request
    new.release.set()
    assert second.wait(WAIT_S) is not None
    outcome = slot.poll()
    assert (
        outcome is not None
        and outcome.request == second.request
        and outcome.refusal == ("refused: new")
    )
    assert slot.poll() is None and not slot.busy  # delivered once


def test_the_real_planner_stops_when_cancelled():
    planner = Planner(open_engine(), MODEL, margin_mm=1.0)
    with pytest.raises(PlanCancelled):
        planner.plan(TARGET, START, budget_s=30.0, cancelled=lambda: True)


def _dock(qtbot):
    from types import SimpleNamespace

    from PySide6.QtWidgets import QMainWindow

    from ppcm_gui.core.config import load_config
    from ppcm_gui.widgets.view3d_dock import View3DDock

    window = QMainWindow()
    qtbot.addWidget(window)
    dock = View3DDock(window, load_config(use_user_file=False), lambda c: None)
    window.show()
    snap = SimpleNamespace(
        configuration=START, commanded=START, tip_pose=MODEL.tip_pose(START), clearance=None,
        messages=(), safe_stop=None,
    )  # fmt: skip
    dock.show_snapshot(snap, "turbine")
    return window, dock  # the window owns the dock: keep it alive


def test_the_console_keeps_ticking_while_a_slow_planner_runs(qtbot):
    from PySide6.QtCore import QTimer

    _window, dock = _dock(qtbot)
    real = Planner(dock.view.engine, MODEL, margin_mm=0.5).plan(
        ViewTarget(2, 26, "aft", span=0.8), START
    )  # through the R2 gap to a NGV2 trailing edge: a real plan to hand back
    gates: list[GatedPlanner] = []

    def factory(*a, **k):
        gates.append(GatedPlanner(result=real))
        return gates[-1]

    dock.planner_factory = factory
    ticks = []
    timer = QTimer()
    timer.timeout.connect(lambda: ticks.append(1))
    timer.start(5)
    outcomes = []
    dock.planned.connect(outcomes.append)
    dock.plan_view()
    assert dock.status.text().startswith("planning...") and dock.plan is None
    qtbot.waitUntil(lambda: len(ticks) >= 20, timeout=60_000)  # the loop runs meanwhile
    assert gates[0].started.is_set() and not gates[0].release.is_set() and dock.plan is None
    dock.drive()
    assert dock.executor is None and "still planning" in dock.status.text()
    dock.plan_view()  # a new request supersedes the pending one
    qtbot.waitUntil(lambda: gates[0].stopped_by_cancel, timeout=60_000)
    gates[1].release.set()
    qtbot.waitUntil(lambda: dock.plan is not None, timeout=60_000)
    timer.stop()
    assert dock.plan is real and "waypoints" in dock.status.text()
    assert len(outcomes) == 1 and outcomes[0].request == 2  # the superseded one never arrives


def test_one_planner_serves_two_jobs_each_with_its_own_cancel_flag():
    planner = Planner(open_engine(), MODEL, margin_mm=1.0)
    # The kept job starts first, so a flag shared through the planner would end up the
    # cancelled one's (set last) and stop both.
    second = PlanningJob(planner, TARGET, START, budget_s=30.0, seed=3)
    first = PlanningJob(planner, TARGET, START, budget_s=30.0, seed=3)
    first.cancel()  # only the first is withdrawn (it may have finished already: then a plan)
    a, b = first.wait(WAIT_S), second.wait(WAIT_S)
    assert a is not None and (a.plan is not None or a.refusal.startswith("planning cancelled"))
    direct = planner.plan(TARGET, START, budget_s=30.0, seed=3)
    assert b is not None and b.plan is not None, b.refusal  # never cancelled by the first's flag
    for x, y in zip(b.plan.waypoints, direct.waypoints, strict=True):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-12)
