"""The baseline move's real pose error against the kinematic motion-error model (lock-step).

For random bent configurations of the simulated plant (real worker, 500 Hz virtual time), the
measure-mode sequence (``measurement.acquisition``) averages the measured pose at view A, moves
the tip sideways by the baseline with ``GoToConfiguration``, settles, averages view B and
returns. The camera's *true* relative motion (plant) is compared with the console's estimate;
each component's error is divided by the stated 1-sigma of ``motion_error``. An honest model
gives normalised errors of spread ~1 (|z| < 2 in ~95 % of the components).

    .venv/bin/python benchmarks/motion_error_campaign.py [--moves 16] [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from fakes import PlantStation

from ppcm_gui.control.worker import ControlWorker
from ppcm_gui.core import commands as cmd
from ppcm_gui.core.camera_model import FisheyeCamera, MountedCamera, pose_inverse
from ppcm_gui.core.config import load_config
from ppcm_gui.devices.sim.plant import Plant
from ppcm_gui.measurement.acquisition import (
    AcquisitionSettings,
    Phase,
    StereoAcquisition,
)
from ppcm_gui.measurement.motion_error import TendonErrorModel, relative_delta

CFG = load_config(use_user_file=False)
PERIOD = 1.0 / CFG.control.rate_hz


def one_move(seed: int, tendons: TendonErrorModel) -> dict[str, np.ndarray] | None:
    rng = np.random.default_rng(seed)
    t = [0.0]
    plant = Plant(CFG, seed=seed)
    station = PlantStation(plant, lambda: t[0])
    worker = ControlWorker(CFG, station, backend="lock-step plant")
    model = worker.model

    def ticks(n: int) -> None:
        for _ in range(n):
            worker.tick(t[0])
            station.advance(PERIOD)
            t[0] += PERIOD

    ticks(250)
    c0 = np.array(worker.controller.commanded)
    goal = c0.copy()
    goal[:, 0] = rng.uniform(0.0, 0.006, 3)
    goal[:, 1] = rng.uniform(-np.pi, np.pi, 3)
    worker.send(cmd.GoToConfiguration(tuple(map(tuple, goal))))
    ticks(3000)
    cam = MountedCamera(FisheyeCamera.borescope(1280, 720))
    blank = np.zeros((720, 1280, 3), np.uint8)
    acq = StereoAcquisition(
        model, cam, tendons, blank, [[640.0, 360.0]], t[0],
        # one move per case (its true motion is compared): no third view (blank images would
        # always ask for one, and true_b would then be view C's)
        settings=AcquisitionSettings(distance_mm=float(rng.uniform(12, 40)), third_view=False),
    )  # fmt: skip
    true_a = true_b = None
    for _ in range(3000):
        ticks(10)
        snap = worker.latest_snapshot()
        if acq.phase is Phase.SETTLE_A:
            true_a = model.tip_pose(plant.sim_configuration())
        frame = None
        if acq.phase is Phase.GRAB:
            true_b = model.tip_pose(plant.sim_configuration())
            frame = SimpleNamespace(image=blank, t=t[0])
        for c in acq.update(snap, frame, t[0]):
            worker.send(c)
        if not acq.busy:
            break
    if acq.pair is None or true_a is None or true_b is None:
        return None
    rel_true = pose_inverse(true_a) @ true_b
    err = relative_delta(rel_true, acq.pair.relative)
    sigma = np.sqrt(np.diag(acq.pair.motion_cov))
    return {"err": err, "sigma": sigma, "baseline": np.array([acq.pair.baseline_mm])}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--moves", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    tendons = TendonErrorModel.from_config(CFG)
    t0 = time.perf_counter()
    rows = [one_move(args.seed * 1000 + i, tendons) for i in range(args.moves)]
    got = [r for r in rows if r is not None]
    err = np.array([r["err"] for r in got])
    sig = np.array([r["sigma"] for r in got])
    z = err / sig
    base = np.array([r["baseline"][0] for r in got])
    print(f"load average {os.getloadavg()[0]:.1f}, wall {time.perf_counter() - t0:.0f} s")
    print(f"{len(got)} of {args.moves} moves, baseline median {np.median(base):.2f} mm")
    trans = np.linalg.norm(err[:, :3], axis=1)
    print(f"translation error |dt|: median {np.median(trans):.3f} mm, "
          f"{100 * np.median(trans / base):.1f} % of the baseline")  # fmt: skip
    print(f"stated sigma (translation, per axis) median {np.median(sig[:, :3]):.3f} mm")
    print(f"|z| < 2: translation {100 * np.mean(np.abs(z[:, :3]) < 2):.0f} %, "
          f"rotation {100 * np.mean(np.abs(z[:, 3:]) < 2):.0f} %")  # fmt: skip
    print(f"rms z per component {np.sqrt(np.mean(z**2, axis=0)).round(2).tolist()}")


if __name__ == "__main__":
    main()
