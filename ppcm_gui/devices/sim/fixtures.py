"""Small scenes for tests and benchmarks: a flat plate beside the port.

A radial port at the top of a big casing, no hub, one flat radial blade 5 deg round from the
port toward +Z_E (the base frame's +y): the straight robot clears it by ~0.7 mm at its lowest,
and bending toward +y presses the robot's side into the plate. One definition, so the contact
tests and the plant and clearance benchmarks measure the same geometry.
"""

from __future__ import annotations

import copy
from typing import Any


def wall_scene(gravity_m_s2: float | None = None) -> dict[str, Any]:
    """The plate scene as a ``Scene.from_dict`` mapping; gravity off unless given."""
    scene: dict[str, Any] = copy.deepcopy(_WALL)
    if gravity_m_s2 is not None:
        scene["sim"] = {"gravity_m_s2": float(gravity_m_s2)}
    return scene


_WALL: dict[str, Any] = {
    "name": "wall",
    "engine": {
        "casing_radius_mm": 200.0,
        "hub_radius_mm": 0.0,
        "hub_start_mm": 0.0,
        "hub_end_mm": 0.0,
    },
    "port": {"axial_mm": 0.0, "angle_deg": 0.0, "tilt_deg": 0.0, "diameter_mm": 10.0},
    "stage": [
        {
            "name": "W",
            "kind": "rotor",
            "axial_mm": 0.0,
            "blade_count": 1,
            "hub_radius_mm": 60.0,
            "tip_radius_mm": 190.0,
            "chord_mm": 60.0,
            "stagger_deg": 0.0,
            "thickness_mm": 1.0,
            "clocking_deg": 5.0,
        }
    ],
}
