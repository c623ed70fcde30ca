"""The engine model on the console side: clearance per point, rays, row gaps, display meshes.

The widgets and the planner get this object, never ``devices``: it wraps a
:class:`ppcm_gui.engine.EngineModel` (the parametric stages, blade counts, stagger, chord, radii
and port of an engine-model file; on the simulator the same file as the scene). Every query is
in the robot's base (port) frame.

Why per point: ``engine.clearance`` returns the minimum over all points, but the 3-D view colours
the backbone by proximity and the planner needs the worst point per configuration of a whole
batch, so :meth:`ConsoleEngine.point_clearance` keeps the per-point minimum of the same exact
distances (``engine.clearance.surface_distances`` / ``blade_pairs``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ppcm_gui.engine import EngineModel, engine_from_dict, load_engine
from ppcm_gui.engine.clearance import blade_pairs, check_points, nearest, surface_distances
from ppcm_gui.engine.clearance import clearance as engine_clearance
from ppcm_gui.engine.model import Stage

#: Per-point clearance is exact below this distance (mm) and reported as this value above it.
CUTOFF_MM = 50.0


class RayHit(NamedTuple):
    stage: int
    blade: int
    point: np.ndarray  # (3,) base frame
    distance: float


@dataclass(frozen=True, slots=True)
class Mesh:
    """Triangles in the base frame: ``vertices`` (V, 3), ``faces`` (F, 3) int."""

    name: str
    kind: str  # "blades", "casing", "hub", "port"
    vertices: np.ndarray
    faces: np.ndarray


@dataclass(frozen=True, slots=True)
class RowGap:
    """Free passage between two neighbouring blades of a row, normal to the blades."""

    stage: int
    name: str
    gap_mid_mm: float  # at mid-span
    gap_tip_mm: float  # at the tip radius
    required_mm: float  # disk diameter + 2 margins

    @property
    def passable(self) -> bool:
        return self.best_mm >= self.required_mm

    @property
    def best_mm(self) -> float:
        return max(self.gap_mid_mm, self.gap_tip_mm)

    def reason(self) -> str:
        verdict = "passable" if self.passable else "impassable"
        return (
            f"row {self.name} is {verdict}: gap normal to the blades {self.gap_mid_mm:.2f} mm at "
            f"mid-span, {self.gap_tip_mm:.2f} mm at the tip (pitch x cos(stagger) - thickness); "
            f"needed {self.required_mm:.2f} mm (disk diameter + 2 x margin)"
        )


def row_gap_mm(stage: Stage, radius_mm: float) -> float:
    """pitch x cos(stagger) - thickness at ``radius_mm`` (flat plates, exact normal gap)."""
    pitch = 2.0 * math.pi * radius_mm / stage.blade_count
    return float(pitch * math.cos(math.radians(stage.stagger_deg)) - stage.thickness_mm)


class ConsoleEngine:
    """Console-side facade of an engine model (clearance, rays, gaps, meshes), base frame."""

    def __init__(self, model: EngineModel) -> None:
        self.scene = model  # the engine model (on the simulator: the scene's geometry)
        self.name = model.name

    @classmethod
    def load(cls, name_or_path: str | Path) -> ConsoleEngine:
        return cls(load_engine(name_or_path))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ConsoleEngine:
        return cls(engine_from_dict(data))

    # ------------------------------------------------------------------ geometry facts

    @property
    def stages(self) -> tuple[Stage, ...]:
        return self.scene.stages

    @property
    def bore_depth_mm(self) -> float:
        """Length of the insertion tube / port bore along the port axis from the robot base."""
        return float(self.scene.port.standoff_mm)

    @property
    def engine_axis(self) -> np.ndarray:
        return self.scene.engine_axis

    def to_engine(self, points: np.ndarray) -> np.ndarray:
        return self.scene.to_engine(points)

    def to_base(self, points_e: np.ndarray) -> np.ndarray:
        return self.scene.to_base(points_e)

    def blade_point(self, stage: int, blade: int, span: float, chord: float) -> np.ndarray:
        return self.scene.blade_point(stage, blade, span, chord)

    def blade_at_ray(self, origin: np.ndarray, direction: np.ndarray) -> RayHit | None:
        """The first blade a ray meets (None when the hub, the casing or nothing is first)."""
        m = self.scene
        o = m.to_engine(np.asarray(origin, dtype=float).reshape(3))
        d = m._R @ np.asarray(direction, dtype=float).reshape(3)
        d = d / np.linalg.norm(d)
        tk, k = m.ray_blades(o, d)
        if k < 0:
            return None
        b = m.blades
        # Nearer metal along the ray (hub, casing): sample it with the exact distances.
        steps = np.linspace(0.0, tk, max(2, math.ceil(tk / 0.5)))
        pe = o + steps[:, None] * d
        d_cas, d_hub, _ = surface_distances(m, pe)
        if np.any(np.minimum(d_cas, d_hub)[1:] < 0.0):
            return None
        return RayHit(int(b.stage[k]), int(b.index[k]), m.to_base(o + tk * d), tk)

    def row_gaps(self, disk_diameter_mm: float, margin_mm: float) -> list[RowGap]:
        out = []
        for i, st in enumerate(self.scene.stages):
            mid = 0.5 * (st.hub_radius_mm + st.tip_radius_mm)
            out.append(
                RowGap(
                    i,
                    st.name,
                    row_gap_mm(st, mid),
                    row_gap_mm(st, st.tip_radius_mm),
                    disk_diameter_mm + 2.0 * margin_mm,
                )
            )
        return out

    # ------------------------------------------------------------------ clearance

    def point_clearance(
        self, points: np.ndarray, radius_mm: float, cutoff_mm: float = CUTOFF_MM
    ) -> np.ndarray:
        """(N,) gap of each sphere of ``radius_mm`` at ``points`` (N, 3) to the nearest metal.

        Negative = interpenetration. Exact up to ``cutoff_mm`` (surface distance); a point
        farther than that from all metal reports the cutoff minus the radius, a lower bound
        (enough for colours and margins; a small cutoff makes large batches cheap).
        """
        m = self.scene
        pe = m.to_engine(check_points(points, radius_mm))
        d_cas, d_hub, rho = surface_distances(m, pe)
        best = np.minimum(d_cas, d_hub)
        ip, _, d, _ = blade_pairs(m, pe, rho, cutoff_mm)
        per = np.minimum(best, cutoff_mm)
        if d.size:
            np.minimum.at(per, ip, d)
        gaps: np.ndarray = per - radius_mm
        return gaps

    def clearance(self, points: np.ndarray, radius_mm: float) -> float:
        """Minimum gap of all points (the engine model's own exact query)."""
        return engine_clearance(self.scene, points, radius_mm)

    def nearest_object(self, points: np.ndarray, radius_mm: float) -> str:
        """Name of the object nearest to the points ("R2 blade 3", "hub", "casing")."""
        n = nearest(self.scene, points, radius_mm)
        if n.kind == "blade" and n.stage is not None:
            return f"{self.scene.stages[n.stage].name} blade {n.blade}"
        return n.kind

    # ------------------------------------------------------------------ meshes

    def meshes(self, near_mm: float = 200.0, segments: int = 72) -> list[Mesh]:
        """Blades of the stages within ``near_mm`` of the port (axially), casing, hub, port bore."""
        s = self.scene
        port_x = s.port.axial_mm
        near = [i for i, st in enumerate(s.stages) if abs(st.axial_mm - port_x) <= near_mm]
        out = [self._stage_mesh(i) for i in near]
        xs = [s.stages[i].axial_mm for i in near] or [port_x]
        lo, hi = min(*xs, port_x) - 25.0, max(*xs, port_x) + 25.0
        out.append(_cylinder("casing", "casing", s.casing_radius_mm, lo, hi, segments, s))
        h0, h1 = s.hub_extent_mm
        h0, h1 = max(h0, lo), min(h1, hi)
        if s.hub_radius_mm > 0 and h1 > h0:
            out.append(_cylinder("hub", "hub", s.hub_radius_mm, h0, h1, segments, s))
        out.append(self._port_mesh(segments // 3))
        return out

    def _stage_mesh(self, si: int) -> Mesh:
        s = self.scene
        b = s.blades
        sl = s.stage_slice(si)
        c = b.center[sl]
        u = b.span_dir[sl] * b.half_span[sl, None]
        v = b.chord_dir[sl] * b.half_chord[sl, None]
        w = b.normal[sl] * b.half_thickness[sl, None]
        corners = []
        for su, sv, sw in _BOX_SIGNS:
            corners.append(c + su * u + sv * v + sw * w)
        verts = np.stack(corners, axis=1).reshape(-1, 3)  # (n*8, 3) engine frame
        n = c.shape[0]
        faces = (_BOX_FACES[None, :, :] + 8 * np.arange(n)[:, None, None]).reshape(-1, 3)
        return Mesh(s.stages[si].name, "blades", s.to_base(verts), faces.astype(np.int32))

    def _port_mesh(self, segments: int) -> Mesh:
        s = self.scene
        r = 0.5 * s.port.diameter_mm
        depth = s.port.standoff_mm
        a = np.linspace(0, 2 * math.pi, segments, endpoint=False)
        ring = np.stack([r * np.cos(a), r * np.sin(a), np.zeros_like(a)], axis=1)
        top, bottom = ring.copy(), ring.copy()
        bottom[:, 2] = depth
        verts = np.concatenate([top, bottom])
        return Mesh("port", "port", verts, _tube_faces(segments))


_BOX_SIGNS = [(su, sv, sw) for su in (-1, 1) for sv in (-1, 1) for sw in (-1, 1)]
# Corner index = 4*(su>0) + 2*(sv>0) + (sw>0); 6 faces x 2 triangles.
_BOX_FACES = np.array(
    [
        [0, 1, 3], [0, 3, 2],  # su = -1
        [4, 6, 7], [4, 7, 5],  # su = +1
        [0, 4, 5], [0, 5, 1],  # sv = -1
        [2, 3, 7], [2, 7, 6],  # sv = +1
        [0, 2, 6], [0, 6, 4],  # sw = -1
        [1, 5, 7], [1, 7, 3],  # sw = +1
    ]
)  # fmt: skip


def _tube_faces(n: int) -> np.ndarray:
    i = np.arange(n)
    j = (i + 1) % n
    return np.concatenate([np.stack([i, j, n + j], 1), np.stack([i, n + j, n + i], 1)]).astype(
        np.int32
    )


def _cylinder(
    name: str, kind: str, radius: float, x0: float, x1: float, n: int, scene: EngineModel
) -> Mesh:
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    ring = np.stack([np.zeros_like(a), radius * np.cos(a), radius * np.sin(a)], axis=1)
    r0, r1 = ring.copy(), ring.copy()
    r0[:, 0], r1[:, 0] = x0, x1
    verts = scene.to_base(np.concatenate([r0, r1]))
    return Mesh(name, kind, verts, _tube_faces(n))
