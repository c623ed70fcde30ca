"""The plant's energy minimum keeps pressing into metal instead of freezing at first touch.

A Newton step planned while the tube is just clear of a blade knows nothing of the contact
stiffness and can be ~1e4 times too long; the line search used to give up after ten halvings
and call that converged, so the plant froze at a gap of ~0 with the tendons' pull unbalanced
(no contact force, tensions rising). Independent check: the energy's gradient at the settled
state (the equilibrium condition itself) and the ground-truth contact.
"""

from __future__ import annotations

import tomllib

import numpy as np
from faults.contact_rows import SCENE_TOML

from ppcm_gui.core.config import load_config
from ppcm_gui.devices.sim.plant import Plant
from ppcm_gui.devices.sim.scene import Scene

CFG = load_config(use_user_file=False, overrides={"sim": {"tension_noise_std_n": 0.0}})


def test_reeling_a_section_into_a_blade_presses_in_and_stays_in_equilibrium():
    plant = Plant(CFG, scene=Scene.from_dict(tomllib.loads(SCENE_TOML)))
    toward_row = int(np.argmax(plant.geom.hole_dirs[3:6, 0])) + 3  # middle tendon facing +x
    vel = np.zeros(9)
    vel[toward_row] = -3.0  # reel it in: the middle section bends toward the blade row
    assert plant.sim_clearance().gap_mm > 4.0
    for _ in range(1000):
        plant.step(0.002, vel, 0.0, (True,) * 4)
    for _ in range(100):  # motors stopped: the plant settles
        plant.step(0.002, np.zeros(9), 0.0, (True,) * 4)
    contacts = plant.sim_contacts()
    assert contacts, "the tube must press on the blade, not hover at a gap of ~0"
    assert all(c.kind == "blade" and 0.0 < c.depth_mm < 0.3 for c in contacts)
    grad = plant.model.evaluate(plant.sim_curvature_vectors().ravel()).grad
    # equilibrium: the stuck plant had |dE/du| > 1e3 N mm here
    assert np.abs(grad).max() < 1.0
