"""ControlWorker: commands, dead-man, safe stops, snapshots, threads; fake station and simulator."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from fakes import FakeStation, default_config, kinematic_config, straight

from ppcm_gui.control.worker import ControlWorker
from ppcm_gui.core import commands as cmd
from ppcm_gui.core.config import load_config
from ppcm_gui.core.snapshot import CalibrationState, SafeStopCause
from ppcm_gui.core.station import GripperState, StationFault, StationState


class Rig:
    """Worker + kinematic fake on a manual clock: one ``tick`` = one control period."""

    def __init__(self, *, calibrated: bool = True, drive: dict | None = None, **control) -> None:
        self.t = 100.0
        control.setdefault("compliance_feedforward_gain", 0.0)
        self.cfg = kinematic_config(**control)
        if drive:
            self.cfg = load_config(
                use_user_file=False, overrides={"control": control, "drive": drive}
            )
        self.station = FakeStation(self.cfg, auto=False, clock=lambda: self.t)
        self.worker = ControlWorker(
            self.cfg,
            self.station,
            backend="fake",
            calibrated=calibrated,
            model=self.station.model,
        )
        self.period = 1.0 / self.cfg.control.rate_hz
        self.snaps: list = []

    def tick(self, n: int = 1) -> None:
        for _ in range(n):
            self.worker.tick(self.t)
            self.station.advance(self.period)
            self.t += self.period
        self.snaps += self.worker.drain_snapshots()

    def run(self, seconds: float) -> None:
        self.tick(round(seconds / self.period))

    def messages(self) -> list[str]:
        self.snaps += self.worker.drain_snapshots()
        return [m for s in self.snaps for m in s.messages]


def bend(rig: Rig, section: int = 0, rate: float = 0.004) -> None:
    rig.worker.send(cmd.SetSectionVelocity(section, kappa_dot=rate))


def test_motion_is_refused_until_calibrated():
    rig = Rig(calibrated=False)
    bend(rig)
    rig.run(0.2)
    assert any("refused: not calibrated" in m for m in rig.messages())
    assert np.all(rig.station.positions == 0.0)
    assert rig.snaps[-1].calibration.state is CalibrationState.UNCALIBRATED


def test_a_calibrated_start_bends_on_command():
    rig = Rig()
    for _ in range(5):
        bend(rig)
        rig.run(0.1)
    true = rig.station.true_configuration()
    assert true[0, 0] == pytest.approx(0.002, rel=0.1)
    assert rig.snaps[-1].calibration.state is CalibrationState.CALIBRATED


def test_dead_man_stops_motion_without_refresh():
    rig = Rig()
    bend(rig)
    rig.run(0.2)
    moving = rig.worker.controller.commanded[0, 0]
    assert moving > 0
    rig.run(cmd.VELOCITY_TIMEOUT_S)  # no refresh
    held = rig.worker.controller.commanded[0, 0]
    rig.run(0.2)
    assert rig.worker.controller.commanded[0, 0] == held
    assert held == pytest.approx(0.004 * cmd.VELOCITY_TIMEOUT_S, abs=0.004 * 2 * rig.period)
    assert any("not refreshed" in m for m in rig.messages())


def test_refreshed_velocity_keeps_moving():
    rig = Rig()
    for _ in range(8):
        bend(rig)
        rig.run(0.1)
    assert rig.worker.controller.commanded[0, 0] == pytest.approx(0.0032, rel=0.02)


def _latch_ticks(rig: Rig, limit: int = 2) -> int:
    """Ticks until a safe stop latches (cause already visible), at most ``limit``."""
    for i in range(1, limit + 1):
        rig.tick()
        if rig.worker.safe_stop is not None:
            return i
    raise AssertionError(f"no safe stop within {limit} control periods")


def _assert_held(rig: Rig) -> None:
    assert np.all(rig.station.velocity == 0.0)
    assert rig.station.grippers_cmd == (True, True, True, True)
    assert rig.station.ballscrew_velocity == 0.0


CAUSES = {
    "emergency": (
        SafeStopCause.EMERGENCY_STOP,
        "button",
        lambda r: r.worker.send(cmd.EmergencyStop("button")),
    ),
    "tension": (
        SafeStopCause.TENSION_CEILING,
        "tendon 5 at 70.0 N",
        lambda r: r.station.tensions.__setitem__(4, 70.0),
    ),
    "link": (
        SafeStopCause.LINK_LOST,
        "heartbeat",
        lambda r: setattr(r.station, "connected", False),
    ),
    "station": (
        SafeStopCause.STATION_FAULT,
        "MOTOR_STALL",
        lambda r: setattr(r.station, "faults", StationFault.MOTOR_STALL),
    ),
}


@pytest.mark.parametrize("name", sorted(CAUSES))
def test_safe_stop_latches_within_two_periods_and_says_why(name):
    cause, detail, provoke = CAUSES[name]
    rig = Rig()
    bend(rig)
    rig.run(0.1)
    provoke(rig)
    _latch_ticks(rig)
    stop = rig.worker.safe_stop
    assert stop.cause is cause and detail in stop.detail
    _assert_held(rig)
    assert rig.station.estops == 1  # a station fault too: the console answers with its stop
    rig.run(0.05)
    assert rig.snaps[-1].safe_stop == stop
    assert any("SAFE STOP" in m for m in rig.messages())


def test_tendon_break_is_detected_after_the_detection_time():
    rig = Rig()
    rig.run(0.1)
    rig.station.tensions[2] = 0.0
    visible = round(rig.cfg.control.break_detect_time_s / rig.period)
    rig.tick(visible - 2)
    assert rig.worker.safe_stop is None
    _latch_ticks(rig, limit=4)  # visible after the detection time, then within 2 periods
    assert rig.worker.safe_stop.cause is SafeStopCause.TENDON_BREAK
    assert "tendon 3" in rig.worker.safe_stop.detail


def test_break_time_is_counted_in_station_samples_not_in_late_ticks():
    """A late or starved loop that keeps seeing the same slack sample has seen one sample."""
    rig = Rig()
    rig.run(0.1)
    rig.station.tensions[2] = 0.0
    rig.station.sample_frozen = True  # no new samples arrive while the ticks go on
    rig.run(3 * rig.cfg.control.break_detect_time_s)
    assert rig.worker.safe_stop is None
    rig.station.sample_frozen = False  # the samples confirm it for the detection time
    rig.run(rig.cfg.control.break_detect_time_s + 3 * rig.period)
    assert rig.worker.safe_stop.cause is SafeStopCause.TENDON_BREAK
    assert "of station samples" in rig.worker.safe_stop.detail


def test_stale_feedback_pauses_motion_without_a_latch_and_fresh_feedback_resumes():
    rig = Rig()
    bend(rig, section=1)
    rig.run(0.1)
    assert np.any(rig.station.velocity != 0.0)
    k0 = rig.worker.controller.commanded[1, 0]
    rig.station.feedback_age_s = 0.03  # beyond 5 periods, within the link timeout
    bend(rig, section=1)
    rig.run(0.05)
    assert rig.worker.safe_stop is None
    assert np.all(rig.station.velocity == 0.0)  # paused: tension held, nothing winds
    assert rig.worker.controller.commanded[1, 0] == k0  # the goal does not run away meanwhile
    assert any("motion paused" in m for m in rig.messages())
    rig.station.feedback_age_s = 0.0
    bend(rig, section=1)
    rig.run(0.05)
    assert np.any(rig.station.velocity != 0.0) and rig.worker.controller.commanded[1, 0] > k0
    assert any("motion resumed" in m for m in rig.messages())
    rig.station.feedback_age_s = 2 * rig.cfg.control.link_timeout_s
    rig.run(0.02)
    assert rig.worker.safe_stop.cause is SafeStopCause.LINK_LOST


def test_slack_with_compensation_off_is_not_a_break():
    rig = Rig()
    rig.worker.send(cmd.SetCompensation(False))
    rig.run(0.1)
    rig.station.tensions[2] = 0.0
    rig.run(0.5)
    assert rig.worker.safe_stop is None


def test_limit_fault():
    rig = Rig()
    c = straight(rig.cfg)
    c[1, 0] = rig.cfg.sections.middle.kappa_max_per_mm * 1.3
    rig.run(0.05)
    rig.station.set_configuration(c)
    _latch_ticks(rig)
    assert rig.worker.safe_stop.cause is SafeStopCause.LIMIT_FAULT
    assert "middle" in rig.worker.safe_stop.detail


def test_an_exception_in_the_tick_is_reported_and_the_loop_survives(monkeypatch):
    rig = Rig()
    rig.run(0.05)

    def boom(*a, **k):
        raise RuntimeError("boom in the controller")

    monkeypatch.setattr(rig.worker.controller, "step", boom)
    _latch_ticks(rig)
    stop = rig.worker.safe_stop
    assert stop.cause is SafeStopCause.EXCEPTION and "boom in the controller" in stop.detail
    rig.run(0.1)  # keeps ticking, holding the robot
    _assert_held(rig)
    assert rig.snaps[-1].safe_stop == stop


def test_gripper_sequence_fault_is_a_safe_stop():
    rig = Rig()
    rig.station.gripper_override = (GripperState.CLOSED,) * 4  # d never opens
    for _ in range(15):
        rig.worker.send(cmd.SetSectionVelocity(1, s_dot=5.0))
        rig.run(0.1)
        if rig.worker.safe_stop is not None:
            break
    assert rig.worker.safe_stop.cause is SafeStopCause.GRIPPER_FAULT
    assert "d" in rig.worker.safe_stop.detail


def test_acknowledge_clears_only_when_the_cause_is_gone():
    rig = Rig()
    rig.station.tensions[0] = 70.0
    rig.tick()
    assert rig.worker.safe_stop.cause is SafeStopCause.TENSION_CEILING
    rig.worker.send(cmd.AcknowledgeSafeStop())
    rig.run(1.2)
    assert rig.worker.safe_stop is not None
    assert any("cause still present" in m for m in rig.messages())
    rig.station.tensions[0] = 5.0
    rig.worker.send(cmd.AcknowledgeSafeStop())
    rig.run(0.05)
    assert rig.worker.safe_stop is None
    assert rig.station.clears >= 2
    bend(rig)
    rig.run(0.1)
    assert rig.worker.controller.commanded[0, 0] > 0  # motion accepted again


def test_motion_refused_while_latched():
    rig = Rig()
    rig.worker.send(cmd.EmergencyStop())
    rig.tick()
    bend(rig)
    rig.run(0.1)
    assert any("safe stop latched" in m for m in rig.messages())
    assert np.all(rig.station.velocity == 0)


def test_update_params_command():
    rig = Rig()
    rig.worker.send(cmd.UpdateControlParams({"kp_mm_s_per_n": 0.9}))
    rig.worker.send(cmd.UpdateControlParams({"ki_mm_s_per_n_s": -3.0}))
    rig.run(0.05)
    assert rig.worker.config.control.kp_mm_s_per_n == 0.9
    assert rig.worker.config.control.ki_mm_s_per_n_s == rig.cfg.control.ki_mm_s_per_n_s
    assert any("ki_mm_s_per_n_s = -3.0" in m and "allowed" in m for m in rig.messages())


def test_set_grippers_validates_table_one():
    rig = Rig()
    rig.worker.send(cmd.SetGrippers((False, True, False, True)))
    rig.run(0.05)
    assert any("not a Table I state" in m for m in rig.messages())
    assert rig.station.grippers_cmd == (True, True, True, True)


def test_manual_grippers_close_before_they_open():
    """d open -> tube 2 controllable must close d before b opens (never a tube held by nothing)."""
    rig = Rig()
    rig.station.ballscrew = 150.0  # area II
    seen = []
    original = rig.station.command_drive

    def record(closed, ballscrew):
        seen.append(tuple(closed))
        original(closed, ballscrew)

    rig.station.command_drive = record
    rig.worker.send(cmd.SetGrippers((True, True, True, False)))
    rig.run(0.1)
    assert rig.station.grippers_cmd == (True, True, True, False)
    rig.worker.send(cmd.SetGrippers((True, False, False, True)))
    rig.run(0.2)
    assert rig.station.grippers_cmd == (True, False, False, True)
    for a, b, c, d in seen:
        assert d or (a and b and c), f"tube held by nothing: {(a, b, c, d)}"
    # The next motion starts from all closed again.
    bend(rig)
    rig.run(0.1)
    assert rig.station.grippers_cmd == (True, True, True, True)


def test_snapshots_carry_every_control_rate_sample_oldest_first():
    rig = Rig()
    rig.run(1.0)
    seqs = [s.seq for s in rig.snaps]
    assert seqs == sorted(seqs) and len(seqs) == pytest.approx(50, abs=1)
    t = np.concatenate([s.samples.t for s in rig.snaps])
    assert len(t) == pytest.approx(500, abs=10)
    assert np.all(np.diff(t) > 0)
    snap = rig.snaps[-1]
    assert snap.samples.tension_n.shape[1] == 9 and not snap.configuration.flags.writeable
    assert snap.loop.rate_hz == pytest.approx(500, rel=0.01)


def test_snapshot_queue_is_bounded():
    rig = Rig()
    for _ in range(10 * 270):  # more snapshots than the queue holds
        rig.worker.tick(rig.t)
        rig.t += rig.period
    assert len(rig.worker.drain_snapshots()) <= 256


# ----------------------------------------------------------------------------- threaded


def _control_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == "ppcm-control"]


def _wait(pred, timeout: float = 30.0) -> bool:
    """A condition, never a duration: generous for a loaded host."""
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < timeout:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


def test_thread_runs_and_stops_cleanly():
    cfg = default_config()
    station = FakeStation(cfg)
    worker = ControlWorker(cfg, station, backend="fake", model=station.model)
    worker.start()
    snaps: list = []
    try:

        def bent_and_published() -> bool:
            worker.send(cmd.SetSectionVelocity(2, kappa_dot=0.004))
            snaps.extend(worker.drain_snapshots())
            return len(snaps) >= 10 and station.true_configuration()[2, 0] > 0.0005

        assert _wait(bent_and_published)
        assert worker.is_alive() and snaps[-1].loop.rate_hz > 0
        assert [s.seq for s in snaps] == list(range(snaps[0].seq, snaps[-1].seq + 1))
    finally:
        worker.stop()
    assert not worker.is_alive() and not _control_threads()
    assert np.all(station.velocity == 0) and station.grippers_cmd == (True, True, True, True)
    assert not station.closed  # not owned: not closed


def test_missed_deadlines_stop_safely():
    cfg = default_config(deadline_miss_limit=5)
    station = FakeStation(cfg)
    worker = ControlWorker(cfg, station, backend="fake", model=station.model)
    worker.start()
    try:
        station.latency_s = 0.01  # longer than a period at any rate the loop may choose
        assert _wait(lambda: worker.safe_stop is not None)
        assert worker.safe_stop.cause is SafeStopCause.DEADLINE
    finally:
        station.latency_s = 0.0
        worker.stop()
    assert not _control_threads()


# ----------------------------------------------------------------------------- simulator


@pytest.fixture
def sim():
    """The real worker on the real simulator, in lock-step on a virtual clock."""
    from faults.campaign import Rig as SimRig

    with SimRig(default_config(), seed=3) as rig:
        yield rig


def test_simulator_bends_the_commanded_section(sim):
    for _ in range(20):
        sim.worker.send(cmd.SetSectionVelocity(1, kappa_dot=0.005))
        sim.run(0.05)
    sim.worker.send(cmd.StopMotion())
    sim.run(0.3)
    true = sim.node.sim_configuration()
    assert sim.worker.safe_stop is None
    assert true[1, 0] > 0.003
    assert true[0, 0] < 0.001 and true[2, 0] < 0.001


def test_simulator_tendon_break(sim):
    from ppcm_gui.devices.sim.plant import PlantFault

    sim.run(0.2)
    sim.node.inject_plant_fault(PlantFault.TENDON_BREAK, tendon=4)
    assert sim.until(lambda: sim.worker.safe_stop is not None, 1.0)
    assert sim.worker.safe_stop.cause is SafeStopCause.TENDON_BREAK
    assert "tendon 5" in sim.worker.safe_stop.detail


def test_simulator_emergency_stop_and_acknowledge(sim):
    sim.worker.send(cmd.EmergencyStop("test"))
    assert sim.until(lambda: sim.worker.safe_stop is not None, 0.01)
    assert sim.until(lambda: sim.station.latest().state == StationState.SAFE_HOLD, 0.01)
    sim.worker.send(cmd.AcknowledgeSafeStop())
    assert sim.until(lambda: sim.worker.safe_stop is None, 0.1)


def test_simulator_silent_station_is_link_lost(sim):
    sim.past_startup_grace()  # before it, a link hiccup with nothing moved only waits
    sim.node.set_silent(True)
    t0 = sim.now
    assert sim.until(lambda: sim.worker.safe_stop is not None, 1.0)
    assert sim.worker.safe_stop.cause is SafeStopCause.LINK_LOST
    assert sim.now - t0 <= sim.config.control.link_timeout_s + 3 * sim.period


def test_calibration_opens_the_grippers_then_enables_motion():
    rig = Rig(calibrated=False)
    rig.station.tension_per_mm = 3.7  # EA / free length: the calibration can tension
    rig.worker.send(cmd.StartCalibration())
    rig.run(0.2)
    assert rig.snaps[-1].calibration.state is CalibrationState.RUNNING
    assert rig.station.grippers_cmd == (False, False, False, False)
    bend(rig)
    rig.run(0.05)
    assert any("calibration running" in m for m in rig.messages())
    for _ in range(100):
        rig.run(0.1)
        if rig.snaps[-1].calibration.state is not CalibrationState.RUNNING:
            break
    assert rig.snaps[-1].calibration.state is CalibrationState.CALIBRATED
    assert rig.snaps[-1].calibration.timestamp is not None
    assert rig.station.grippers_cmd == (True, True, True, True)
    assert np.all(np.abs(rig.station.tensions - 5.0) < 0.4)
    rig.station.tension_per_mm = 0.0  # tensions frozen: the rest is kinematic
    bend(rig)
    rig.run(0.2)
    assert rig.station.true_configuration()[0, 0] == pytest.approx(0.0008, rel=0.1)


def test_go_to_configuration_and_straighten():
    rig = Rig()
    goal = straight(rig.cfg)
    goal[:, 0] = (0.004, 0.003, 0.002)
    goal[:, 1] = (0.0, 1.0, -2.0)
    rig.worker.send(cmd.GoToConfiguration(tuple(map(tuple, goal))))
    rig.run(3.0)  # 115 deg of phi at 45 deg/s
    true = rig.station.true_configuration()
    np.testing.assert_allclose(true[:, 0], goal[:, 0], atol=2e-4)
    assert abs(true[1, 1] - 1.0) < 0.05 and abs(true[2, 1] + 2.0) < 0.05
    rig.worker.send(cmd.Straighten())
    rig.run(1.0)
    assert np.all(rig.station.true_configuration()[:, 0] < 2e-4)


def test_go_to_configuration_restores_section_lengths_by_push_pull():
    """A saved view includes the lengths: the worker pushes the tubes there, one at a time."""
    rig = Rig(drive={"ballscrew_speed_max_mm_s": 50.0, "ballscrew_accel_max_mm_s2": 500.0})
    goal = straight(rig.cfg)
    goal[0, 2] += 6.0  # proximal 6 mm longer
    goal[2, 2] += 4.0  # distal 4 mm longer
    goal[1, 0] = 0.003
    rig.worker.send(cmd.GoToConfiguration(tuple(map(tuple, goal))))
    for _ in range(200):
        rig.run(0.1)
        if rig.worker._goal_lengths is None and not rig.worker.controller.goal_active:
            break
    rig.run(0.5)
    true = rig.station.true_configuration()
    np.testing.assert_allclose(true[:, 2], goal[:, 2], atol=0.3)
    assert true[1, 0] == pytest.approx(0.003, abs=2e-4)
    assert rig.station.grippers_cmd == (True, True, True, True)  # done: all closed again
    assert rig.worker.safe_stop is None


def test_shutdown_command_ends_the_loop():
    cfg = default_config()
    station = FakeStation(cfg)
    worker = ControlWorker(cfg, station, backend="fake", model=station.model, owns_station=True)
    worker.start()
    worker.send(cmd.Shutdown())
    assert worker._thread is not None
    worker._thread.join(30.0)
    assert not worker.is_alive()
    worker.stop()
    assert station.closed  # owned: closed on stop
    assert np.all(station.velocity == 0)


def test_a_station_that_never_answers_is_link_lost():
    rig = Rig()
    rig.station.latest = lambda: None  # nothing ever arrives
    rig.station.connected = False
    rig.run(rig.cfg.control.link_timeout_s)
    assert rig.worker.safe_stop is None or rig.worker.safe_stop.cause is SafeStopCause.LINK_LOST
    rig.tick(2)
    assert rig.worker.safe_stop.cause is SafeStopCause.LINK_LOST
    assert "no feedback" in rig.worker.safe_stop.detail
    _assert_held(rig)


def test_push_pull_extends_the_section_by_the_measured_ballscrew_travel():
    rig = Rig()
    start = rig.station.ballscrew
    for _ in range(12):
        rig.worker.send(cmd.SetSectionVelocity(0, s_dot=5.0))
        rig.run(0.1)
    rig.worker.send(cmd.StopMotion())
    rig.run(0.5)
    travel = rig.station.ballscrew - start
    assert travel > 3.0  # the sequence (close all, release, drive) ran and d moved
    true = rig.station.true_configuration()
    assert rig.worker.controller.commanded[0, 2] == pytest.approx(38.0 + travel, abs=1e-6)
    assert true[0, 2] == pytest.approx(38.0 + travel, abs=0.05)  # tendons paid out with it
    assert np.all(true[:, 0] < 1e-4)  # and nothing bent
    assert rig.station.grippers_cmd == (True, True, True, True)  # idle: all closed


def test_gil_switch_interval_is_restored_after_the_last_worker():
    import sys

    before = sys.getswitchinterval()
    cfg = default_config()
    workers = []
    for _ in range(2):
        station = FakeStation(cfg)
        workers.append(ControlWorker(cfg, station, backend="fake", model=station.model))
    workers[0].start()
    workers[1].start()
    assert sys.getswitchinterval() <= 0.0005
    workers[0].stop()
    assert sys.getswitchinterval() <= 0.0005  # the other loop still runs
    workers[1].stop()
    assert sys.getswitchinterval() == before


def test_a_link_hiccup_before_any_motion_waits_instead_of_latching():
    rig = Rig()
    rig.station.connected = False
    rig.run(0.3)  # start-up, nothing commanded: hold and wait
    assert rig.worker.safe_stop is None
    assert any("waiting for the station" in m for m in rig.messages())
    _assert_held(rig)
    rig.station.connected = True
    bend(rig)
    rig.run(0.1)
    assert rig.worker.controller.commanded[0, 0] > 0
    rig.station.connected = False  # after motion: a real loss
    _latch_ticks(rig)
    assert rig.worker.safe_stop.cause is SafeStopCause.LINK_LOST
