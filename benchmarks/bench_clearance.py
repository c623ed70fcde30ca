"""Clearance of the whole manipulator against the full engine model, and the plant step with
contact and gravity. Targets (issue 14): < 1 ms per clearance call, < 0.5 ms plant step median.

Clearance: the guard's sample set (control/clearance_guard.py: 3 sections x per_section points,
2.5 mm apart at the longest lengths) on random measured shapes, against every object of the
scene (casing with the port bore, hub, every blade of every row). Plant: tendons moving in the
turbine scene (gravity on) and bending into a plate (contact active). Medians against a 6x6
``np.linalg.solve`` measured in the same process; say the load with every figure.

    .venv/bin/python benchmarks/bench_clearance.py
"""

from __future__ import annotations

import os
import time

import numpy as np

from ppcm_gui.control.clearance_guard import ClearanceGuard
from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.core.config import load_config
from ppcm_gui.devices.sim.fixtures import wall_scene
from ppcm_gui.devices.sim.plant import Plant
from ppcm_gui.devices.sim.scene import Scene
from ppcm_gui.engine.clearance import clearance, nearest, point_gaps


def median_us(fn, n: int) -> float:
    out = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return 1e6 * float(np.median(out))


def whole_backbone_fd(guard: ClearanceGuard, C: np.ndarray) -> None:
    """The evaluation as it was: the gaps, then nine full backbones for the Jacobians."""
    ev = guard._measure(C)
    p = guard.points(C)
    steps = np.array([1e-6, 1e-5, 1e-3])
    for j in range(9):
        dC = C.copy()
        dC[j // 3, j % 3] += steps[j % 3]
        ev.jac[:, :, j] = (guard.points(dC)[ev.index] - p[ev.index]) / steps[j % 3]


def interleaved(fa, fb, n: int) -> tuple[float, float]:
    """Medians (us) of two calls alternated call by call, so the load hits both alike."""
    ta, tb = [], []
    for _ in range(n):
        t0 = time.perf_counter()
        fa()
        ta.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        fb()
        tb.append(time.perf_counter() - t0)
    return float(np.median(ta)) * 1e6, float(np.median(tb)) * 1e6


def main() -> None:
    cfg = load_config(use_user_file=False)
    model = ManipulatorModel(cfg)
    a = np.random.default_rng(0).normal(size=(6, 6)) + 6 * np.eye(6)
    b = np.ones(6)
    base = median_us(lambda: np.linalg.solve(a, b), 2000)
    print(f"load average {os.getloadavg()}; 6x6 solve {base:.1f} us")
    rng = np.random.default_rng(1)
    for name in ("compressor", "turbine"):
        scene = Scene.load(name)
        guard = ClearanceGuard(cfg, model, engine=scene)
        shapes = []
        for _ in range(50):
            C = np.zeros((3, 3))
            C[:, 0] = rng.uniform(0.0, 0.01, 3)
            C[:, 1] = rng.uniform(-np.pi, np.pi, 3)
            C[:, 2] = [rng.uniform(sec.s_min_mm, sec.s_max_mm) for sec in cfg.sections]
            shapes.append(guard.points(C))
        pts = shapes[0]
        blades = len(scene.blades)
        print(
            f"{name}: {len(pts)} points x (casing + hub + {blades} blades in "
            f"{len(scene.stages)} rows)"
        )
        it = iter(shapes * 40)
        for label, fn in (
            ("clearance()", lambda sc=scene, it=it: clearance(sc, next(it), 4.0)),
            ("nearest()", lambda sc=scene, it=it: nearest(sc, next(it), 4.0)),
            ("point_gaps()", lambda sc=scene, it=it: point_gaps(sc, next(it), 4.0, 14.0)),
        ):
            us = median_us(fn, 400)
            print(f"  {label:14s} median {us:7.1f} us  ({us / base:5.1f}x solve)")
        C = np.array([[0.002, 0.0, 60.0], [0.003, 1.0, 60.0], [0.004, -1.0, 100.0]])
        new_us, old_us = interleaved(
            lambda g=guard, c=C: g.evaluate(c), lambda g=guard, c=C: whole_backbone_fd(g, c), 100
        )
        print(
            f"  guard.evaluate median {new_us:7.1f} us; with whole-backbone differences (the "
            f"old way) {old_us:7.1f} us: {new_us / old_us:.2f}x"
        )
    # plant step, interleaved step by step so the load hits all alike: the free plant (no scene,
    # no gravity: elastic energy only) is the baseline; the turbine scene with gravity and the
    # contact broad phase, tendons moving; and pressed on a plate (contact + gravity)
    wall = wall_scene(gravity_m_s2=9.81)
    free_cfg = load_config(use_user_file=False, overrides={"sim": {"gravity_m_s2": 0.0}})
    plants = {
        "free (no scene, no gravity)": Plant(free_cfg),
        "turbine, gravity + contact": Plant(cfg, scene=Scene.load("turbine")),
        "pressed on a plate": Plant(cfg, scene=Scene.from_dict(wall)),
    }
    moving = np.zeros(9)
    moving[[6, 8]] = -2.0
    pressing = np.zeros(9)
    pressing[[6, 8]] = -4.0
    vel = {name: (pressing if "plate" in name else moving) for name in plants}
    for _ in range(200):
        plants["pressed on a plate"].step(0.002, pressing, 0.0, (True,) * 4)
    assert plants["pressed on a plate"].sim_contacts(), "expected contact with the plate"
    times: dict[str, list[float]] = {name: [] for name in plants}
    for _ in range(400):
        for name, plant in plants.items():
            t0 = time.perf_counter()
            plant.step(0.002, vel[name], 0.0, (True,) * 4)
            times[name].append(time.perf_counter() - t0)
    free_us = 1e6 * float(np.median(times["free (no scene, no gravity)"]))
    for name, ts in times.items():
        us = 1e6 * float(np.median(ts))
        print(
            f"plant step ({name}): median {us:.0f} us ({us / free_us:.2f}x the free plant, "
            f"{us / base:.0f}x solve)"
        )
    plate = plants["pressed on a plate"]
    print(f"  plate: {len(plate.sim_contacts())} contacts at the end")
    print(f"load average at the end {os.getloadavg()}")


if __name__ == "__main__":
    main()
