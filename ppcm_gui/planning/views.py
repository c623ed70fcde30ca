"""Views the operator can ask for, and the geometry the planner needs to reach them.

A view is a blade of a stage seen from one side of its row: ``"fore"`` (upstream, the leading
edges) or ``"aft"`` (downstream, the trailing edges). Rows between the port and that side must
be crossed through the gap between two neighbouring blades; a row whose gap normal to the blades
(pitch x cos(stagger) - thickness) is narrower than the guide disks plus twice the margin is
refused with that reason. Engine-frame geometry: ``X_E`` the engine axis (aft), radius and
angle about it (see devices/sim/scene.py for the frames).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from ppcm_gui.engine.model import Stage
    from ppcm_gui.planning.engine_model import ConsoleEngine

SIDES = ("fore", "aft")


class PlanRefused(ValueError):
    """The planner will not plan this view; the message says why (a row, a reach, a margin)."""


@dataclass(frozen=True, slots=True)
class ViewTarget:
    stage: int
    blade: int
    side: str  # "fore" | "aft"
    span: float = 0.6  # 0 hub .. 1 tip: where on the blade edge the camera looks
    distance_mm: float = 10.0  # camera to the viewed point (preferred)

    def check(self, engine: ConsoleEngine) -> None:
        n = len(engine.stages)
        if not 0 <= self.stage < n:
            raise PlanRefused(f"stage = {self.stage}: out of range, allowed [0, {n - 1}]")
        count = engine.stages[self.stage].blade_count
        if not 0 <= self.blade < count:
            raise PlanRefused(
                f"blade = {self.blade}: out of range for stage {engine.stages[self.stage].name}, "
                f"allowed [0, {count - 1}]"
            )
        if self.side not in SIDES:
            raise PlanRefused(f"side = {self.side!r}: expected one of {', '.join(SIDES)}")
        if not 0.0 <= self.span <= 1.0:
            raise PlanRefused(f"span = {self.span!r}: out of range, allowed [0, 1]")
        if not 3.0 <= self.distance_mm <= 60.0:
            raise PlanRefused(f"distance_mm = {self.distance_mm!r}: out of range, allowed [3, 60]")


@dataclass(frozen=True, slots=True)
class Crossing:
    """Where the distal section passes a row: the gap centre and the channel direction (base)."""

    stage: int
    name: str
    point: np.ndarray  # (3,) gap centre, base frame
    direction: np.ndarray  # (3,) unit, along the channel toward the view's side
    gap_mm: float  # normal gap at that radius
    # The gap's mid-plane (the plate halfway between the two blades) holds ``direction`` and the
    # radial: a distal curving within it keeps the full half gap to both blades, so only the
    # off-plane offset and heading are tight; the radial is free between hub and casing.
    normal: np.ndarray = field(default_factory=lambda: np.zeros(3))  # (3,) unit, base frame
    radial: np.ndarray = field(default_factory=lambda: np.zeros(3))  # (3,) unit e_r, base frame


@dataclass(frozen=True, slots=True)
class ViewGeometry:
    point: np.ndarray  # (3,) the viewed point on the blade edge, base frame
    # The point a view ray aims at to test what it meets: a hair (1e-4 chord) inside the edge
    # (a ray at the plate's very edge meets it or not by rounding).
    aim: np.ndarray
    approach: np.ndarray  # (3,) unit, from the camera toward the point (preferred)
    crossings: tuple[Crossing, ...]
    label: str


def _blade_angle(stage: Stage, blade: int) -> float:
    return math.radians(stage.clocking_deg) + 2.0 * math.pi * blade / stage.blade_count


def view_geometry(
    engine: ConsoleEngine, target: ViewTarget, disk_mm: float, margin_mm: float
) -> ViewGeometry:
    """Viewed point, preferred approach and the rows to cross; PlanRefused if one is too tight."""
    target.check(engine)
    st = engine.stages[target.stage]
    point = engine.blade_point(
        target.stage, target.blade, target.span, 0.0 if target.side == "fore" else 1.0
    )
    pe = engine.to_engine(point)
    port_x = engine.scene.port.axial_mm
    edge_x = float(pe[0])
    # Camera side of the row: upstream (smaller X_E) for "fore".
    cam_x = edge_x - target.distance_mm if target.side == "fore" else edge_x + target.distance_mm
    axis = engine.engine_axis
    approach = axis if target.side == "fore" else -axis
    lo, hi = sorted((port_x, cam_x))
    crossings = []
    for i, row in enumerate(engine.stages):
        if not lo < row.axial_mm < hi:  # the viewed row too, when the view is on its far side
            continue
        crossings.append(_crossing(engine, i, row, target, st, cam_x > port_x, disk_mm, margin_mm))
    crossings.sort(key=lambda c: abs(float(engine.to_engine(c.point)[0]) - port_x))
    label = f"{st.name} blade {target.blade}, {target.side} side"
    aim = engine.blade_point(
        target.stage, target.blade, target.span, 1e-4 if target.side == "fore" else 1.0 - 1e-4
    )
    return ViewGeometry(point, aim, approach, tuple(crossings), label)


def _crossing(
    engine: ConsoleEngine,
    i: int,
    row: Stage,
    target: ViewTarget,
    st: Stage,
    aftward: bool,
    disk_mm: float,
    margin_mm: float,
) -> Crossing:
    from ppcm_gui.engine.passage import row_passage
    from ppcm_gui.planning.engine_model import row_gap_mm

    # The engine model's verdict (gap at r = tip - D, the tube tucked under the blade tips);
    # its margin is the total slack gap - D, ours is per side, hence 2 x margin.
    need = disk_mm + 2.0 * margin_mm
    verdict = row_passage(engine.scene, i, disk_mm, 2.0 * margin_mm)
    if not verdict.passable:
        raise PlanRefused(
            f"{target_label(st, target)}: row {row.name} must be crossed but is impassable: "
            f"{verdict.reason} (the planner keeps {margin_mm:g} mm on each side)"
        )
    # The widest gap that keeps the tube under the blade tips (the gap grows with the radius).
    radius = row.tip_radius_mm - 0.5 * need
    g = math.radians(row.stagger_deg)
    sign = 1.0 if row.kind == "rotor" else -1.0
    ex = np.array([1.0, 0.0, 0.0])
    pitch = 2.0 * math.pi / row.blade_count
    edge = 0.0 if target.side == "fore" else 1.0
    view_e = engine.to_engine(engine.blade_point(target.stage, target.blade, target.span, edge))
    best: tuple[float, np.ndarray, np.ndarray, np.ndarray] | None = None
    # The gap whose channel line (through the gap centre, along the chord toward the view) passes
    # nearest where the camera would be, ``distance_mm`` before the viewed edge along the
    # channel: after the crossing the camera looks along it.
    theta_t = _blade_angle(st, target.blade)
    k0 = math.floor((theta_t - math.radians(row.clocking_deg)) / pitch)
    for k in range(k0 - 3, k0 + 4):
        theta = math.radians(row.clocking_deg) + (k + 0.5) * pitch
        er = np.array([0.0, math.cos(theta), math.sin(theta)])
        et = np.array([0.0, -math.sin(theta), math.cos(theta)])
        chord = math.cos(g) * ex + sign * math.sin(g) * et
        if not aftward:
            chord = -chord
        centre_e = row.axial_mm * ex + radius * er
        rel = view_e - target.distance_mm * chord - centre_e  # the camera, looking along it
        off = float(np.linalg.norm(rel - (rel @ chord) * chord))
        if best is None or off < best[0]:
            best = (off, centre_e, chord, er)
    assert best is not None
    _, centre_e, chord, er = best
    point = engine.to_base(centre_e)
    direction = engine.to_base(centre_e + chord) - point
    radial = engine.to_base(centre_e + er) - point
    normal = np.cross(radial, direction)
    return Crossing(
        i,
        row.name,
        point,
        direction / np.linalg.norm(direction),
        row_gap_mm(row, radius),
        normal / np.linalg.norm(normal),
        radial / np.linalg.norm(radial),
    )


def target_label(st: Stage, target: ViewTarget) -> str:
    return f"{st.name} blade {target.blade}, {target.side} side"
