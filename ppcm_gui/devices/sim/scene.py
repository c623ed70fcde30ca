"""A small aeroengine as data: casing, hub drum, blade rows, a borescope port and seeded defects.

The scene is the simulator's ground truth for what the tip camera sees (``endoscope.py``) and for
where the manipulator touches metal (``clearance`` / ``contacts``). Everything public is expressed
in the robot's **base frame, which is the port frame**:

- origin at the port centre on the inner casing surface;
- ``z`` along the port's inward direction (the manipulator extends along +z when straight);
- ``x`` the engine axis (aft, downstream) projected onto the plane normal to ``z``;
- ``y = z × x`` (tangential, right-handed).

Internally geometry lives in the engine frame ``E``: ``X_E`` along the engine axis (aft),
``Y_E`` "up" (circumferential angle 0), angles measured from ``Y_E`` toward ``Z_E``.

Blades are flat rectangular plates: at blade angle ``θ`` the span runs along the radial direction
``e_r(θ)``, the chord along ``cos γ e_x ± sin γ e_θ(θ)`` (stagger ``γ``; ``+`` for rotors, ``-`` for
stators, so neighbouring rows lean opposite ways as in a real compressor). A flat plate keeps the
ray and distance queries exact and cheap; camber is left to the texture.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ppcm_gui.core.resources import resource_path

DEFECT_KINDS = ("nick", "crack", "burn", "coating_loss")
STAGE_KINDS = ("rotor", "stator")
FINISHES = ("titanium", "nickel")  # compressor-like grey / turbine-like heat-tinted


class SceneError(ValueError):
    """A scene file value is missing, unknown, of the wrong type or out of range."""


@dataclass(frozen=True, slots=True)
class Stage:
    """One blade row (engine frame values, mm and degrees)."""

    name: str
    kind: str  # "rotor" or "stator"
    axial_mm: float  # blade-row centre along the engine axis
    blade_count: int
    hub_radius_mm: float
    tip_radius_mm: float
    chord_mm: float
    stagger_deg: float
    thickness_mm: float
    clocking_deg: float  # circumferential angle of blade 0

    @property
    def span_mm(self) -> float:
        return self.tip_radius_mm - self.hub_radius_mm

    @property
    def stagger_sign(self) -> float:
        return 1.0 if self.kind == "rotor" else -1.0

    @property
    def axial_half_extent_mm(self) -> float:
        """Half the axial length of the row (chord projection plus half thickness)."""
        g = math.radians(self.stagger_deg)
        return 0.5 * self.chord_mm * abs(math.cos(g)) + 0.5 * self.thickness_mm * abs(math.sin(g))


@dataclass(frozen=True, slots=True)
class Port:
    axial_mm: float
    angle_deg: float  # circumferential position (0 = +Y_E, "top")
    tilt_deg: float  # inward direction tilted from the radial toward +X_E (aft)
    diameter_mm: float
    # The robot's base sits this far outside the inner casing surface, along the port axis: the
    # shortest manipulator (160 mm, Table II) does not fit in a small engine's annulus, so its
    # first part runs in an insertion guide tube through the port. 0 = base on the casing.
    standoff_mm: float = 0.0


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


@dataclass(frozen=True, slots=True)
class Contact:
    """One point closer than ``radius`` to one object. ``gap_mm`` < 0 means interpenetration."""

    point_index: int
    kind: str  # "blade", "casing" or "hub"
    stage: int | None
    blade: int | None
    gap_mm: float  # surface distance minus the backbone radius
    surface_point: np.ndarray  # (3,) nearest point of the object (blade: its mid-plane), base frame


@dataclass(frozen=True)
class BladeArrays:
    """All blades of all stages as flat arrays in the engine frame (for vectorised queries)."""

    stage: np.ndarray  # (B,) int
    index: np.ndarray  # (B,) int, blade index within its stage
    center: np.ndarray  # (B, 3) plate centre
    span_dir: np.ndarray  # (B, 3) unit, hub -> tip
    chord_dir: np.ndarray  # (B, 3) unit, leading -> trailing edge
    normal: np.ndarray  # (B, 3) unit, span_dir x chord_dir
    half_span: np.ndarray  # (B,)
    half_chord: np.ndarray  # (B,)
    half_thickness: np.ndarray  # (B,)

    def __len__(self) -> int:
        return len(self.stage)

    def corners(self) -> np.ndarray:
        """(B, 4, 3) plate corners: root-LE, tip-LE, tip-TE, root-TE."""
        s = self.span_dir * self.half_span[:, None]
        c = self.chord_dir * self.half_chord[:, None]
        return np.stack(
            [self.center - s - c, self.center + s - c, self.center + s + c, self.center - s + c],
            axis=1,
        )


# --------------------------------------------------------------------------- validation helpers


def _number(table: dict, key: str, where: str, lo: float, hi: float) -> float:
    if key not in table:
        raise SceneError(f"{where}.{key}: missing key")
    v = table[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise SceneError(f"{where}.{key} = {v!r}: expected a number in [{lo}, {hi}]")
    if not lo <= v <= hi:
        raise SceneError(f"{where}.{key} = {v!r}: out of range, allowed [{lo}, {hi}]")
    return float(v)


def _integer(table: dict, key: str, where: str, lo: int, hi: int) -> int:
    if key not in table:
        raise SceneError(f"{where}.{key}: missing key")
    v = table[key]
    if isinstance(v, bool) or not isinstance(v, int):
        raise SceneError(f"{where}.{key} = {v!r}: expected an integer in [{lo}, {hi}]")
    if not lo <= v <= hi:
        raise SceneError(f"{where}.{key} = {v!r}: out of range, allowed [{lo}, {hi}]")
    return v


def _choice(table: dict, key: str, where: str, allowed: tuple[str, ...]) -> str:
    if key not in table:
        raise SceneError(f"{where}.{key}: missing key")
    v = table[key]
    if v not in allowed:
        raise SceneError(f"{where}.{key} = {v!r}: expected one of {', '.join(allowed)}")
    return v


def _table(data: dict, key: str, where: str, allowed: set[str]) -> dict:
    t = data.get(key)
    if not isinstance(t, dict):
        raise SceneError(f"{where}{key}: missing or not a table (got {t!r})")
    _no_unknown(t, f"{where}{key}", allowed)
    return t


def _no_unknown(t: dict, where: str, allowed: set[str]) -> None:
    unknown = sorted(set(t) - allowed)
    if unknown:
        raise SceneError(
            f"{where}.{unknown[0]}: unknown key (value {t[unknown[0]]!r}); "
            f"allowed keys: {', '.join(sorted(allowed))}"
        )


_TOP_KEYS = {"name", "description", "engine", "port", "surface", "stage", "defect"}
_ENGINE_KEYS = {"casing_radius_mm", "hub_radius_mm", "hub_start_mm", "hub_end_mm"}
_PORT_KEYS = {"axial_mm", "angle_deg", "tilt_deg", "diameter_mm", "standoff_mm"}
_SURFACE_KEYS = {"seed", "defect_count", "finish"}
_STAGE_KEYS = {
    "name",
    "kind",
    "axial_mm",
    "blade_count",
    "hub_radius_mm",
    "tip_radius_mm",
    "chord_mm",
    "stagger_deg",
    "thickness_mm",
    "clocking_deg",
}
_DEFECT_KEYS = {"kind", "stage", "blade", "span", "chord", "size_mm"}


# --------------------------------------------------------------------------- the scene


class Scene:
    """The engine geometry with exact ray, distance and contact queries in the base (port) frame."""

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
        explicit_defects: list[dict] | None = None,
        description: str = "",
    ) -> None:
        self.name = name
        self.description = description
        self.casing_radius_mm = casing_radius_mm
        self.hub_radius_mm = hub_radius_mm
        self.hub_extent_mm = hub_extent_mm
        self.port = port
        self.stages = tuple(stages)
        self.seed = seed
        self.finish = finish
        self._check_geometry()
        self.T_engine_base = self._port_frame()  # base coords -> engine coords
        self.T_base_engine = np.linalg.inv(self.T_engine_base)
        self._R = self.T_engine_base[:3, :3].copy()
        self._t = self.T_engine_base[:3, 3].copy()
        self._t_port = self._t + self.port.standoff_mm * self._R[:, 2]  # port centre on the casing
        self.blades = self._build_blades()
        self._stage_slices = self._slices()
        self.defects = self._make_defects(defect_count, explicit_defects or [])

    # ----------------------------------------------------------------- loading

    @classmethod
    def load(cls, name_or_path: str | Path) -> Scene:
        """A built-in scene by name (``"compressor"``, ``"turbine"``) or a TOML file path."""
        p = Path(name_or_path)
        if p.suffix != ".toml" and p.parent == Path("."):
            try:
                p = resource_path("scenes", f"{name_or_path}.toml")
            except FileNotFoundError as exc:
                raise SceneError(
                    f"scene {name_or_path!r}: no such built-in scene (try 'compressor', "
                    "'turbine' or a path to a .toml file)"
                ) from exc
        try:
            with open(p, "rb") as f:
                data = tomllib.load(f)
        except tomllib.TOMLDecodeError as exc:
            raise SceneError(f"{p}: not valid TOML: {exc}") from exc
        except OSError as exc:
            raise SceneError(f"{p}: cannot be read: {exc}") from exc
        try:
            return cls.from_dict(data)
        except SceneError as exc:
            raise SceneError(f"{p}: {exc}") from None

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Scene:
        """Validate a nested dict (as read from TOML); errors name key, value and range."""
        _no_unknown(data, "<top level>", _TOP_KEYS)
        name = data.get("name", "scene")
        if not isinstance(name, str) or not name:
            raise SceneError(f"name = {name!r}: expected a non-empty string")
        eng = _table(data, "engine", "", _ENGINE_KEYS)
        rc = _number(eng, "casing_radius_mm", "engine", 5.0, 2000.0)
        rh = _number(eng, "hub_radius_mm", "engine", 0.0, rc)
        h0 = _number(eng, "hub_start_mm", "engine", -1e4, 1e4)
        h1 = _number(eng, "hub_end_mm", "engine", h0, 1e4)
        pt = _table(data, "port", "", _PORT_KEYS)
        port = Port(
            axial_mm=_number(pt, "axial_mm", "port", -1e4, 1e4),
            angle_deg=_number(pt, "angle_deg", "port", -360.0, 360.0),
            tilt_deg=_number(pt, "tilt_deg", "port", -75.0, 75.0),
            diameter_mm=_number(pt, "diameter_mm", "port", 1.0, rc),
            standoff_mm=_number(pt, "standoff_mm", "port", 0.0, 1000.0)
            if "standoff_mm" in pt
            else 0.0,
        )
        surf = data.get("surface", {})
        if not isinstance(surf, dict):
            raise SceneError(f"surface = {surf!r}: expected a table")
        _no_unknown(surf, "surface", _SURFACE_KEYS)
        seed = _integer(surf, "seed", "surface", 0, 2**31 - 1) if "seed" in surf else 0
        n_def = _integer(surf, "defect_count", "surface", 0, 1000) if "defect_count" in surf else 0
        finish = _choice(surf, "finish", "surface", FINISHES) if "finish" in surf else FINISHES[0]
        raw_stages = data.get("stage")
        if not isinstance(raw_stages, list) or not raw_stages:
            raise SceneError(f"stage = {raw_stages!r}: expected at least one [[stage]] table")
        stages = []
        for i, st in enumerate(raw_stages):
            w = f"stage[{i}]"
            if not isinstance(st, dict):
                raise SceneError(f"{w} = {st!r}: expected a table")
            _no_unknown(st, w, _STAGE_KEYS)
            sname = st.get("name", f"stage {i}")
            if not isinstance(sname, str) or not sname:
                raise SceneError(f"{w}.name = {sname!r}: expected a non-empty string")
            hub = _number(st, "hub_radius_mm", w, rh, rc)
            stages.append(
                Stage(
                    name=sname,
                    kind=_choice(st, "kind", w, STAGE_KINDS),
                    axial_mm=_number(st, "axial_mm", w, -1e4, 1e4),
                    blade_count=_integer(st, "blade_count", w, 1, 500),
                    hub_radius_mm=hub,
                    tip_radius_mm=_number(st, "tip_radius_mm", w, hub, rc),
                    chord_mm=_number(st, "chord_mm", w, 0.5, 500.0),
                    stagger_deg=_number(st, "stagger_deg", w, 0.0, 80.0),
                    thickness_mm=_number(st, "thickness_mm", w, 0.05, 20.0),
                    clocking_deg=(
                        _number(st, "clocking_deg", w, -360.0, 360.0)
                        if "clocking_deg" in st
                        else 0.0
                    ),
                )
            )
        raw_def = data.get("defect", [])
        if not isinstance(raw_def, list):
            raise SceneError(f"defect = {raw_def!r}: expected [[defect]] tables")
        return cls(
            name=name,
            description=str(data.get("description", "")),
            casing_radius_mm=rc,
            hub_radius_mm=rh,
            hub_extent_mm=(h0, h1),
            port=port,
            stages=stages,
            seed=seed,
            finish=finish,
            defect_count=n_def,
            explicit_defects=raw_def,
        )

    def _check_geometry(self) -> None:
        rc = self.casing_radius_mm
        for i, st in enumerate(self.stages):
            if st.tip_radius_mm <= st.hub_radius_mm:
                raise SceneError(
                    f"stage[{i}].tip_radius_mm = {st.tip_radius_mm}: must exceed "
                    f"hub_radius_mm = {st.hub_radius_mm}"
                )
            corner = math.hypot(
                st.tip_radius_mm, 0.5 * st.chord_mm * math.sin(math.radians(st.stagger_deg))
            )
            if corner + 0.5 * st.thickness_mm >= rc:
                allowed = math.sqrt(
                    max(
                        0.0,
                        (rc - 0.5 * st.thickness_mm) ** 2
                        - (0.5 * st.chord_mm * math.sin(math.radians(st.stagger_deg))) ** 2,
                    )
                )
                raise SceneError(
                    f"stage[{i}].tip_radius_mm = {st.tip_radius_mm}: blade tip corners reach "
                    f"radius {corner:.2f} mm, through the casing; allowed < {allowed:.2f}"
                )
        if self.port.diameter_mm >= 2 * rc:
            raise SceneError(f"port.diameter_mm = {self.port.diameter_mm}: allowed < {2 * rc}")

    def _port_frame(self) -> np.ndarray:
        """4x4 mapping base-frame coordinates to engine-frame coordinates."""
        psi = math.radians(self.port.angle_deg)
        tau = math.radians(self.port.tilt_deg)
        ex = np.array([1.0, 0.0, 0.0])
        er = np.array([0.0, math.cos(psi), math.sin(psi)])
        z = math.cos(tau) * (-er) + math.sin(tau) * ex
        x = ex - (ex @ z) * z
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        T = np.eye(4)
        T[:3, 0], T[:3, 1], T[:3, 2] = x, y, z
        T[:3, 3] = self.port.axial_mm * ex + self.casing_radius_mm * er - self.port.standoff_mm * z
        return T

    def _build_blades(self) -> BladeArrays:
        cols: dict[str, list] = {k: [] for k in ("st", "ix", "c", "u", "v", "hs", "hc", "ht")}
        for si, st in enumerate(self.stages):
            n = st.blade_count
            th = np.radians(st.clocking_deg + 360.0 * np.arange(n) / n)
            er = np.stack([np.zeros(n), np.cos(th), np.sin(th)], axis=1)
            et = np.stack([np.zeros(n), -np.sin(th), np.cos(th)], axis=1)
            g = math.radians(st.stagger_deg)
            ex = np.array([1.0, 0.0, 0.0])
            r_mid = 0.5 * (st.hub_radius_mm + st.tip_radius_mm)
            cols["st"].append(np.full(n, si))
            cols["ix"].append(np.arange(n))
            cols["c"].append(st.axial_mm * ex + r_mid * er)
            cols["u"].append(er)
            cols["v"].append(math.cos(g) * ex + st.stagger_sign * math.sin(g) * et)
            cols["hs"].append(np.full(n, 0.5 * st.span_mm))
            cols["hc"].append(np.full(n, 0.5 * st.chord_mm))
            cols["ht"].append(np.full(n, 0.5 * st.thickness_mm))
        cat = {k: np.concatenate(v) for k, v in cols.items()}
        u, v = cat["u"], cat["v"]
        return BladeArrays(
            stage=cat["st"].astype(np.int64),
            index=cat["ix"].astype(np.int64),
            center=cat["c"],
            span_dir=u,
            chord_dir=v,
            normal=np.cross(u, v),
            half_span=cat["hs"],
            half_chord=cat["hc"],
            half_thickness=cat["ht"],
        )

    def _slices(self) -> list[slice]:
        out, start = [], 0
        for st in self.stages:
            out.append(slice(start, start + st.blade_count))
            start += st.blade_count
        return out

    def blade_id(self, stage: int, blade: int) -> int:
        """Flat index into :attr:`blades` of blade ``blade`` of stage ``stage``."""
        if not 0 <= stage < len(self.stages):
            raise ValueError(f"stage = {stage}: out of range, allowed [0, {len(self.stages) - 1}]")
        n = self.stages[stage].blade_count
        if not 0 <= blade < n:
            raise ValueError(
                f"blade = {blade}: out of range for stage {stage}, allowed [0, {n - 1}]"
            )
        return self._stage_slices[stage].start + blade

    # ----------------------------------------------------------------- frames

    def to_engine(self, points: np.ndarray) -> np.ndarray:
        return np.asarray(points, dtype=float) @ self._R.T + self._t

    def to_base(self, points_e: np.ndarray) -> np.ndarray:
        return (np.asarray(points_e, dtype=float) - self._t) @ self._R

    @property
    def engine_axis(self) -> np.ndarray:
        """Unit engine axis (aft) in the base frame."""
        return self._R.T @ np.array([1.0, 0.0, 0.0])

    def blade_point(self, stage: int, blade: int, span: float, chord: float) -> np.ndarray:
        """Base-frame point at fractional (span 0 hub..1 tip, chord 0 LE..1 TE) on a blade."""
        b = self.blades
        k = self.blade_id(stage, blade)
        p = (
            b.center[k]
            + (2 * span - 1) * b.half_span[k] * b.span_dir[k]
            + (2 * chord - 1) * b.half_chord[k] * b.chord_dir[k]
        )
        return self.to_base(p)

    def blade_coords(self, stage: int, blade: int, point: np.ndarray) -> tuple[float, float]:
        """(span, chord) fractions of a base-frame point projected on a blade's plate."""
        b = self.blades
        k = self.blade_id(stage, blade)
        d = self.to_engine(point) - b.center[k]
        span = 0.5 * (d @ b.span_dir[k] / b.half_span[k] + 1)
        chord = 0.5 * (d @ b.chord_dir[k] / b.half_chord[k] + 1)
        return float(span), float(chord)

    # ----------------------------------------------------------------- defects

    def _make_defects(self, count: int, explicit: list[dict]) -> tuple[Defect, ...]:
        out: list[Defect] = []
        for i, d in enumerate(explicit):
            w = f"defect[{i}]"
            if not isinstance(d, dict):
                raise SceneError(f"{w} = {d!r}: expected a table")
            _no_unknown(d, w, _DEFECT_KEYS)
            si = _integer(d, "stage", w, 0, len(self.stages) - 1)
            bi = _integer(d, "blade", w, 0, self.stages[si].blade_count - 1)
            out.append(
                self._defect(
                    len(out),
                    _choice(d, "kind", w, DEFECT_KINDS),
                    si,
                    bi,
                    _number(d, "span", w, 0.0, 1.0),
                    _number(d, "chord", w, 0.0, 1.0),
                    _number(d, "size_mm", w, 0.05, 50.0),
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

    def _defect(self, i: int, kind: str, si: int, bi: int, span, chord, size) -> Defect:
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
        t, k = self._ray_blades(o, d)
        if k < 0:
            return None
        if self._ray_surfaces(o, d) < t:
            return None
        b = self.blades
        return RayHit(int(b.stage[k]), int(b.index[k]), self.to_base(o + t * d), float(t))

    def _ray_blades(self, o: np.ndarray, d: np.ndarray) -> tuple[float, int]:
        b = self.blades
        den = b.normal @ d
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.einsum("ij,ij->i", b.normal, b.center - o) / den
            p = o + t[:, None] * d - b.center
        inside = (
            (np.abs(np.einsum("ij,ij->i", p, b.span_dir)) <= b.half_span)
            & (np.abs(np.einsum("ij,ij->i", p, b.chord_dir)) <= b.half_chord)
            & (t > 0)
            & np.isfinite(t)
        )
        if not inside.any():
            return math.inf, -1
        t = np.where(inside, t, np.inf)
        k = int(np.argmin(t))
        return float(t[k]), k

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
                if 1e-9 < t < best and not self._in_port_hole(o + t * d):
                    best = t
        return best

    def _in_port_hole(self, q_e: np.ndarray) -> np.ndarray:
        """Whether casing points (engine frame, on the casing) fall inside the port hole."""
        rel = q_e - self._t_port.astype(q_e.dtype)
        z = self._R[:, 2].astype(q_e.dtype)
        along = rel @ z
        r2 = np.einsum("...j,...j->...", rel, rel) - along * along
        d = self.port.diameter_mm
        return (r2 < 0.25 * d * d) & (np.abs(along) < d)

    # ----------------------------------------------------------------- distance queries

    def _surface_distances(self, pe: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Signed distance of engine-frame points to the casing (with its port bore) and hub.

        Returns (casing distance, hub distance, radius rho). The port is a bore of the port
        diameter along the port axis: inside it the casing distance is the distance to the
        bore wall, just below it the distance to the hole's rim.
        """
        rho = np.hypot(pe[:, 1], pe[:, 2])
        rc = self.casing_radius_mm
        half_d = 0.5 * self.port.diameter_mm
        rel = pe - self._t
        z = self._R[:, 2]
        along = rel @ z
        r_axis = np.linalg.norm(rel - along[:, None] * z, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            q = pe.copy()
            scale = np.where(rho > 1e-9, rc / rho, 1.0)
            q[:, 1:] *= scale[:, None]
        q_hole = self._in_port_hole(q)
        d_cas = rc - rho
        below = (rho <= rc) & q_hole
        rel_q = q - self._t
        r_axis_q = np.linalg.norm(rel_q - (rel_q @ z)[:, None] * z, axis=1)
        d_cas = np.where(below, np.hypot(rc - rho, half_d - r_axis_q), d_cas)
        outside = rho > rc
        bore = outside & (r_axis < half_d)
        d_cas = np.where(bore, half_d - r_axis, d_cas)
        wall = outside & ~bore
        d_cas = np.where(wall, -np.minimum(rho - rc, r_axis - half_d), d_cas)
        h0, h1 = self.hub_extent_mm
        rh = self.hub_radius_mm
        x = pe[:, 0]
        radial = rho - rh
        axial = np.maximum(h0 - x, x - h1)  # > 0 beyond the hub's ends
        d_hub = np.where(
            axial <= 0,
            radial,
            np.where(radial <= 0, axial, np.hypot(np.maximum(radial, 0.0), axial)),
        )
        if rh <= 0:
            d_hub = np.full_like(rho, np.inf)
        return d_cas, d_hub, rho

    def _blade_pairs(self, pe: np.ndarray, rho: np.ndarray, cutoff: float):
        """Candidate (point, blade) pairs whose bounding test passes, with exact distances.

        A stage is tested only for points in its axial slab / radial band widened by
        ``cutoff`` (distances above it cannot matter to the caller).
        """
        b = self.blades
        out_p, out_k, out_d, out_q = [], [], [], []
        for si, st in enumerate(self.stages):
            m = cutoff + st.thickness_mm
            corner = math.hypot(st.tip_radius_mm, 0.5 * st.chord_mm)
            sel = (
                (np.abs(pe[:, 0] - st.axial_mm) <= st.axial_half_extent_mm + m)
                & (rho >= st.hub_radius_mm - m)
                & (rho <= corner + m)
            )
            idx = np.flatnonzero(sel)
            if idx.size == 0:
                continue
            sl = self._stage_slices[si]
            rel = pe[idx, None, :] - b.center[None, sl, :]  # (M, n, 3)
            a = np.clip(
                np.einsum("mnj,nj->mn", rel, b.span_dir[sl]),
                -b.half_span[sl],
                b.half_span[sl],
            )
            c = np.clip(
                np.einsum("mnj,nj->mn", rel, b.chord_dir[sl]),
                -b.half_chord[sl],
                b.half_chord[sl],
            )
            off = rel - a[..., None] * b.span_dir[None, sl] - c[..., None] * b.chord_dir[None, sl]
            dist = np.sqrt(np.einsum("mnj,mnj->mn", off, off)) - b.half_thickness[sl]
            out_p.append(np.repeat(idx, dist.shape[1]))
            out_k.append(np.tile(np.arange(sl.start, sl.stop), idx.size))
            out_d.append(dist.ravel())
            out_q.append((pe[idx, None, :] - off).reshape(-1, 3))
        if not out_p:
            empty = np.zeros(0, dtype=np.int64)
            return empty, empty, np.zeros(0), np.zeros((0, 3))
        return (
            np.concatenate(out_p),
            np.concatenate(out_k),
            np.concatenate(out_d),
            np.concatenate(out_q),
        )

    def _points(self, points: np.ndarray, radius_mm: float) -> np.ndarray:
        p = np.asarray(points, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] == 0:
            raise ValueError(f"points: expected an (N, 3) array with N >= 1, got shape {p.shape}")
        if not np.all(np.isfinite(p)):
            raise ValueError("points: contains non-finite values")
        if not (math.isfinite(radius_mm) and 0 <= radius_mm <= 100):
            raise ValueError(f"radius_mm = {radius_mm!r}: out of range, allowed [0, 100]")
        return self.to_engine(p)

    def clearance(self, points: np.ndarray, radius_mm: float) -> float:
        """Minimum gap (mm) between spheres of ``radius_mm`` at ``points`` (base frame) and the
        blades, casing and hub; negative = contact (interpenetration depth)."""
        pe = self._points(points, radius_mm)
        d_cas, d_hub, rho = self._surface_distances(pe)
        best = float(min(d_cas.min(), d_hub.min()))
        _, _, d, _ = self._blade_pairs(pe, rho, max(best, 0.0))
        if d.size:
            best = min(best, float(d.min()))
        return best - radius_mm

    def contacts(self, points: np.ndarray, radius_mm: float) -> list[Contact]:
        """Every (point, object) pair closer than ``radius_mm``, most penetrating first."""
        pe = self._points(points, radius_mm)
        d_cas, d_hub, rho = self._surface_distances(pe)
        out: list[Contact] = []
        for i in np.flatnonzero(d_cas < radius_mm):
            q = pe[i].copy()
            if rho[i] > 1e-9:
                q[1:] *= self.casing_radius_mm / rho[i]
            out.append(
                Contact(int(i), "casing", None, None, float(d_cas[i] - radius_mm), self.to_base(q))
            )
        for i in np.flatnonzero(d_hub < radius_mm):
            q = pe[i].copy()
            q[0] = np.clip(q[0], *self.hub_extent_mm)
            if rho[i] > 1e-9:
                q[1:] *= self.hub_radius_mm / rho[i]
            out.append(
                Contact(int(i), "hub", None, None, float(d_hub[i] - radius_mm), self.to_base(q))
            )
        ip, ik, d, q = self._blade_pairs(pe, rho, radius_mm)
        b = self.blades
        for j in np.flatnonzero(d < radius_mm):
            k = ik[j]
            out.append(
                Contact(
                    int(ip[j]),
                    "blade",
                    int(b.stage[k]),
                    int(b.index[k]),
                    float(d[j] - radius_mm),
                    self.to_base(q[j]),
                )
            )
        out.sort(key=lambda c: c.gap_mm)
        return out
