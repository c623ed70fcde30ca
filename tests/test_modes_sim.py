"""Teleoperation modes through the real worker on the simulator's plant (ground truth).

Lock-step: the worker ticks at 500 Hz of simulated time and the mode is evaluated every 10 ms,
as the 100 Hz input poller does, on what the worker measures; the assertions use the plant's
true configuration, so they check the whole chain (mode -> worker -> controller -> plant).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from fakes import PlantStation

from ppcm_gui.console.modes import CameraSteering
from ppcm_gui.console.rates import steering_configuration
from ppcm_gui.console.retraction import PathRecorder, Retraction
from ppcm_gui.control.worker import ControlWorker
from ppcm_gui.core.commands import SetConfigurationVelocity, SetSectionVelocity, StopMotion
from ppcm_gui.core.config import load_config
from ppcm_gui.devices.sim.plant import Plant

CFG = load_config(use_user_file=False)
PERIOD = 1.0 / CFG.control.rate_hz
POLL_TICKS = 5  # 10 ms: the input poller's period


class Rig:
    def __init__(self) -> None:
        self.t = 0.0
        self.plant = Plant(CFG, seed=3)
        self.station = PlantStation(self.plant, lambda: self.t)
        self.worker = ControlWorker(CFG, self.station, backend="lock-step plant")
        self.model = self.worker.model

    def ticks(self, n: int) -> None:
        for _ in range(n):
            self.worker.tick(self.t)
            self.station.advance(PERIOD)
            self.t += PERIOD

    def steering_c(self) -> np.ndarray:
        ctl = self.worker.controller
        return steering_configuration(
            ctl.measured, ctl.commanded, CFG.control.straight_kappa_per_mm
        )

    def commanded(self) -> np.ndarray:
        return np.array(self.worker.controller.commanded)

    def true_tip(self) -> np.ndarray:
        return self.model.tip_pose(self.plant.sim_configuration())

    def drive(self, section: int, kappa_dot: float, phi_dot: float, seconds: float) -> None:
        for _ in range(round(seconds / (POLL_TICKS * PERIOD))):
            self.worker.send(SetSectionVelocity(section, kappa_dot=kappa_dot, phi_dot=phi_dot))
            self.ticks(POLL_TICKS)


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(a @ b, -1.0, 1.0))))


@pytest.mark.parametrize(("up", "right"), [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0)])
def test_camera_steering_turns_the_true_tip_the_asked_way(up, right):
    rig = Rig()
    rig.drive(2, 0.004, 0.0, 1.0)  # start from a bent distal section (any pose would do)
    rig.worker.send(StopMotion())
    rig.ticks(100)
    start = rig.true_tip()
    x0, y0, z0 = start[:3, 0], start[:3, 1], start[:3, 2]
    steer = CameraSteering(rig.model, CFG.control, sections=(1, 2))
    for _ in range(150):  # 1.5 s of stick held
        cdot = steer.velocity(rig.steering_c(), up=up, right=right)
        rig.worker.send(SetConfigurationVelocity(tuple(map(tuple, cdot))))
        rig.ticks(POLL_TICKS)
    rig.worker.send(StopMotion())
    rig.ticks(50)
    z = rig.true_tip()[:3, 2]
    turn = z - z0
    # Image up is the camera's -y, right its +x (the renderer's convention).
    wanted = -y0 * up + x0 * right
    other = x0 * up - y0 * right
    assert _angle(z, z0) > 5.0, "the view did not turn"
    assert turn @ wanted > 0.9 * np.linalg.norm(turn), (turn @ wanted, turn @ other)
    assert abs(turn @ other) < 0.3 * np.linalg.norm(turn)
    assert rig.worker.safe_stop is None


def test_retraction_retraces_the_path_back_to_the_start_on_the_plant():
    rig = Rig()
    rig.ticks(50)
    start = rig.plant.sim_configuration().copy()
    recorder = PathRecorder(spacing=0.5)
    recorder.add(rig.commanded())
    rng = np.random.default_rng(5)
    for section in (0, 1, 2):
        kd = float(rng.uniform(0.003, 0.006))
        pd = float(rng.uniform(-0.5, 0.5))
        for _ in range(100):  # 1 s per section, recording as the console does while driving
            rig.worker.send(SetSectionVelocity(section, kappa_dot=kd, phi_dot=pd))
            rig.ticks(POLL_TICKS)
            recorder.add(rig.commanded())  # the commanded path, as the console records it
    rig.worker.send(StopMotion())
    rig.ticks(50)
    bent = rig.plant.sim_configuration().copy()
    assert np.all(bent[:, 0] > 0.002)
    retract = Retraction(recorder, CFG.control)
    for _ in range(2000):  # at most 20 s
        cdot = retract.velocity(rig.commanded(), 1.0)
        if retract.done:
            break
        rig.worker.send(SetConfigurationVelocity(tuple(map(tuple, cdot))))
        rig.ticks(POLL_TICKS)
    rig.worker.send(StopMotion())
    rig.ticks(500)  # 1 s to settle
    assert retract.done
    end = rig.plant.sim_configuration()
    # Back to the (straight) start within the controller's tracking tolerance.
    np.testing.assert_allclose(end[:, 0], start[:, 0], atol=5e-4)
    np.testing.assert_allclose(end[:, 2], start[:, 2], atol=0.05)
    assert rig.worker.safe_stop is None
