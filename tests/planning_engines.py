"""Engines for the planner tests: the shipped scenes and an open one where views need motion."""

from __future__ import annotations

import tomllib

from ppcm_gui.core.resources import resource_path
from ppcm_gui.planning.engine_model import ConsoleEngine


def open_engine() -> ConsoleEngine:
    """A roomy two-row engine (casing 120 mm, hub 30 mm, port tilted 30 deg forward, 100 mm
    insertion tube): a view of the forward row needs the feed, the middle and a distal bend."""
    with open(resource_path("scenes", "compressor.toml"), "rb") as f:
        d = tomllib.load(f)
    d["engine"].update(
        casing_radius_mm=120.0, hub_radius_mm=30.0, hub_start_mm=-150.0, hub_end_mm=150.0
    )
    d["port"].update(diameter_mm=12.0, standoff_mm=100.0, tilt_deg=-30.0)
    d["stage"] = d["stage"][1:3]
    for st, (axial, n) in zip(d["stage"], [(-60.0, 24), (80.0, 26)], strict=True):
        st.update(
            axial_mm=axial, blade_count=n, hub_radius_mm=30.0, tip_radius_mm=110.0, chord_mm=20.0
        )
        st.pop("passage_gap_mm", None)
    d["name"] = "open test engine"
    return ConsoleEngine.from_dict(d)
