"""Table I and the push-pull sequencer, against a fake gripper/ballscrew plant (no threads)."""

from __future__ import annotations

import bisect
import contextlib
import dataclasses
import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, rule

from ppcm_gui.control.grippers import (
    ALL_CLOSED,
    ActuatorOutput,
    ActuatorState,
    BackboneActuator,
    InvalidGripperState,
    area_of,
    physical_tube_status,
    stroke_range,
    tube_status,
)
from ppcm_gui.core.config import Config, load_config
from ppcm_gui.core.snapshot import TubeStatus
from ppcm_gui.core.station import GripperState

C, M, F = TubeStatus.CONTROLLABLE, TubeStatus.MOVABLE, TubeStatus.FIXED
ROMAN = {1: "I", 2: "II", 3: "III"}
CFG = load_config(use_user_file=False)
DT = 0.002


def fast_config() -> Config:
    """Quick grippers and ballscrew so long random runs stay cheap."""
    return load_config(
        use_user_file=False,
        overrides={
            "drive": {
                "gripper_close_time_s": 0.02,
                "gripper_open_time_s": 0.02,
                "ballscrew_speed_max_mm_s": 40.0,
                "ballscrew_accel_max_mm_s2": 2000.0,
            }
        },
    )


# --- Table I -------------------------------------------------------------------------------
# Written out from the paper's table, independent of the module's encoding.
PAPER_TABLE = {
    (False, False, False, 1): (C, M, M),
    (True, False, False, 2): (F, C, M),
    (True, True, False, 3): (F, F, C),
    (True, True, True, 1): (F, F, F),
    (True, True, True, 2): (F, F, F),
    (True, True, True, 3): (F, F, F),
}


def test_walk_of_all_24_combinations():
    refused = 0
    for a, b, c, area in itertools.product((False, True), (False, True), (False, True), (1, 2, 3)):
        key = (a, b, c, area)
        if key in PAPER_TABLE:
            assert tube_status(a, b, c, area) == PAPER_TABLE[key]
        else:
            name = ", ".join(
                f"{n} {'closed' if s else 'open'}" for n, s in zip("abc", (a, b, c), strict=True)
            )
            with pytest.raises(InvalidGripperState, match=f"{name}, d in area {ROMAN[area]} is"):
                tube_status(a, b, c, area)
            refused += 1
    assert refused == 18


def test_outside_every_area_only_all_closed_is_valid():
    assert tube_status(True, True, True, 0) == (F, F, F)
    with pytest.raises(InvalidGripperState, match="d outside every area"):
        tube_status(True, False, False, 0)


@pytest.mark.parametrize("bad", [4, -1, True, 1.5, "II"])
def test_bad_area_named(bad):
    with pytest.raises(InvalidGripperState, match=rf"d_area = {bad!r}.*allowed"):
        tube_status(True, True, True, bad)


@given(st.tuples(*[st.sampled_from(list(GripperState))] * 4), st.integers(0, 3))
def test_physical_status_agrees_with_table_i(states, area):
    """The jaw-by-jaw model equals Table I wherever d is closed on a Table I state."""
    phys = physical_tube_status(states, area)
    closed = tuple(s == GripperState.CLOSED for s in states)
    if all(s in (GripperState.OPEN, GripperState.CLOSED) for s in states) and closed[3]:
        with contextlib.suppress(InvalidGripperState):
            assert phys == tube_status(*closed[:3], area)
    for i in range(3):  # a tube its own jaw holds is never reported as driven
        if closed[i]:
            assert phys[i] is F
        if phys[i] is C:
            assert closed[3] and area == i + 1


@given(st.floats(-50.0, 350.0, allow_nan=False))
def test_area_of_matches_bisection(x):
    bounds = list(CFG.drive.area_bounds_mm)
    expected = bisect.bisect_right(bounds, x) if bounds[0] <= x < bounds[-1] else 0
    if x == bounds[-1]:
        expected = 3
    assert area_of(x, CFG.drive) == expected


def test_area_of_rejects_nan():
    with pytest.raises(ValueError, match="ballscrew_mm = nan"):
        area_of(float("nan"), CFG.drive)


@pytest.mark.parametrize("area", [1, 2, 3])
def test_stroke_range_is_centred_in_its_area(area):
    lo, hi = stroke_range(area, CFG.drive)
    assert hi - lo == pytest.approx(CFG.drive.area_stroke_mm)
    a0, a1 = CFG.drive.area_bounds_mm[area - 1], CFG.drive.area_bounds_mm[area]
    assert lo - a0 == pytest.approx(a1 - hi) and lo > a0
    assert area_of(lo, CFG.drive) == area_of(hi, CFG.drive) == area


# --- fake plant ----------------------------------------------------------------------------
class Rig:
    """Grippers confirm after a delay; the ballscrew follows its command; lengths integrate.

    Records every physically wrong thing the actuator makes it do in ``violations``.
    """

    def __init__(self, config: Config, ballscrew_mm: float = 50.0, lengths=None) -> None:
        self.cfg = config
        self.act = BackboneActuator(config.drive, config.sections)
        self.t = 0.0
        self.target = [GripperState.CLOSED] * 4
        self.reported = [GripperState.CLOSED] * 4
        self.switched = [0.0] * 4
        self.stuck: set[int] = set()
        self.stalled = False
        self.pos = ballscrew_mm
        self.lengths = np.array(
            lengths if lengths is not None else [s.s_min_mm for s in config.sections], float
        )
        self.pressure = config.drive.supply_pressure_mpa
        self.violations: list[str] = []
        self.idle_drive_ticks = 0
        self.outputs: list[ActuatorOutput] = []
        self.states: list[ActuatorState] = [self.act.state]

    def tick(self) -> ActuatorOutput:
        out = self.act.step(self.t, tuple(self.reported), self.pos, self.lengths, self.pressure)
        self.check_command(out)
        self.apply(out)
        self.outputs.append(out)
        self.last_state = self.act.state  # the state that produced the last output
        if not self.states or self.states[-1] is not self.act.state:
            self.states.append(self.act.state)
        self.t += DT
        return out

    def check_command(self, out: ActuatorOutput) -> None:
        if self.act.state is ActuatorState.DRIVING and out.ballscrew_velocity_mm_s == 0.0:
            self.idle_drive_ticks += 1
            if self.idle_drive_ticks * DT > 0.2:  # liveness: DRIVING means moving
                self.violations.append(f"t={self.t:.3f} DRIVING but not moving")
        else:
            self.idle_drive_ticks = 0
        a, b, c, d = out.gripper_cmd
        if d:
            try:
                tube_status(a, b, c, area_of(self.pos, self.cfg.drive))
            except InvalidGripperState as exc:
                self.violations.append(f"t={self.t:.3f} emitted {exc}")
        moving = out.ballscrew_velocity_mm_s != 0
        if moving and out.gripper_cmd[:3] != (True, True, True) and out.moving_section is None:
            self.violations.append(f"t={self.t:.3f} ballscrew moves with a tube unheld")

    def apply(self, out: ActuatorOutput) -> None:
        drive = self.cfg.drive
        for i, want in enumerate(out.gripper_cmd):
            target = GripperState.CLOSED if want else GripperState.OPEN
            if target != self.target[i]:
                self.target[i], self.switched[i] = target, self.t
                self.reported[i] = GripperState.MOVING
            elif self.reported[i] == GripperState.MOVING and i not in self.stuck:
                delay = drive.gripper_close_time_s if want else drive.gripper_open_time_s
                if self.t - self.switched[i] >= delay:
                    self.reported[i] = target
        self.check_held()
        v = 0.0 if self.stalled else out.ballscrew_velocity_mm_s
        if abs(v) > drive.ballscrew_speed_max_mm_s + 1e-9:
            self.violations.append(f"t={self.t:.3f} ballscrew {v} above its maximum")
        dx = v * DT
        if dx == 0.0:
            return
        area = area_of(self.pos, drive)
        if self.reported[3] == GripperState.CLOSED:
            abc = tuple(s == GripperState.CLOSED for s in self.reported[:3])
            settled = all(s in (GripperState.OPEN, GripperState.CLOSED) for s in self.reported)
            try:
                status = tube_status(*abc, area) if settled else None
            except InvalidGripperState:
                status = None
            if status is None or C not in status:
                self.violations.append(f"t={self.t:.3f} d drags a held tube {self.reported}")
            elif area_of(self.pos + dx, drive) != area:
                self.violations.append(f"t={self.t:.3f} d crossed an area boundary closed")
            else:
                k = status.index(C)
                self.lengths[k] += dx
                if out.moving_section != k or not math.isclose(out.s_dot_mm_s, v):
                    self.violations.append(f"t={self.t:.3f} s_dot not reported for section {k}")
                sec = self.cfg.sections[k]
                if not sec.s_min_mm - 0.2 <= self.lengths[k] <= sec.s_max_mm + 0.2:
                    self.violations.append(f"t={self.t:.3f} section {k} at {self.lengths[k]}")
        self.pos += dx

    def check_held(self) -> None:
        """The outermost tube its own jaw does not hold must be held by d (else it slips).

        Tubes inside a driven tube ride along (Table I "Movable"); a jaw in transit holds nothing.
        """
        for i in range(3):
            if self.reported[i] != GripperState.CLOSED:
                held = self.reported[3] == GripperState.CLOSED and (
                    area_of(self.pos, self.cfg.drive) == i + 1
                )
                if not held and i not in self.stuck:  # a jammed jaw is the plant's fault
                    self.violations.append(f"t={self.t:.3f} tube {i + 1} held by nothing")
                return

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / DT)):
            self.tick()

    def run_until(self, state: ActuatorState, limit_s: float = 60.0) -> None:
        for _ in range(round(limit_s / DT)):
            self.tick()
            if self.act.state is state:
                return
        raise AssertionError(f"never reached {state}; went through {self.states}")

    def faults(self) -> list[str]:
        return [o.fault for o in self.outputs if o.fault]

    def notices(self) -> list[str]:
        return [o.notice for o in self.outputs if o.notice]


def hold(rig: Rig, section: int | None, speed: float, seconds: float) -> None:
    """Operator holds the input: the request repeated every tick (dead-man)."""
    for _ in range(round(seconds / DT)):
        rig.act.request(section, speed)
        rig.tick()


# --- sequence paths ------------------------------------------------------------------------
def test_idle_holds_all_closed():
    rig = Rig(CFG)
    rig.run(0.5)
    assert all(o.gripper_cmd == ALL_CLOSED and o.ballscrew_velocity_mm_s == 0 for o in rig.outputs)
    assert rig.act.state is ActuatorState.IDLE and rig.outputs[-1].sequence == ""
    assert rig.outputs[-1].tubes == (F, F, F)


def test_push_from_another_area_walks_the_full_sequence():
    rig = Rig(CFG, ballscrew_mm=50.0)  # d in area I; push the middle section (area II)
    rig.act.request(1, 4.0)
    rig.run_until(ActuatorState.DRIVING)
    assert rig.states == [
        ActuatorState.IDLE,
        ActuatorState.CLOSING_ALL,
        ActuatorState.OPENING_D,
        ActuatorState.MOVING_D,
        ActuatorState.CLOSING_D,
        ActuatorState.RELEASING,
        ActuatorState.DRIVING,
    ]
    texts = list(dict.fromkeys(o.sequence for o in rig.outputs))
    assert "moving d to area II" in texts and "releasing tube 2 (opening b, c)" in texts
    lo, _ = stroke_range(2, CFG.drive)  # pushing starts at the low end: most stroke ahead
    assert rig.pos == pytest.approx(lo, abs=0.3)
    rig.run(1.0)
    out = rig.outputs[-1]
    assert out.gripper_cmd == (True, False, False, True)
    assert out.ballscrew_velocity_mm_s == pytest.approx(4.0)
    assert out.moving_section == 1 and out.s_dot_mm_s == pytest.approx(4.0)
    assert out.tubes == (F, C, M) and out.sequence == "pushing the middle section"
    s_min = [s.s_min_mm for s in CFG.sections]
    assert rig.lengths[1] > s_min[1] + 3.0
    assert rig.lengths[0] == s_min[0] and rig.lengths[2] == s_min[2]
    assert rig.violations == [] and rig.faults() == []


def test_d_already_in_place_skips_the_move():
    _, hi = stroke_range(3, CFG.drive)
    rig = Rig(CFG, ballscrew_mm=hi - 1.0, lengths=[38.0, 44.0, 150.0])
    hold(rig, 2, -3.0, 1.0)  # pulling the distal section from near the high end of area III
    assert ActuatorState.MOVING_D not in rig.states
    assert rig.act.state is ActuatorState.DRIVING
    assert rig.outputs[-1].gripper_cmd == (True, True, False, True)
    assert rig.outputs[-1].s_dot_mm_s == pytest.approx(-3.0)
    assert rig.lengths[2] < 150.0 - 1.0


def test_speed_is_clamped_to_the_ballscrew_maximum():
    rig = Rig(CFG, ballscrew_mm=30.0)
    hold(rig, 0, 100.0, 2.5)
    assert rig.act.state is ActuatorState.DRIVING
    assert max(abs(o.ballscrew_velocity_mm_s) for o in rig.outputs) == pytest.approx(
        CFG.drive.ballscrew_speed_max_mm_s
    )
    assert rig.violations == []


def test_release_ramps_down_then_closes_all_and_idles():
    rig = Rig(CFG, ballscrew_mm=30.0)
    hold(rig, 0, 8.0, 1.5)
    assert rig.act.state is ActuatorState.DRIVING
    length_before = rig.lengths[0]
    rig.act.request(None, 0.0)
    rig.run_until(ActuatorState.IDLE, 2.0)
    assert ActuatorState.STOPPING in rig.states
    speeds = [abs(o.ballscrew_velocity_mm_s) for o in rig.outputs[-300:]]
    steps = np.abs(np.diff(speeds))
    assert steps.max() <= CFG.drive.ballscrew_accel_max_mm_s2 * DT + 1e-9  # no velocity jumps
    assert rig.lengths[0] > length_before  # the ramp-down still moved the section, reported
    assert rig.outputs[-1].gripper_cmd == ALL_CLOSED
    assert rig.reported == [GripperState.CLOSED] * 4
    assert rig.violations == []


def test_regrip_inchworm_until_s_max():
    sec = CFG.sections.proximal
    rig = Rig(CFG, ballscrew_mm=30.0)
    hold(rig, 0, 10.0, 40.0)
    assert rig.lengths[0] == pytest.approx(sec.s_max_mm, abs=0.15)  # within the end zone
    assert rig.act.state is ActuatorState.IDLE
    n_grips = sum(
        1 for a, b in itertools.pairwise(rig.outputs) if a.gripper_cmd[3] and not b.gripper_cmd[3]
    )
    _, hi = stroke_range(1, CFG.drive)  # d starts in place: the first stroke is what is left
    needed = math.ceil((sec.s_max_mm - sec.s_min_mm - (hi - 30.0)) / CFG.drive.area_stroke_mm)
    assert n_grips == needed == 2  # one move of d per further stroke, none wasted
    assert any("re-grip" in o.sequence for o in rig.outputs)
    assert rig.notices() == [f"proximal section reached s_max {sec.s_max_mm:g} mm"]
    assert rig.violations == [] and rig.faults() == []


def test_at_a_section_limit_the_request_is_refused_once():
    sec = CFG.sections.middle
    rig = Rig(CFG, lengths=[38.0, sec.s_max_mm, 78.0])
    hold(rig, 1, 5.0, 0.5)
    assert rig.states == [ActuatorState.IDLE]
    assert rig.notices() == [f"middle section at s_max {sec.s_max_mm:g} mm: push refused"]
    hold(rig, 1, -5.0, 0.1)  # the opposite direction is allowed
    assert ActuatorState.CLOSING_ALL in rig.states


def test_direction_reversal_while_driving_keeps_going():
    rig = Rig(CFG, ballscrew_mm=30.0)
    hold(rig, 0, 5.0, 3.0)
    before = rig.lengths[0]
    hold(rig, 0, -5.0, 0.5)
    assert rig.act.state is ActuatorState.DRIVING
    assert rig.outputs[-1].s_dot_mm_s == pytest.approx(-5.0)
    assert rig.lengths[0] < before
    assert rig.violations == []


# --- faults --------------------------------------------------------------------------------
def test_gripper_timeout_names_the_step_and_ends_all_closed():
    rig = Rig(CFG, ballscrew_mm=50.0)
    rig.stuck.add(3)  # d never confirms opening
    rig.act.request(1, 4.0)
    rig.run_until(ActuatorState.OPENING_D)
    t_open = rig.t
    rig.run_until(ActuatorState.FAULT, 5.0)
    assert rig.t - t_open == pytest.approx(rig.act.gripper_timeout_s, abs=3 * DT)
    assert rig.act.gripper_timeout_s == pytest.approx(3 * 0.15 + 0.5)
    rig.run(0.2)
    (fault,) = rig.faults()  # reported once
    assert "opening d" in fault and "d not OPEN (MOVING)" in fault
    assert rig.outputs[-1].gripper_cmd == ALL_CLOSED
    assert rig.outputs[-1].ballscrew_velocity_mm_s == 0.0


def test_ballscrew_stall_times_out_the_move():
    rig = Rig(CFG, ballscrew_mm=180.0)
    rig.stalled = True
    hold(rig, 2, 4.0, 15.0)  # 40 mm at 10 mm/s: the 3x timeout is ~13 s
    (fault,) = rig.faults()
    assert "moving d to area III" in fault and "target" in fault
    assert rig.act.state is ActuatorState.FAULT
    assert rig.outputs[-1].gripper_cmd == ALL_CLOSED


def test_gripper_fault_report_stops_at_once():
    rig = Rig(CFG, ballscrew_mm=30.0)
    hold(rig, 0, 5.0, 1.5)
    rig.reported[1] = GripperState.FAULT
    out = rig.tick()
    assert out.fault is not None and "gripper b reports FAULT" in out.fault
    assert out.gripper_cmd == ALL_CLOSED and out.ballscrew_velocity_mm_s == 0.0


def test_jaw_slipping_while_d_moves_faults():
    rig = Rig(CFG, ballscrew_mm=50.0)
    rig.act.request(2, 4.0)
    rig.run_until(ActuatorState.MOVING_D)
    rig.run(0.5)
    rig.reported[0] = GripperState.MOVING  # jaw a lets go while d travels open
    out = rig.tick()
    assert out.fault == ("gripper a reports MOVING while moving d to area III, commanded CLOSED")
    assert out.gripper_cmd == ALL_CLOSED and out.ballscrew_velocity_mm_s == 0.0


def test_pressure_loss_while_driving_stops_and_faults():
    rig = Rig(CFG, ballscrew_mm=30.0)
    hold(rig, 0, 5.0, 1.5)
    assert rig.act.state is ActuatorState.DRIVING
    rig.pressure = 0.3
    rig.act.request(0, 5.0)
    out = rig.tick()
    assert out.fault is not None and "0.3 MPa below min_hold_pressure_mpa 0.4" in out.fault
    assert out.gripper_cmd == ALL_CLOSED and out.ballscrew_velocity_mm_s == 0.0
    assert out.moving_section is None and out.s_dot_mm_s == 0.0


def test_low_pressure_refuses_to_start():
    rig = Rig(CFG)
    rig.pressure = 0.2
    hold(rig, 0, 5.0, 0.3)
    assert rig.states == [ActuatorState.IDLE]
    assert len(rig.notices()) == 1 and "supply pressure 0.2 MPa" in rig.notices()[0]


def test_abort_holds_until_release_then_rearms():
    rig = Rig(CFG, ballscrew_mm=30.0)
    hold(rig, 0, 5.0, 1.5)
    rig.act.abort("emergency stop")
    hold(rig, 0, 5.0, 0.5)  # input still held: must not restart
    assert rig.act.state is ActuatorState.FAULT
    assert rig.faults() == ["aborted: emergency stop"]
    assert all(o.gripper_cmd == ALL_CLOSED for o in rig.outputs[-250:])
    hold(rig, None, 0.0, 0.01)
    assert rig.act.state is ActuatorState.IDLE
    hold(rig, 0, 5.0, 1.5)
    assert rig.act.state is ActuatorState.DRIVING


# --- requests changing mid-sequence --------------------------------------------------------
def test_section_change_while_moving_d_retargets():
    rig = Rig(CFG, ballscrew_mm=20.0)
    rig.act.request(1, 4.0)
    rig.run_until(ActuatorState.MOVING_D)
    rig.run(0.5)
    hold(rig, 2, 4.0, 25.0)
    assert rig.act.state is ActuatorState.DRIVING
    assert rig.outputs[-1].gripper_cmd == (True, True, False, True)
    assert area_of(rig.pos, CFG.drive) == 3
    assert rig.violations == []


def test_section_change_while_driving_restarts_for_the_new_section():
    rig = Rig(CFG, ballscrew_mm=30.0)
    hold(rig, 0, 5.0, 1.5)
    hold(rig, 1, -5.0, 0.01)
    assert rig.act.state is ActuatorState.STOPPING  # ramps down first
    rig.lengths[1] = 100.0
    hold(rig, 1, -5.0, 25.0)
    assert rig.act.state is ActuatorState.DRIVING and rig.outputs[-1].moving_section == 1
    _, hi = stroke_range(2, CFG.drive)
    assert rig.violations == []
    assert any(o.sequence == "moving d to area II" for o in rig.outputs)
    assert rig.pos < hi  # pulling started from the high end


def test_release_during_releasing_closes_all():
    rig = Rig(CFG, ballscrew_mm=30.0)
    rig.act.request(0, 5.0)
    rig.run_until(ActuatorState.RELEASING)
    rig.act.request(None, 0.0)
    rig.run_until(ActuatorState.IDLE, 2.0)
    assert rig.outputs[-1].gripper_cmd == ALL_CLOSED and rig.violations == []


# --- manual gripper commands ---------------------------------------------------------------
def test_manual_table_i_state_is_held_while_idle():
    rig = Rig(CFG, ballscrew_mm=150.0)  # d in area II
    rig.act.set_manual((True, False, False, True), rig.pos)
    rig.run(0.5)
    assert rig.outputs[-1].gripper_cmd == (True, False, False, True)
    assert rig.outputs[-1].tubes == (F, C, M) and rig.outputs[-1].sequence == "manual grippers"
    hold(rig, 1, 3.0, 2.0)  # a request first closes all, then runs its own sequence
    assert rig.states[:3] == [
        ActuatorState.IDLE,
        ActuatorState.CLOSING_ALL,
        ActuatorState.RELEASING,
    ]
    assert rig.violations == []


def test_manual_closes_before_it_opens():
    rig = Rig(CFG, ballscrew_mm=150.0)
    rig.act.set_manual((True, True, True, False), rig.pos)
    rig.run(0.5)
    assert rig.reported[3] == GripperState.OPEN
    rig.act.set_manual((True, False, False, True), rig.pos)  # d must close before b, c open
    rig.run(0.5)
    cmds = list(dict.fromkeys(o.gripper_cmd for o in rig.outputs[250:]))
    assert cmds == [ALL_CLOSED, (True, False, False, True)]
    first_open = next(i for i, o in enumerate(rig.outputs) if o.gripper_cmd == cmds[1])
    assert first_open * DT >= 0.5 + CFG.drive.gripper_close_time_s
    assert rig.violations == []


@pytest.mark.parametrize(
    ("closed", "pos", "match"),
    [
        ((False, False, False, True), 150.0, "a open, b open, c open, d in area II is not"),
        ((True, False, True, False), 150.0, "d may only open while a, b, c are closed"),
        ((True, True, True), 150.0, "expected 4 states"),
    ],
)
def test_manual_refuses_what_table_i_does_not_list(closed, pos, match):
    act = BackboneActuator(CFG.drive, CFG.sections)
    with pytest.raises(InvalidGripperState, match=match):
        act.set_manual(closed, pos)


def test_manual_refused_during_a_sequence_and_reset_by_faults():
    rig = Rig(CFG, ballscrew_mm=30.0)
    hold(rig, 0, 5.0, 1.5)
    with pytest.raises(InvalidGripperState, match="refused while pushing the proximal section"):
        rig.act.set_manual(ALL_CLOSED, rig.pos)
    hold(rig, None, 0.0, 1.0)
    rig.act.set_manual((True, True, True, False), rig.pos)  # d open to move it by hand
    rig.run(0.5)
    assert rig.outputs[-1].gripper_cmd == (True, True, True, False)
    rig.pressure = 0.1
    out = rig.tick()
    assert out.fault is not None and "while holding manual grippers" in out.fault
    assert out.gripper_cmd == ALL_CLOSED


# --- bad input -----------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("section", "speed", "match"),
    [(3, 1.0, "section = 3"), (True, 1.0, "section = True"), (0, math.nan, "s_dot_mm_s = nan")],
)
def test_bad_requests_are_named(section, speed, match):
    act = BackboneActuator(CFG.drive, CFG.sections)
    with pytest.raises(ValueError, match=match):
        act.request(section, speed)


def test_numpy_section_index_is_accepted():
    rig = Rig(CFG, ballscrew_mm=30.0)
    hold(rig, np.int64(0), 5.0, 1.5)
    assert rig.act.state is ActuatorState.DRIVING and rig.outputs[-1].moving_section == 0


def test_step_rejects_wrong_gripper_count():
    act = BackboneActuator(CFG.drive, CFG.sections)
    with pytest.raises(ValueError, match="expected 4 states"):
        act.step(0.0, (GripperState.CLOSED,) * 3, 50.0, np.zeros(3), 0.6)


def test_output_is_immutable():
    out = Rig(CFG).tick()
    with pytest.raises(dataclasses.FrozenInstanceError):
        out.ballscrew_velocity_mm_s = 1.0  # type: ignore[misc]


# --- random request sequences --------------------------------------------------------------
FAST = fast_config()


class RandomOperator(RuleBasedStateMachine):
    """Random requests, releases, pressure dips, stuck jaws and aborts against the plant.

    The invariant: nothing physically wrong ever happens (Table I while d is closed, no tube
    dragged against a closed jaw, d never crosses an area closed, lengths within range).
    """

    @initialize(
        pos=st.floats(0.0, 300.0),
        fraction=st.tuples(*[st.floats(0.0, 1.0)] * 3),
    )
    def start(self, pos, fraction):
        lengths = [
            s.s_min_mm + f * (s.s_max_mm - s.s_min_mm)
            for s, f in zip(FAST.sections, fraction, strict=True)
        ]
        self.rig = Rig(FAST, ballscrew_mm=pos, lengths=lengths)
        self.request: tuple[int | None, float] = (None, 0.0)

    @rule(
        section=st.sampled_from([0, 1, 2, None]),
        speed=st.sampled_from([-40.0, -7.5, 3.0, 60.0]),
        seconds=st.sampled_from([0.004, 0.03, 0.2, 1.0, 3.0, 6.0]),
    )
    def operator(self, section, speed, seconds):
        self.request = (section, speed)
        hold(self.rig, *self.request, seconds)

    @rule(what=st.sampled_from(["pressure", "stuck", "abort", "none", "none", "none"]))
    def disturb(self, what):
        if what == "pressure":
            self.rig.pressure = 0.1
            hold(self.rig, *self.request, 0.01)
            self.rig.pressure = FAST.drive.supply_pressure_mpa
        elif what == "stuck":
            self.rig.stuck.add(len(self.rig.outputs) % 4)
            hold(self.rig, *self.request, 0.5)
            self.rig.stuck.clear()
        elif what == "abort":
            self.rig.act.abort("test")
        hold(self.rig, *self.request, 0.02)

    @rule(closed=st.tuples(*[st.booleans()] * 4))
    def manual(self, closed):
        with contextlib.suppress(InvalidGripperState):
            self.rig.act.set_manual(closed, self.rig.pos)
        hold(self.rig, *self.request, 0.3)

    @invariant()
    def nothing_physically_wrong(self):
        assert self.rig.violations == []

    @invariant()
    def idle_and_fault_hold_still(self):
        if self.rig.outputs and self.rig.last_state in (ActuatorState.IDLE, ActuatorState.FAULT):
            out = self.rig.outputs[-1]
            assert out.gripper_cmd == ALL_CLOSED or (
                self.rig.last_state is ActuatorState.IDLE and "manual" in out.sequence
            )
            assert out.ballscrew_velocity_mm_s == 0.0


TestRandomOperator = RandomOperator.TestCase
TestRandomOperator.settings = settings(max_examples=25, stateful_step_count=20, deadline=None)


def test_jaws_close_only_after_the_ballscrew_has_really_stopped():
    """The motor lags the ramped command; closing on a still-moving tube violates Table I."""
    from ppcm_gui.control.grippers import ALL_CLOSED, ActuatorState, BackboneActuator
    from ppcm_gui.core.config import load_config
    from ppcm_gui.core.station import GripperState as G

    cfg = load_config(use_user_file=False)
    act = BackboneActuator(cfg.drive, cfg.sections)
    lengths = np.array([80.0, 100.0, 120.0])
    closed, drive = (G.CLOSED,) * 4, (G.OPEN, G.OPEN, G.OPEN, G.CLOSED)
    t = 0.0
    for _ in range(10):
        act.request(0, 3.0)
        act.step(t, closed, 30.0, lengths, 0.6)
        t += 0.002
    act.request(0, 3.0)
    act.step(t, drive, 30.0, lengths, 0.6)
    assert act.state is ActuatorState.DRIVING
    act.request(None, 0.0)
    pos = 30.0
    for _ in range(200):  # the command ramps to 0 quickly; the "motor" keeps creeping
        t += 0.002
        pos += 0.01
        out = act.step(t, drive, pos, lengths, 0.6)
        assert out.gripper_cmd != ALL_CLOSED or act.state is not ActuatorState.CLOSING_ALL
        if out.ballscrew_velocity_mm_s == 0.0:
            break
    for _ in range(20):  # still moving after the command reached zero: jaws stay as they are
        t += 0.002
        pos += 0.01
        out = act.step(t, drive, pos, lengths, 0.6)
        assert out.gripper_cmd == (False, False, False, True)
    for _ in range(3):  # stopped: now they close
        t += 0.002
        out = act.step(t, drive, pos, lengths, 0.6)
    assert out.gripper_cmd == ALL_CLOSED
