"""The simulator's aeroengine: the engine model plus what only a simulator has.

The geometry (casing, hub drum, blade rows, the port and the base frame) is the Qt-free
:class:`ppcm_gui.engine.EngineModel`, the same one the console loads on hardware; the scene adds
the seeded surface defects and finish the endoscope renders, the ray query the camera uses, and
the physics switches of the ``[sim]`` table (gravity, contact stiffness). Its clearance and
contact queries are the engine's (``ppcm_gui.engine.clearance``). Frames: see
``ppcm_gui/engine/model.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ppcm_gui.engine.clearance import Contact, blade_pairs, check_points, surface_distances
from ppcm_gui.engine.clearance import clearance as engine_clearance
from ppcm_gui.engine.clearance import contacts as engine_contacts
from ppcm_gui.engine.loader import (
    SIMULATOR_TABLES,
    choice,
    engine_kwargs,
    integer,
    no_unknown,
    number,
    read_toml,
)
from ppcm_gui.engine.model import STAGE_KINDS, BladeArrays, EngineError, EngineModel, Port, Stage

DEFECT_KINDS = ("nick", "crack", "burn", "coating_loss")
FINISHES = ("titanium", "nickel")  # compressor-like grey / turbine-like heat-tinted
SceneError = EngineError  # one error type for engine and scene files
_SURFACE_KEYS = {"seed", "defect_count", "finish"}
_DEFECT_KEYS = {"kind", "stage", "blade", "span", "chord", "size_mm"}
_SIM_KEYS = {"gravity_m_s2", "contact_stiffness_n_per_mm"}
DEFAULT_CONTACT_STIFFNESS_N_PER_MM = 200.0  # [assumption] 0.1 mm deep at 20 N

__all__ = [
    "DEFECT_KINDS",
    "FINISHES",
    "STAGE_KINDS",
    "BladeArrays",
    "Contact",
    "Defect",
    "Port",
    "RayHit",
    "Scene",
    "SceneError",
    "Stage",
]


@dataclass(frozen=True, slots=True)
class Defect:
    """A ground-truth defect: where it is on which blade, and its centre in the base frame."""

    id: int
    kind: str  # one of DEFECT_KINDS
    stage: int  # index into Scene.stages
    blade: int  # 0 .. blade_count-1
    span: float  # 0 at the hub (root) .. 1 at the tip
    chord: float  # 0 at the leading edge .. 1 at the trailing edge
    size_mm: float
    position: np.ndarray  # (3,) base frame


class RayHit(NamedTuple):
    stage: int
    blade: int
    point: np.ndarray  # (3,) base frame
    distance: float  # along the (normalised) ray, mm


class Scene(EngineModel):
    """The engine model with defects, finish, physics switches and the camera's ray query."""

    def __init__(
        self,
        *,
        name: str,
        casing_radius_mm: float,
        hub_radius_mm: float,
        hub_extent_mm: tuple[float, float],
        port: Port,
        stages: list[Stage],
        seed: int = 0,
        finish: str = FINISHES[0],
        defect_count: int = 0,
        explicit_defects: list[dict[str, Any]] | None = None,
        description: str = "",
        gravity_m_s2: float = 0.0,
        contact_stiffness_n_per_mm: float = DEFAULT_CONTACT_STIFFNESS_N_PER_MM,
    ) -> None:
        super().__init__(
            name=name,
            casing_radius_mm=casing_radius_mm,
            hub_radius_mm=hub_radius_mm,
            hub_extent_mm=hub_extent_mm,
            port=port,
            stages=stages,
            description=description,
        )
        self.seed = seed
        self.finish = finish
        self.gravity_m_s2 = gravity_m_s2
        self.contact_stiffness_n_per_mm = contact_stiffness_n_per_mm
        self.defects = self._make_defects(defect_count, explicit_defects or [])

    # ----------------------------------------------------------------- loading

    @classmethod
    def load(cls, name_or_path: str | Path) -> Scene:
        """A built-in scene by name (``"compressor"``, ``"turbine"``) or a TOML file path."""
        p, data = read_toml(name_or_path, "scene")
        try:
            return cls.from_dict(data)
        except EngineError as exc:
            raise SceneError(f"{p}: {exc}") from None

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Scene:
        """Validate a nested dict (as read from TOML); errors name key, value and range."""
        kwargs = engine_kwargs(data, SIMULATOR_TABLES)
        surf = data.get("surface", {})
        if not isinstance(surf, dict):
            raise SceneError(f"surface = {surf!r}: expected a table")
        no_unknown(surf, "surface", _SURFACE_KEYS)
        sim = data.get("sim", {})
        if not isinstance(sim, dict):
            raise SceneError(f"sim = {sim!r}: expected a table")
        no_unknown(sim, "sim", _SIM_KEYS)
        raw_def = data.get("defect", [])
        if not isinstance(raw_def, list):
            raise SceneError(f"defect = {raw_def!r}: expected [[defect]] tables")
        return cls(
            **kwargs,
            seed=integer(surf, "seed", "surface", 0, 2**31 - 1) if "seed" in surf else 0,
            finish=choice(surf, "finish", "surface", FINISHES) if "finish" in surf else FINISHES[0],
            defect_count=(
                integer(surf, "defect_count", "surface", 0, 1000) if "defect_count" in surf else 0
            ),
            explicit_defects=raw_def,
            gravity_m_s2=(
                number(sim, "gravity_m_s2", "sim", 0.0, 20.0) if "gravity_m_s2" in sim else 0.0
            ),
            contact_stiffness_n_per_mm=(
                number(sim, "contact_stiffness_n_per_mm", "sim", 1.0, 1e5)
                if "contact_stiffness_n_per_mm" in sim
                else DEFAULT_CONTACT_STIFFNESS_N_PER_MM
            ),
        )

    # ----------------------------------------------------------------- defects

    def _make_defects(self, count: int, explicit: list[dict[str, Any]]) -> tuple[Defect, ...]:
        out: list[Defect] = []
        for i, d in enumerate(explicit):
            w = f"defect[{i}]"
            if not isinstance(d, dict):
                raise EngineError(f"{w} = {d!r}: expected a table")
            no_unknown(d, w, _DEFECT_KEYS)
            si = integer(d, "stage", w, 0, len(self.stages) - 1)
            bi = integer(d, "blade", w, 0, self.stages[si].blade_count - 1)
            out.append(
                self._defect(
                    len(out),
                    choice(d, "kind", w, DEFECT_KINDS),
                    si,
                    bi,
                    number(d, "span", w, 0.0, 1.0),
                    number(d, "chord", w, 0.0, 1.0),
                    number(d, "size_mm", w, 0.05, 50.0),
                )
            )
        rng = np.random.default_rng([self.seed, 0xDEF])
        for _ in range(count):
            kind = DEFECT_KINDS[int(rng.integers(len(DEFECT_KINDS)))]
            si = int(rng.integers(len(self.stages)))
            st = self.stages[si]
            bi = int(rng.integers(st.blade_count))
            if kind == "nick":  # foreign-object damage sits on the leading edge
                span, chord, size = rng.uniform(0.25, 0.95), 0.0, rng.uniform(0.4, 1.2)
            elif kind == "crack":  # cracks start at an edge or the tip
                span, chord = rng.uniform(0.6, 0.95), float(rng.choice([0.03, 0.97]))
                size = rng.uniform(0.15, 0.35) * st.chord_mm
            elif kind == "burn":
                span, chord, size = rng.uniform(0.3, 0.9), rng.uniform(0.2, 0.8), rng.uniform(1, 3)
            else:
                span, chord, size = rng.uniform(0.2, 0.9), rng.uniform(0.2, 0.8), rng.uniform(1, 4)
            size = min(size, 0.45 * st.chord_mm, 0.45 * st.span_mm)
            out.append(self._defect(len(out), kind, si, bi, span, chord, size))
        return tuple(out)

    def _defect(
        self, i: int, kind: str, si: int, bi: int, span: float, chord: float, size: float
    ) -> Defect:
        pos = self.blade_point(si, bi, float(span), float(chord))
        pos.setflags(write=False)
        return Defect(i, kind, si, bi, float(span), float(chord), float(size), pos)

    # ----------------------------------------------------------------- ray query

    def blade_at_ray(self, origin: np.ndarray, direction: np.ndarray) -> RayHit | None:
        """The first blade a ray hits (stage, blade, base-frame point, distance), or None.

        None also when the hub or the casing is nearer along the ray (the camera looks at them).
        """
        o = self.to_engine(np.asarray(origin, dtype=float).reshape(3))
        d = self._R @ np.asarray(direction, dtype=float).reshape(3)
        nd = np.linalg.norm(d)
        if not nd > 0:
            raise ValueError(f"direction = {direction!r}: must be a non-zero vector")
        d = d / nd
        t, k = self.ray_blades(o, d)
        if k < 0:
            return None
        if self._ray_surfaces(o, d) < t:
            return None
        b = self.blades
        return RayHit(int(b.stage[k]), int(b.index[k]), self.to_base(o + t * d), float(t))

    def _ray_surfaces(self, o: np.ndarray, d: np.ndarray) -> float:
        """Distance to the nearest hub or casing hit (casing inside the port hole excluded)."""
        best = math.inf
        a = d[1] ** 2 + d[2] ** 2
        if a < 1e-15:
            return best
        bq = o[1] * d[1] + o[2] * d[2]
        c0 = o[1] ** 2 + o[2] ** 2
        rh = self.hub_radius_mm
        disc = bq * bq - a * (c0 - rh * rh)
        if rh > 0 and disc >= 0 and c0 > rh * rh:
            t = (-bq - math.sqrt(disc)) / a
            x = o[0] + t * d[0]
            if t > 0 and self.hub_extent_mm[0] <= x <= self.hub_extent_mm[1]:
                best = t
        rc = self.casing_radius_mm
        disc = bq * bq - a * (c0 - rc * rc)
        if disc >= 0:
            for t in ((-bq + math.sqrt(disc)) / a, (-bq - math.sqrt(disc)) / a):
                if 1e-9 < t < best and not self.in_port_hole(o + t * d):
                    best = t
        return best

    # ----------------------------------------------------------------- distance queries

    def clearance(self, points: np.ndarray, radius_mm: float) -> float:
        """Minimum gap (mm) between spheres of ``radius_mm`` at ``points`` (base frame) and the
        blades, casing and hub; negative = contact (``ppcm_gui.engine.clearance``)."""
        return engine_clearance(self, points, radius_mm)

    # Private names kept for ``planning/engine_model.py`` (view14), which called them before
    # the queries moved to ``ppcm_gui.engine.clearance``; new code uses that module directly.
    def _points(self, points: np.ndarray, radius_mm: float) -> np.ndarray:
        return self.to_engine(check_points(points, radius_mm))

    def _surface_distances(self, pe: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return surface_distances(self, pe)

    def _blade_pairs(
        self, pe: np.ndarray, rho: np.ndarray, cutoff: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Point indices, flat blade indices, distances, nearest mid-plane points (engine)."""
        return blade_pairs(self, pe, rho, cutoff)

    def contacts(self, points: np.ndarray, radius_mm: float) -> list[Contact]:
        """Every (point, object) pair closer than ``radius_mm``, most penetrating first."""
        return engine_contacts(self, points, radius_mm)
