"""The simulated endoscope is posed where the plant really is, not where the sensors say."""

from __future__ import annotations

import time

import numpy as np
import pytest
from test_camera_service import PoseRecorder

from ppcm_gui.app.options import ConsoleOptions
from ppcm_gui.app.session import Session
from ppcm_gui.console.camera_service import CameraService
from ppcm_gui.console.true_pose import TruePose
from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.core.config import load_config
from ppcm_gui.devices.sim.plant import Plant
from ppcm_gui.devices.sim.scene import Scene

CFG = load_config(use_user_file=False, overrides={"sim": {"tension_noise_std_n": 0.0}})
MODEL = ManipulatorModel(CFG)
STRAIGHT = np.array([[0.0, 0.0, 60.0], [0.0, 0.0, 50.0], [0.0, 0.0, 50.0]])


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class Station:
    """A simulator stand-in: answers sim_configuration, or raises while ``broken``."""

    def __init__(self, config: np.ndarray = STRAIGHT) -> None:
        self.config = config
        self.broken = False
        self.calls: list[tuple[str, float]] = []

    def query(self, name: str, timeout: float) -> np.ndarray:
        self.calls.append((name, timeout))
        if self.broken:
            raise TimeoutError("simulator call 'sim_configuration': no reply in 0.25 s")
        return self.config


def test_the_true_pose_is_the_kinematics_of_the_true_configuration():
    config = np.array([[0.004, 0.3, 60.0], [0.006, 2.0, 55.0], [0.01, -1.0, 50.0]])
    station = Station(config)
    pose = TruePose(station.query, lambda: True, MODEL.tip_pose)()
    assert pose is not None and np.allclose(pose, MODEL.tip_pose(config))
    assert station.calls == [("sim_configuration", 0.25)]


def test_not_on_the_simulator_it_never_asks():
    station = Station()
    assert TruePose(station.query, lambda: False, MODEL.tip_pose)() is None
    assert station.calls == []


def test_a_failure_backs_off_for_retry_s_and_then_asks_again():
    clock, station = Clock(), Station()
    truth = TruePose(station.query, lambda: True, MODEL.tip_pose, retry_s=1.0, clock=clock)
    station.broken = True
    assert truth() is None and "no reply" in truth.error and truth.failures == 1
    clock.t = 0.99
    assert truth() is None and len(station.calls) == 1  # backing off: not asked
    station.broken = False
    clock.t = 1.01
    assert truth() is not None and truth.error == "" and len(station.calls) == 2


@pytest.mark.parametrize(
    "answer", [np.zeros((3, 2)), np.full((3, 3), np.nan), "nonsense", np.array([[1.0, 0, 1]] * 3)]
)
def test_a_bad_answer_is_a_failure_not_a_pose(answer):
    """Wrong shape, not finite, not numeric, or infeasible (kappa 1/mm: axis inside the disks)."""
    truth = TruePose(lambda name, t: answer, lambda: True, MODEL.tip_pose)
    assert truth() is None and truth.failures == 1 and truth.error


def test_the_true_tip_frame_is_where_the_plant_s_backbone_ends():
    """Independent of the kinematics: the plant's own backbone samples, sagging under gravity in
    the turbine scene with the proximal and distal bent by their tendons."""
    plant = Plant(CFG, scene=Scene.load("turbine"))
    vel = np.zeros(9)
    vel[[0, 8]] = -3.0
    for _ in range(150):
        plant.step(0.002, vel, 0.0, (True, True, True, True))
    truth = TruePose(lambda name, t: getattr(plant, name)(), lambda: True, MODEL.tip_pose)
    pose = truth()
    assert pose is not None
    points = plant.sim_backbone_points()
    assert np.linalg.norm(pose[:3, 3] - points[-1]) < 1e-6
    tangent = points[-1] - points[-2]
    assert np.dot(pose[:3, 2], tangent / np.linalg.norm(tangent)) > 0.999
    assert np.linalg.norm(points[-1] - MODEL.tip_pose(STRAIGHT)[:3, 3]) > 1.0  # it did bend


def _wait(cond, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "condition not met"
        time.sleep(0.005)


def test_the_camera_renders_at_the_true_pose_and_falls_back_to_the_measured_one():
    measured, true = np.eye(4), np.eye(4)
    measured[:3, 3], true[:3, 3] = [0.3, 0.0, 160.0], [0.0, 0.0, 160.0]

    class Snap:
        tip_pose = measured

    answer = {"pose": true}
    svc = CameraService(lambda: Snap(), true_pose=lambda: answer["pose"])
    src = PoseRecorder()
    try:
        svc.use(src, "rec")
        _wait(lambda: len(src.poses) > 2)
        assert np.array_equal(src.poses[-1], true)
        answer["pose"] = None  # the truth is gone (hardware, dead link): the measured pose
        n = len(src.poses)
        _wait(lambda: len(src.poses) > n + 2)
        assert np.array_equal(src.poses[-1], measured)
    finally:
        svc.stop()


class _Worker:
    has_simulator = True

    def __init__(self) -> None:
        self.calls: list = []

    def simulator_call(self, name, *args, timeout=10.0):
        self.calls.append((name, timeout))
        return STRAIGHT


def test_the_session_query_is_bounded_in_process_mode_and_refused_without_a_simulator():
    session = Session(CFG, ConsoleOptions(), bridge=None)
    with pytest.raises(RuntimeError, match="not connected"):
        session.simulator_query("sim_configuration", 0.25)
    with pytest.raises(ValueError, match="not allowed"):
        session.simulator_query("stop", 0.25)
    worker = _Worker()
    session.worker = worker
    assert session.simulator_query("sim_configuration", 0.25) is STRAIGHT
    assert worker.calls == [("sim_configuration", 0.25)]
