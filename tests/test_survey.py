"""The automatic survey on the simulator: every blade once with the right number, resume after
an interruption, crash-safe captures; the counting service on its thread."""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, replace

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.inspection import InspectionError, Session, SessionInfo, SessionStore
from ppcm_gui.survey.counter import BladeCounter, TrackingRegion
from ppcm_gui.survey.service import CountingService
from ppcm_gui.survey.simulated import VIEWS, SimulatedSurveyRig, run_survey
from ppcm_gui.survey.still import probe_still
from ppcm_gui.survey.survey import (
    LEAD_IN_BLADES,
    BladeSurvey,
    SurveyPlan,
    resume_start,
    sharpness,
    surveyed,
)
from tests.fakes import kill_when_ready
from tests.test_inspection import make_snapshot

RPM = 4.0  # simulated time: faster than an inspector would turn, same counting


def _session(tmp_path) -> Session:
    return SessionStore(tmp_path).create(SessionInfo("ESN-1", "HPT", operator="T"))


def _rig() -> SimulatedSurveyRig:
    return SimulatedSurveyRig(VIEWS["turbine R2"], width=320, noise_sigma=3.0)


def test_survey_captures_every_blade_once_with_the_right_number(tmp_path):
    rig, session = _rig(), _session(tmp_path)
    plan = SurveyPlan(rig.stage.name, rig.blade_count, "LE")
    survey = BladeSurvey(session, plan)
    run = run_survey(rig, survey, RPM)
    assert survey.done and run.missing == ()
    assert sorted(run.captures) == list(range(rig.blade_count))
    assert set(run.captures.values()) == {1}
    assert run.wrong_numbers == []
    assert run.time_ratio < 1.2  # simulated time: one revolution plus the lock
    names = sorted(r.image for r in session.captures)
    assert names[0] == "ESN-1_HPT_stgR2_B000_LE_0001.png" and len(set(names)) == rig.blade_count
    side = json.loads((session.folder / session.captures[5].sidecar).read_text())
    assert side["inspection"]["blade"] == session.captures[5].blade
    assert abs(side["survey"]["phase"]) <= plan.phase_window
    again = Session.load(session.folder)  # what is on disk says the same
    assert sorted(surveyed(again, "R2", "LE")) == list(range(rig.blade_count))
    assert BladeSurvey(again, plan).done


def test_interrupted_survey_resumes_where_it_stopped(tmp_path):
    rig, session = _rig(), _session(tmp_path)
    plan = SurveyPlan(rig.stage.name, rig.blade_count, "TE")
    first = run_survey(rig, BladeSurvey(session, plan), RPM, stop_after_frames=200)
    assert 5 < len(first.captures) < rig.blade_count and first.wrong_numbers == []
    reopened = SessionStore(tmp_path).reopen_last()  # the console restarts
    resumed = BladeSurvey(reopened, plan)
    assert len(resumed.missing()) == rig.blade_count - len(first.captures)
    second = run_survey(rig, resumed, RPM, zero_position_deg=0.0)
    assert resumed.done and second.wrong_numbers == []
    assert set(first.captures).isdisjoint(second.captures)  # nothing taken twice
    assert sorted([*first.captures, *second.captures]) == list(range(rig.blade_count))
    assert second.duration_s < 0.9 * second.revolution_s  # only the missing part is turned


@settings(max_examples=80, deadline=None)
@given(
    st.integers(3, 120),
    st.floats(-720.0, 720.0),
    st.floats(-360.0, 360.0),
    st.data(),
)
def test_resume_start_lands_lead_in_before_the_next_missing_blade(n, pos, p0, data):
    missing = tuple(sorted(data.draw(st.sets(st.integers(0, n - 1), min_size=1))))
    k, turn = resume_start(pos, p0, n, missing)
    pitch = 360.0 / n
    assert math.isclose(pos + turn, p0 + k * pitch, abs_tol=1e-6)  # framed like the zero blade
    assert (k + LEAD_IN_BLADES) % n in missing
    # Brute force: walking forward from the current blade, no missing blade comes earlier.
    q = math.ceil((pos - p0) / pitch - 1e-9)
    first = next(b for b in range(q, q + n) if b % n in missing)
    assert k + LEAD_IN_BLADES == first
    with pytest.raises(InspectionError, match="complete"):
        resume_start(pos, p0, n, ())


_CHILD = """
import os, sys, time
import numpy as np
from ppcm_gui.inspection import Session
from ppcm_gui.survey.capture import survey_capture
session = Session.load(sys.argv[1])
real, calls = os.fsync, [0]
def fsync(fd):
    calls[0] += 1
    if calls[0] == 5:  # PNG, dir, sidecar, dir published; now session.json
        print("ready", flush=True)
        time.sleep(60)
    real(fd)
os.fsync = fsync
survey_capture(session, np.full((48, 64, 3), 99, np.uint8), None, stage="R2", blade=7,
               location="LE", survey={"blade_count": 46})
"""


def test_a_kill_before_the_index_loses_no_survey_capture(tmp_path):
    session = _session(tmp_path)
    kill_when_ready(_CHILD, str(session.folder))
    again = SessionStore(tmp_path).reopen_last()
    assert again.recovered == 1 and again.captures[0].blade == 7
    survey = BladeSurvey(again, SurveyPlan("R2", 46, "LE"))
    assert 7 not in survey.missing() and len(survey.missing()) == 45


def test_plan_validation_and_sharpness_prefers_the_focused_frame():
    with pytest.raises(InspectionError, match="location"):
        SurveyPlan("R1", 26, "nose")
    with pytest.raises(InspectionError, match="blade_count"):
        SurveyPlan("R1", 0)
    rng = np.random.default_rng(1)
    sharp = (rng.random((180, 320, 3)) * 200).astype(np.uint8)
    assert sharpness(sharp) > sharpness(cv2.GaussianBlur(sharp, (0, 0), 3.0))


# ----------------------------------------------------------------- the service


@dataclass
class _Frame:
    image: np.ndarray
    seq: int


class _Feed:
    """A camera stand-in: a moving stripe pattern, one new frame per ``tick``."""

    def __init__(self, pitch: float = 80.0) -> None:
        self.pitch, self.seq, self.shift, self.speed = pitch, 0, 0.0, 0.1
        self.frame: _Frame | None = None
        self.tick()

    def tick(self) -> None:
        x = np.arange(320, dtype=np.float64)
        row = 50 + 120 * (((x - self.shift) / self.pitch) % 1.0) ** 1.5
        img = np.repeat(np.repeat(row[None, :, None], 180, axis=0), 3, axis=2).astype(np.uint8)
        self.seq += 1
        self.frame = _Frame(img, self.seq)
        self.shift += self.speed * self.pitch

    def latest(self) -> _Frame | None:
        return self.frame


class _Tool:
    """Reports a position the test sets; records stops (any thread)."""

    def __init__(self) -> None:
        from ppcm_gui.devices.turning_tool import Direction, ToolState

        self._state = ToolState(True, True, 1.0, Direction.FORWARD, 0.0)
        self.stops = 0

    def state(self):
        return self._state

    def stop(self):
        self.stops += 1

    def at(self, blades: float, n: int) -> None:
        self._state = replace(self._state, position_deg=blades * 360.0 / n)


def _wait(cond, timeout=20.0):
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError("condition not reached")
        time.sleep(0.005)


def test_counting_service_counts_off_thread_and_cross_checks_the_tool():
    feed, tool = _Feed(), _Tool()
    svc = CountingService(
        feed.latest,
        tool=tool,
        counter=BladeCounter(TrackingRegion(0.5, 0.5, 0.8, 0.2), blade_count=30),
        require_still=False,
    )
    svc.start()
    try:
        svc.set_zero()
        for _ in range(40):  # 4 blades, one frame at a time once the service has seen it
            seq = feed.seq
            _wait(lambda s=seq: svc.view().count is not None and svc.view().count.frame == s)
            feed.tick()
            tool.at((feed.shift - feed.speed * feed.pitch) / feed.pitch, 30)
        _wait(lambda: svc.view().count.frame == feed.seq)
        v = svc.view()
        assert v.count.locked and v.count.passes == round(v.tool_turns)
        assert not v.disagrees and v.frame_ms > 0
        tool.at(v.tool_turns + 2.0, 30)  # the tool says two more blades than the video
        feed.tick()
        _wait(lambda: svc.view().disagrees)
        assert svc.view().disagreement == pytest.approx(-2.0, abs=0.45)
        svc.stop_tool()
        assert tool.stops == 1
    finally:
        svc.stop()


def test_probe_still_comes_from_the_commands():
    snap = make_snapshot()
    assert probe_still(snap) == (True, "")
    moving = replace(snap, velocity_cmd=np.eye(3) * 0.01)
    assert probe_still(moving) == (False, "section velocity commanded")
    assert probe_still(replace(snap, tendon_velocity_mm_s=np.full(9, 0.1)))[1] == "tendons moving"
    g = replace(snap.grippers, sequence="advance")
    assert probe_still(replace(snap, grippers=g)) == (False, "gripper sequence advance")
    assert probe_still(None) == (False, "no robot state")
