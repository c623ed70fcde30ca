"""The parametric engine model: casing, hub drum, blade rows and the borescope port.

Qt-free and simulator-free, so the console and the control process can use the same engine
description on hardware (a user-loaded file) as the simulator uses for its scene. Everything
public is expressed in the robot's **base frame, which is the port frame**:

- origin at the robot base, ``standoff_mm`` outside the port centre on the inner casing surface;
- ``z`` along the port's inward direction (the manipulator extends along +z when straight);
- ``x`` the engine axis (aft, downstream) projected onto the plane normal to ``z``;
- ``y = z × x`` (tangential, right-handed).

Internally geometry lives in the engine frame ``E``: ``X_E`` along the engine axis (aft),
``Y_E`` "up" (circumferential angle 0), angles measured from ``Y_E`` toward ``Z_E``.

Blades are flat rectangular plates: at blade angle ``θ`` the span runs along the radial direction
``e_r(θ)``, the chord along ``cos γ e_x ± sin γ e_θ(θ)`` (stagger ``γ``; ``+`` for rotors, ``-`` for
stators, so neighbouring rows lean opposite ways as in a real compressor). A flat plate keeps the
distance queries exact and cheap; camber is left to the simulator's texture.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

STAGE_KINDS = ("rotor", "stator")
MAX_PORT_INCLINATION_DEG = 80.0  # port axis from the casing normal (tilt and lean together)


class EngineError(ValueError):
    """An engine-model value is missing, unknown, of the wrong type or out of range."""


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

    def gap_at(self, radius_mm: float) -> float:
        """Free gap between neighbouring blades normal to them at a radius [mm]:
        pitch x cos(stagger) - thickness (flat plates)."""
        pitch = 2.0 * math.pi * radius_mm / self.blade_count
        return pitch * math.cos(math.radians(self.stagger_deg)) - self.thickness_mm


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
    # Circumferential lean: the tilted axis turned this far out of the axial-radial plane toward
    # +e_theta (the direction of increasing circumferential angle), so a port can point along a
    # staggered blade channel. 0 = the axis in the axial-radial plane (every file before this key).
    lean_deg: float = 0.0

    def axis_components(self) -> tuple[float, float, float]:
        """(inward radial, axial +X_E, tangential +e_theta) parts of the unit port axis:
        ``cos(lean) (cos(tilt) (-e_r) + sin(tilt) e_x) + sin(lean) e_theta``."""
        tau, lam = math.radians(self.tilt_deg), math.radians(self.lean_deg)
        return math.cos(lam) * math.cos(tau), math.cos(lam) * math.sin(tau), math.sin(lam)

    @property
    def inclination_deg(self) -> float:
        """Angle between the port axis and the casing's inward normal (tilt and lean together)."""
        return math.degrees(math.acos(min(1.0, self.axis_components()[0])))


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


class EngineModel:
    """Engine geometry and the base (port) frame; queries live in ``engine.clearance``."""

    def __init__(
        self,
        *,
        name: str,
        casing_radius_mm: float,
        hub_radius_mm: float,
        hub_extent_mm: tuple[float, float],
        port: Port,
        stages: list[Stage] | tuple[Stage, ...],
        description: str = "",
    ) -> None:
        self.name = name
        self.description = description
        self.casing_radius_mm = casing_radius_mm
        self.hub_radius_mm = hub_radius_mm
        self.hub_extent_mm = hub_extent_mm
        self.port = port
        self.stages = tuple(stages)
        self._check_geometry()
        self.T_engine_base = self._port_frame()  # base coords -> engine coords
        self.T_base_engine = np.linalg.inv(self.T_engine_base)
        self._R = self.T_engine_base[:3, :3].copy()
        self._t = self.T_engine_base[:3, 3].copy()
        self._t_port = self._t + self.port.standoff_mm * self._R[:, 2]  # port centre on the casing
        self.blades = self._build_blades()
        self._stage_slices = self._slices()
        self.stage_bounds = self._stage_bounds()

    def _check_geometry(self) -> None:
        rc = self.casing_radius_mm
        for i, st in enumerate(self.stages):
            if st.tip_radius_mm <= st.hub_radius_mm:
                raise EngineError(
                    f"stage[{i}].tip_radius_mm = {st.tip_radius_mm}: must exceed "
                    f"hub_radius_mm = {st.hub_radius_mm}"
                )
            half_sweep = 0.5 * st.chord_mm * math.sin(math.radians(st.stagger_deg))
            corner = math.hypot(st.tip_radius_mm, half_sweep)
            if corner + 0.5 * st.thickness_mm >= rc:
                allowed = math.sqrt(max(0.0, (rc - 0.5 * st.thickness_mm) ** 2 - half_sweep**2))
                raise EngineError(
                    f"stage[{i}].tip_radius_mm = {st.tip_radius_mm}: blade tip corners reach "
                    f"radius {corner:.2f} mm, through the casing; allowed < {allowed:.2f}"
                )
        if self.port.inclination_deg > MAX_PORT_INCLINATION_DEG:
            raise EngineError(
                f"port.lean_deg = {self.port.lean_deg}: with tilt_deg = {self.port.tilt_deg} the "
                f"port axis is {self.port.inclination_deg:.1f} deg from the casing normal; allowed "
                f"<= {MAX_PORT_INCLINATION_DEG:g} deg"
            )
        if self.port.diameter_mm >= 2 * rc:
            raise EngineError(f"port.diameter_mm = {self.port.diameter_mm}: allowed < {2 * rc}")

    def _port_frame(self) -> np.ndarray:
        """4x4 mapping base-frame coordinates to engine-frame coordinates."""
        psi = math.radians(self.port.angle_deg)
        ex = np.array([1.0, 0.0, 0.0])
        er = np.array([0.0, math.cos(psi), math.sin(psi)])
        et = np.array([0.0, -math.sin(psi), math.cos(psi)])
        inward, axial, tangential = self.port.axis_components()
        z = inward * (-er) + axial * ex + tangential * et
        z /= np.linalg.norm(z)
        x = ex - (ex @ z) * z
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        T = np.eye(4)
        T[:3, 0], T[:3, 1], T[:3, 2] = x, y, z
        T[:3, 3] = self.port.axial_mm * ex + self.casing_radius_mm * er - self.port.standoff_mm * z
        return T

    def _build_blades(self) -> BladeArrays:
        cols: dict[str, list[np.ndarray]] = {
            k: [] for k in ("st", "ix", "c", "u", "v", "hs", "hc", "ht")
        }
        ex = np.array([1.0, 0.0, 0.0])
        for si, st in enumerate(self.stages):
            n = st.blade_count
            th = np.radians(st.clocking_deg + 360.0 * np.arange(n) / n)
            er = np.stack([np.zeros(n), np.cos(th), np.sin(th)], axis=1)
            et = np.stack([np.zeros(n), -np.sin(th), np.cos(th)], axis=1)
            g = math.radians(st.stagger_deg)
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

    def _stage_bounds(self) -> np.ndarray:
        """(S, 4): axial centre, axial half extent, min and max radius of each row's blades."""
        rows = []
        for st in self.stages:
            corner = math.hypot(st.tip_radius_mm, 0.5 * st.chord_mm)
            rows.append((st.axial_mm, st.axial_half_extent_mm, st.hub_radius_mm, corner))
        return np.array(rows, dtype=float).reshape(-1, 4)

    def stage_slice(self, stage: int) -> slice:
        """Flat range of :attr:`blades` holding the blades of stage ``stage``."""
        return self._stage_slices[stage]

    def blade_id(self, stage: int, blade: int) -> int:
        """Flat index into :attr:`blades` of blade ``blade`` of stage ``stage``."""
        if not 0 <= stage < len(self.stages):
            raise ValueError(f"stage = {stage}: out of range, allowed [0, {len(self.stages) - 1}]")
        n = self.stages[stage].blade_count
        if not 0 <= blade < n:
            raise ValueError(
                f"blade = {blade}: out of range for stage {stage}, allowed [0, {n - 1}]"
            )
        return int(self._stage_slices[stage].start) + blade

    # ----------------------------------------------------------------- frames

    def to_engine(self, points: np.ndarray) -> np.ndarray:
        out: np.ndarray = np.asarray(points, dtype=float) @ self._R.T + self._t
        return out

    def to_base(self, points_e: np.ndarray) -> np.ndarray:
        out: np.ndarray = (np.asarray(points_e, dtype=float) - self._t) @ self._R
        return out

    def direction_to_base(self, vectors_e: np.ndarray) -> np.ndarray:
        out: np.ndarray = np.asarray(vectors_e, dtype=float) @ self._R
        return out

    @property
    def engine_axis(self) -> np.ndarray:
        """Unit engine axis (aft) in the base frame."""
        out: np.ndarray = self._R.T @ np.array([1.0, 0.0, 0.0])
        return out

    @property
    def up(self) -> np.ndarray:
        """Unit engine "up" (+Y_E, circumferential angle 0) in the base frame; gravity is -up."""
        out: np.ndarray = self._R.T @ np.array([0.0, 1.0, 0.0])
        return out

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

    def ray_blades(self, o: np.ndarray, d: np.ndarray) -> tuple[float, int]:
        """First blade a ray (engine frame, unit ``d``) meets: (distance, index), or (inf, -1)."""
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

    def in_port_hole(self, q_e: np.ndarray) -> np.ndarray:
        """Whether casing points (engine frame, on the casing) fall inside the port hole."""
        rel = q_e - self._t_port.astype(q_e.dtype)
        z = self._R[:, 2].astype(q_e.dtype)
        along = rel @ z
        r2 = np.einsum("...j,...j->...", rel, rel) - along * along
        d = self.port.diameter_mm
        inside: np.ndarray = (r2 < 0.25 * d * d) & (np.abs(along) < d)
        return inside
