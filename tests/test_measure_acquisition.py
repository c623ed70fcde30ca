"""Measure mode's sequence through the real worker on the simulator's plant (lock-step).

The worker ticks at 500 Hz of virtual time; the endoscope renders at the plant's *true* tip
pose, so the robot's real motion error is in view B, while the console measures with the
controller's estimate and states the +/- from the kinematic motion model. Truth: the blade
points the marked rays of view A hit, from the true pose.
"""

from __future__ import annotations

import sys
import threading
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from fakes import PlantStation

from ppcm_gui.control.worker import ControlWorker
from ppcm_gui.core import commands as cmd
from ppcm_gui.core.config import load_config
from ppcm_gui.devices.sim.endoscope import EndoscopeRenderer
from ppcm_gui.devices.sim.plant import Plant
from ppcm_gui.devices.sim.scene import Scene
from ppcm_gui.measurement import acquisition
from ppcm_gui.measurement.acquisition import AcquisitionSettings, Phase, StereoAcquisition
from ppcm_gui.measurement.measure import PointSet
from ppcm_gui.measurement.motion_error import TendonErrorModel
from ppcm_gui.measurement.multiview import MultiPointSet

CFG = load_config(use_user_file=False)
PERIOD = 1.0 / CFG.control.rate_hz
SNAP_TICKS = 10  # 50 Hz snapshots, the console's GUI tick sees each


@pytest.fixture(scope="module")
def scene():
    return Scene.load("compressor")


class Rig:
    def __init__(self, scene) -> None:
        self.t = 0.0
        self.plant = Plant(CFG, seed=5)
        self.station = PlantStation(self.plant, lambda: self.t)
        self.worker = ControlWorker(CFG, self.station, backend="lock-step plant")
        self.model = self.worker.model
        self.renderer = EndoscopeRenderer(scene, seed=2)
        self.scene = scene
        self.frames = 0

    def ticks(self, n: int) -> None:
        for _ in range(n):
            self.worker.tick(self.t)
            self.station.advance(PERIOD)
            self.t += PERIOD

    def bend_towards_a_blade(self) -> None:
        """Distal bent up (phi = 90 deg): a first-stage blade fills the left of the view ~20 mm
        away (the straight robot looks down the annulus)."""
        s = [sec.s_min_mm for sec in CFG.sections]
        goal = ((0.002, np.pi / 2, s[0]), (0.003, np.pi / 2, s[1]), (0.006, np.pi / 2, s[2]))
        self.ticks(250)
        self.worker.send(cmd.GoToConfiguration(goal))
        self.ticks(3000)

    def true_pose(self) -> np.ndarray:
        return self.model.tip_pose(self.plant.sim_configuration())

    def frame(self):
        self.frames += 1
        img = self.renderer.render(self.true_pose(), self.frames)
        return SimpleNamespace(image=img, t=self.t)

    def run(self, acq: StereoAcquisition, seconds: float, sent: list) -> None:
        for _ in range(round(seconds / (SNAP_TICKS * PERIOD))):
            self.ticks(SNAP_TICKS)
            snap = self.worker.latest_snapshot()
            frame = self.frame() if acq.phase is Phase.GRAB else None
            for c in acq.update(snap, frame, self.t):
                sent.append(c)
                self.worker.send(c)
            if not acq.busy:
                return


def _truth(rig: Rig, pose_a: np.ndarray, marks: np.ndarray) -> np.ndarray:
    cam = rig.renderer.intrinsics().camera
    rays = cam.unproject(marks)
    pts = []
    for d in rays:
        hit = rig.scene.blade_at_ray(pose_a[:3, 3], pose_a[:3, :3] @ d)
        assert hit is not None, "the mark is not on a blade"
        pts.append(hit.point)
    return np.array(pts)


def test_measure_sequence_moves_grabs_triangulates_and_returns_the_tip(scene):
    rig = Rig(scene)
    rig.bend_towards_a_blade()
    pose_a_true = rig.true_pose()
    img_a = rig.renderer.render(pose_a_true, 0)
    marks = np.array([[200.0, 300.0], [290.0, 400.0]])  # on the left-hand blade of the view
    truth = _truth(rig, pose_a_true, marks)
    acq = StereoAcquisition(
        rig.model,
        rig.renderer.intrinsics(),
        TendonErrorModel.from_config(CFG),
        img_a,
        marks,
        rig.t,
        clearance=scene.clearance,
        settings=AcquisitionSettings(
            distance_mm=float(np.linalg.norm(truth[0] - pose_a_true[:3, 3]))
        ),
        noise_dn=rig.renderer.noise_sigma,
    )
    start_cmd = np.array(rig.worker.controller.commanded)
    sent: list = []
    rig.run(acq, 20.0, sent)
    assert acq.phase is Phase.DONE, (acq.failure, acq.log)
    gotos = [c for c in sent if isinstance(c, cmd.GoToConfiguration)]
    assert len(gotos) == 2  # the move and the return, nothing else moved the robot
    np.testing.assert_allclose(np.array(gotos[1].configuration), start_cmd, atol=1e-12)
    rig.ticks(1000)
    back = rig.true_pose()
    assert np.linalg.norm(back[:3, 3] - pose_a_true[:3, 3]) < 0.3  # tip returned to view A
    assert acq.pair is not None and acq.points is not None
    # The robot's own estimate of the move it made is close to the plan.
    planned = float(np.linalg.norm(acq.baseline_move))
    assert 0.7 * planned < acq.pair.baseline_mm < 1.3 * planned
    assert acq.points.all_found
    res = acq.points.length(0, 1)
    true_len = float(np.linalg.norm(truth[1] - truth[0]))
    # Within the stated +/- (a generous 1.5x: one case, not a coverage figure), and sane.
    assert abs(res.value - true_len) <= 1.5 * res.plus_minus + 0.05, (res, true_len)
    assert res.plus_minus < 0.5 * true_len


def test_a_refused_move_fails_cleanly_and_stops(scene):
    rig = Rig(scene)
    rig.bend_towards_a_blade()
    img = rig.renderer.render(rig.true_pose(), 0)
    acq = StereoAcquisition(
        rig.model,
        rig.renderer.intrinsics(),
        TendonErrorModel.from_config(CFG),
        img,
        [[200.0, 300.0]],
        rig.t,
        clearance=lambda pts, r: 0.0,  # no sideways move keeps clearance
    )
    sent: list = []
    rig.run(acq, 5.0, sent)
    assert acq.phase is Phase.FAILED
    assert "clearance" in acq.failure
    assert isinstance(sent[-1], cmd.StopMotion)
    assert not any(isinstance(c, cmd.GoToConfiguration) for c in sent)


def test_a_safe_stop_during_the_move_fails_and_sends_nothing_but_the_stop(scene):
    rig = Rig(scene)
    rig.bend_towards_a_blade()
    img = rig.renderer.render(rig.true_pose(), 0)
    acq = StereoAcquisition(
        rig.model, rig.renderer.intrinsics(), TendonErrorModel.from_config(CFG), img,
        [[200.0, 300.0]], rig.t, clearance=scene.clearance,
    )  # fmt: skip
    sent: list = []
    while acq.phase is not Phase.MOVING:
        rig.run(acq, 0.02, sent)
    rig.worker.send(cmd.EmergencyStop("test"))
    rig.run(acq, 1.0, sent)
    assert acq.phase is Phase.FAILED and "safe stop" in acq.failure
    n_goto = sum(isinstance(c, cmd.GoToConfiguration) for c in sent)
    assert n_goto == 1 and isinstance(sent[-1], cmd.StopMotion)  # the move only, no return
    assert "stays where it stopped" in acq.log[-1]


def test_the_operators_cancel_after_the_move_returns_the_tip(scene):
    rig = Rig(scene)
    rig.bend_towards_a_blade()
    img = rig.renderer.render(rig.true_pose(), 0)
    acq = StereoAcquisition(
        rig.model, rig.renderer.intrinsics(), TendonErrorModel.from_config(CFG), img,
        [[200.0, 300.0]], rig.t, clearance=scene.clearance,
    )  # fmt: skip
    start_cmd = np.array(rig.worker.controller.commanded)
    sent: list = []
    while acq.phase is not Phase.MOVING:
        rig.run(acq, 0.02, sent)
    out = acq.cancel()
    assert isinstance(out[0], cmd.StopMotion) and isinstance(out[1], cmd.GoToConfiguration)
    np.testing.assert_allclose(np.array(out[1].configuration), start_cmd, atol=1e-12)
    assert acq.cancel() == []  # once


class ManualExecutor(Executor):
    """Runs a submitted job only when the test says so (the GUI's worker thread, made
    deterministic): the sequence must wait for the result without blocking ``update``."""

    def __init__(self) -> None:
        self.jobs: list[tuple[Future, object]] = []

    def submit(self, fn, /, *args, **kwargs):  # type: ignore[override]
        fut: Future = Future()
        self.jobs.append((fut, lambda: fn(*args, **kwargs)))
        return fut

    def run_all(self) -> int:
        n = 0
        for fut, job in self.jobs:
            if not fut.done():
                fut.set_result(job())  # type: ignore[operator]
                n += 1
        return n


def _acquisition(rig, scene, executor=None, **settings):
    rig.bend_towards_a_blade()
    pose_a_true = rig.true_pose()
    img_a = rig.renderer.render(pose_a_true, 0)
    marks = np.array([[200.0, 300.0], [290.0, 400.0]])
    truth = _truth(rig, pose_a_true, marks)
    acq = StereoAcquisition(
        rig.model, rig.renderer.intrinsics(), TendonErrorModel.from_config(CFG), img_a, marks,
        rig.t, clearance=scene.clearance, noise_dn=rig.renderer.noise_sigma, executor=executor,
        settings=AcquisitionSettings(
            distance_mm=float(np.linalg.norm(truth[0] - pose_a_true[:3, 3])), **settings
        ),
    )  # fmt: skip
    return acq, pose_a_true, truth


def test_the_third_view_is_taken_across_the_first_baseline_when_the_pair_needs_it(
    scene, monkeypatch
):
    """The pair's result judged to need more (forced here): back at A, a second move about
    perpendicular to the first in the camera frame, view C, the points matched over both
    views, the tip back at view A; four moves in all, the last two the returns."""
    monkeypatch.setattr(acquisition, "needs_third_view", lambda points: True)
    rig = Rig(scene)
    acq, pose_a_true, truth = _acquisition(rig, scene)
    start_cmd = np.array(rig.worker.controller.commanded)
    sent: list = []
    rig.run(acq, 40.0, sent)
    assert acq.phase is Phase.DONE, (acq.failure, acq.log)
    gotos = [c for c in sent if isinstance(c, cmd.GoToConfiguration)]
    assert len(gotos) == 4
    for back in (gotos[1], gotos[3]):
        np.testing.assert_allclose(np.array(back.configuration), start_cmd, atol=1e-12)
    r = pose_a_true[:3, :3]
    b_cam, c_cam = r.T @ acq.baseline_move, r.T @ acq.baseline_move_c
    cos = abs(b_cam[:2] @ c_cam[:2]) / np.linalg.norm(b_cam[:2]) / np.linalg.norm(c_cam[:2])
    assert cos < 0.75  # 90 deg, or 45 deg when the perpendicular is blocked
    assert isinstance(acq.points, MultiPointSet) and acq.pair_c is not None
    assert acq.points.views == (acq.pair, acq.pair_c)
    assert acq.points.all_found
    res = acq.points.length(0, 1)
    true_len = float(np.linalg.norm(truth[1] - truth[0]))
    assert abs(res.value - true_len) <= 1.5 * res.plus_minus + 0.05, (res, true_len)
    rig.ticks(1000)
    assert np.linalg.norm(rig.true_pose()[:3, 3] - pose_a_true[:3, 3]) < 0.3


def test_matching_on_an_executor_is_collected_later_and_the_tip_returns_meanwhile(scene):
    """With an executor the grab only submits the matching: the return is sent at once, the
    sequence waits at view A (busy, nothing more sent) until the job is done, then finishes on
    a later update with the job's points."""
    ex = ManualExecutor()
    rig = Rig(scene)
    acq, _, _ = _acquisition(rig, scene, executor=ex, third_view=False)
    sent: list = []
    while not ex.jobs:
        rig.run(acq, 0.02, sent)
    assert acq.phase is Phase.RETURNING and isinstance(sent[-1], cmd.GoToConfiguration)
    assert acq.points is None
    rig.run(acq, 6.0, sent)  # back at A long ago: still waiting for the matching
    assert acq.busy and acq.points is None and len(sent) == 2
    assert ex.run_all() == 1
    rig.run(acq, 0.1, sent)
    assert acq.phase is Phase.DONE and isinstance(acq.points, PointSet)
    assert acq.points.all_found and len(sent) == 2


def test_matching_runs_on_another_thread_with_a_thread_pool(scene):
    """A real thread pool (measure mode's): the job runs off the calling thread; the
    sequence ends once it is done (waiting on the condition, never on a duration)."""
    threads: list[int] = []

    class Recording(ThreadPoolExecutor):
        def submit(self, fn, /, *args, **kwargs):  # type: ignore[override]
            def job():
                threads.append(threading.get_ident())
                return fn(*args, **kwargs)

            return super().submit(job)

    rig = Rig(scene)
    with Recording(max_workers=1) as ex:
        acq, _, _ = _acquisition(rig, scene, executor=ex, third_view=False)
        sent: list = []
        for _ in range(400):
            rig.run(acq, 0.2, sent)
            if not acq.busy:
                break
            if acq.phase is Phase.RETURNING and acq._job is not None:
                acq._job.result(timeout=120)  # condition: the job finished
    assert acq.phase is Phase.DONE, (acq.failure, acq.log)
    assert threads and threads[0] != threading.get_ident()
