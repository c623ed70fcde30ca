"""The plan executor on scripted snapshots: waypoint by waypoint, pause/resume, take-over,
retract along the same waypoints, refusals and safe stops end it. (On the simulator:
tests/test_planner_sim.py.)"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from ppcm_gui.core import commands as cmd
from ppcm_gui.planning.executor import PlanExecutor, State, reached


def _plan(n=4):
    ws = []
    for k in range(n):
        c = np.array([[0.0, 0.0, 38.0 + 5 * k], [0.001 * k, 0.3, 44.0], [0.0, 0.0, 78.0]])
        ws.append(c)
    return SimpleNamespace(waypoints=ws)


def _snap(commanded, *, messages=(), safe_stop=None):
    return SimpleNamespace(commanded=np.asarray(commanded), messages=messages, safe_stop=safe_stop)


def _goal(commands):
    (c,) = commands
    assert isinstance(c, cmd.GoToConfiguration)
    return np.array(c.configuration)


def test_waypoints_go_out_one_at_a_time_as_each_is_reached():
    plan = _plan()
    ex = PlanExecutor(plan)
    ex.start()
    sent = _goal(ex.update(_snap(plan.waypoints[0])))
    assert np.allclose(sent, plan.waypoints[1])
    assert ex.update(_snap(plan.waypoints[0])) == []  # not re-sent while on the way
    for k in (2, 3):
        assert np.allclose(_goal(ex.update(_snap(plan.waypoints[k - 1]))), plan.waypoints[k])
    assert ex.update(_snap(plan.waypoints[3])) == [] and ex.state is State.DONE


def test_pause_stops_and_resume_resends_the_current_waypoint():
    plan = _plan()
    ex = PlanExecutor(plan)
    ex.start()
    ex.update(_snap(plan.waypoints[0]))
    assert isinstance(ex.pause()[0], cmd.StopMotion) and ex.state is State.PAUSED
    assert ex.update(_snap(plan.waypoints[0])) == []
    ex.resume()
    assert np.allclose(_goal(ex.update(_snap(plan.waypoints[0]))), plan.waypoints[1])


def test_retract_drives_the_same_waypoints_back_to_the_start():
    plan = _plan()
    ex = PlanExecutor(plan)
    ex.start()
    ex.update(_snap(plan.waypoints[0]))
    ex.update(_snap(plan.waypoints[1]))
    ex.update(_snap(plan.waypoints[2]))  # at 2, heading for 3
    ex.retract()
    out = []
    here = plan.waypoints[2]
    for _ in range(5):
        c = ex.update(_snap(here))
        if c:
            here = _goal(c)
            out.append(here)
    assert [round((w[0, 2] - 38) / 5) for w in out] == [1, 0]
    assert ex.update(_snap(plan.waypoints[0])) == [] and ex.state is State.RETRACTED


def test_take_over_hands_the_robot_to_the_operator():
    plan = _plan()
    ex = PlanExecutor(plan)
    ex.start()
    ex.update(_snap(plan.waypoints[0]))
    assert isinstance(ex.take_over()[0], cmd.StopMotion) and ex.state is State.MANUAL
    assert ex.update(_snap(plan.waypoints[0])) == []
    with pytest.raises(ValueError, match="operator has the robot"):
        ex.retract()


def test_a_refused_goto_or_a_safe_stop_ends_the_run():
    plan = _plan()
    ex = PlanExecutor(plan)
    ex.start()
    ex.update(_snap(plan.waypoints[0], messages=("GoToConfiguration refused: not calibrated",)))
    assert ex.state is State.FAILED and "not calibrated" in ex.failure
    ex2 = PlanExecutor(plan)
    ex2.start()
    stop = SimpleNamespace(cause=SimpleNamespace(value="tendon break"), detail="tendon 3")
    ex2.update(_snap(plan.waypoints[0], safe_stop=stop))
    assert ex2.state is State.FAILED and "tendon break" in ex2.failure


def test_reached_uses_the_curvature_vector_so_a_straight_section_ignores_phi():
    a = np.array([[0.0, 0.0, 38.0], [0.0, 2.0, 44.0], [0.01, 0.5, 78.0]])
    b = a.copy()
    b[1, 1] = -1.0  # straight: phi is meaningless
    assert reached(a, b)
    b[2, 0] += 5e-4
    assert not reached(a, b)
    b = a.copy()
    b[0, 2] += 0.5
    assert not reached(a, b)
