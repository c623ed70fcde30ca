"""Plant step with contact and gravity (issue 14 target: < 0.5 ms median), fast paths on and off.

Interleaved step by step in one process so the load hits every plant alike: the free plant (no
scene, no gravity: elastic energy only) is the baseline; the turbine scene (gravity + contact
broad phase, a tube running close to the port bore) with tendons moving; pressed on a plate
(contact + gravity every step). Each scene runs twice: with the fast paths of
``devices/sim/contact.py`` (memo of the line search's trial, one query per candidate set, the
bound's per-sample weights, the section frames, the scalar query) and with them off (the
previous formulation: ``ReferenceExternalLoads`` on the frames of all 28 segments and
``ReferenceElasticModel``, the elastic model in numpy; the plant's bookkeeping is shared).
The thread CPU time (a mean: the clock ticks coarsely) is less sensitive to the load than
the wall time, not immune to it. Say the load with every figure:

    PYTHONPATH=. .venv/bin/python benchmarks/bench_plant_contact.py [--steps 400]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from ppcm_gui.core.config import load_config
from ppcm_gui.devices.sim.contact import ReferenceExternalLoads
from ppcm_gui.devices.sim.elastic_reference import ReferenceElasticModel
from ppcm_gui.devices.sim.fixtures import wall_scene
from ppcm_gui.devices.sim.plant import Plant
from ppcm_gui.devices.sim.scene import Scene

PLATE = wall_scene(gravity_m_s2=9.81)


_Reference = ReferenceExternalLoads  # the fast paths off


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=400)
    args = parser.parse_args()
    print(f"load average at the start {os.getloadavg()}")
    cfg = load_config(use_user_file=False)
    free_cfg = load_config(use_user_file=False, overrides={"sim": {"gravity_m_s2": 0.0}})
    plants = {"free": Plant(free_cfg)}
    for name, scene in (("turbine", "turbine"), ("plate", None)):
        for variant in ("fast", "reference"):
            plant = Plant(cfg, scene=Scene.load(scene) if scene else Scene.from_dict(PLATE))
            if variant == "reference":
                plant.model.external.__class__ = _Reference
                plant.model.__class__ = ReferenceElasticModel
            plants[f"{name} {variant}"] = plant
    moving = np.zeros(9)
    moving[[6, 8]] = -2.0
    pressing = np.zeros(9)
    pressing[[6, 8]] = -4.0
    vel = {name: (pressing if "plate" in name else moving) for name in plants}
    for name in ("plate fast", "plate reference"):
        for _ in range(200):
            plants[name].step(0.002, pressing, 0.0, (True,) * 4)
        assert plants[name].sim_contacts(), "expected contact with the plate"
    times: dict[str, list[float]] = {name: [] for name in plants}
    cpu: dict[str, list[float]] = {name: [] for name in plants}
    for _ in range(args.steps):
        for name, plant in plants.items():
            c0 = time.thread_time()
            t0 = time.perf_counter()
            plant.step(0.002, vel[name], 0.0, (True,) * 4)
            times[name].append(time.perf_counter() - t0)
            cpu[name].append(time.thread_time() - c0)
    med = {name: 1e6 * float(np.median(ts)) for name, ts in times.items()}
    med_cpu = {name: 1e6 * float(np.mean(ts)) for name, ts in cpu.items()}
    for name, us in med.items():
        ref = name.replace("fast", "reference")
        vs = f", {med[ref] / us:.2f}x faster than the reference" if "fast" in name else ""
        print(
            f"plant step {name:18s}: median {us:6.0f} us ({us / med['free']:.2f}x free{vs}); "
            f"mean thread CPU {med_cpu[name]:6.0f} us"
        )
    diff = np.abs(
        plants["turbine fast"].sim_curvature_vectors()
        - plants["turbine reference"].sim_curvature_vectors()
    ).max()
    diff_p = np.abs(
        plants["plate fast"].sim_curvature_vectors()
        - plants["plate reference"].sim_curvature_vectors()
    ).max()
    print(
        f"fast vs reference, largest curvature difference: turbine {diff:.1e}, plate {diff_p:.1e}"
    )
    print(f"plate: {len(plants['plate fast'].sim_contacts())} contacts at the end")
    print(f"load average at the end {os.getloadavg()}")


if __name__ == "__main__":
    main()
