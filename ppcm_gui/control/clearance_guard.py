"""Clearance guard: motion toward metal slows inside a margin and stops before contact.

The guard sees the engine model (``ppcm_gui.engine``: the simulator's scene files double as the
shipped examples; on hardware a user-loaded file) and the measured shape from the console's
kinematics (backbone points, tube radius = half the guide-disk diameter). Every
``evaluate_every_ticks`` ticks it samples the shape, on the next tick computes every point's gap
and gap direction and on the one after, for the points within reach of the margin, their
Jacobian in the configuration (finite differences of those points only, one vectorised pass).
Each tick it then linearises: the gap of point ``i`` now is ``g_i + n_i . J_i (C - C_eval)`` and
its approach rate under the operator's velocity ``Cdot`` is ``-n_i . J_i Cdot``. Inside
``margin_mm`` the fastest allowed approach falls linearly from ``approach_speed_max_mm_s`` to 0
at ``stop_gap_mm``; the operator's velocity is scaled so no point approaches faster than that.
Motion that does not approach any near point (moving away) is never scaled. A commanded shape
still ahead of the measured one (the loop's lag) that would close the gap below the stop gap
makes the controller hold. ``ClearanceOverride`` suspends all of this for a deliberate touch;
the worker logs it.

The port bore is the robot's **guide**, not metal to keep away from: the tube runs through it
(and the insertion tube outside the casing) with about a millimetre per side and rests on it
under gravity, so its gap is always inside any honest stop gap. Points whose sphere still
reaches into the bore (base-frame depth below the deepest point of the bore's rim plus the tube
radius, :func:`guide_depth_mm`) are left out of the gaps, the rates and the view; instead a
section whose base is still in the guide may not bend further (a constant-curvature section
cannot bend with its base in a tight tube: it would lever its arc into the bore wall), so its
curvature-increasing command is held, with a notice; straightening and rotating it stay free.

Qt-free and simulator-free (no ``devices.sim`` import): it runs in the control process.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ppcm_gui.control.backbone_batch import points_at_many
from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.core.config import SECTION_NAMES, Config
from ppcm_gui.core.snapshot import ClearanceView
from ppcm_gui.engine.clearance import point_gaps
from ppcm_gui.engine.loader import load_engine
from ppcm_gui.engine.model import EngineModel

SPACING_MM = 2.5  # backbone sample spacing (the plant's contact samples use the same)
REACH_MM = 10.0  # points this far beyond the margin are tracked too: 1 m/s for 10 ms
_RIM_AZIMUTHS = 72
_FD_STEP = np.array([1e-6, 1e-5, 1e-3])  # kappa [1/mm], phi [rad], s [mm]


class _Controller(Protocol):
    """What the guard needs of ``control.controller.Controller``."""

    def hold(self) -> None: ...
    def stop(self) -> None: ...
    def set_velocity(self, cdot: np.ndarray, /) -> object: ...


class _Actuator(Protocol):
    """What the guard needs of ``control.grippers.BackboneActuator``."""

    def request(self, section: int | None, s_dot: float, /) -> None: ...


def guide_depth_mm(engine: EngineModel) -> float:
    """Base-frame depth (along the port axis) of the deepest point of the port bore's rim on the
    inner casing surface: shallower, a tube centred in the bore is still in its guide.

    Found numerically on the bore wall (72 azimuths, bisection on the engine-frame radius
    reaching the casing radius), so it holds for any port tilt or lean."""
    r_bore = 0.5 * engine.port.diameter_mm
    rc = engine.casing_radius_mm
    theta = np.linspace(0.0, 2.0 * math.pi, _RIM_AZIMUTHS, endpoint=False)
    ring = np.column_stack([r_bore * np.cos(theta), r_bore * np.sin(theta), np.zeros_like(theta)])

    def inside(z: np.ndarray) -> np.ndarray:
        pts = ring.copy()
        pts[:, 2] = z
        pe = engine.to_engine(pts)
        flag: np.ndarray = np.hypot(pe[:, 1], pe[:, 2]) < rc
        return flag

    lo = np.zeros_like(theta)  # the base: outside the casing (standoff >= 0)
    hi = np.full_like(theta, engine.port.standoff_mm + 2.0 * rc)
    for _ in range(40):  # 2 rc / 2**40: far below a micrometre
        mid = 0.5 * (lo + hi)
        ins = inside(mid)
        hi = np.where(ins, mid, hi)
        lo = np.where(ins, lo, mid)
    return float(hi.max())


@dataclass
class _Evaluation:
    configuration: np.ndarray  # (3, 3) where the gaps were computed
    gap: np.ndarray  # (K,) gaps of the tracked points
    normal: np.ndarray  # (K, 3)
    jac: np.ndarray  # (K, 3, 9) d point / d C
    section: np.ndarray  # (K,) section of each tracked point
    view_gap: float
    view: tuple[tuple[float, ...], tuple[float, ...], str]  # point, surface point, object
    section_gap: tuple[float, float, float]
    index: np.ndarray  # (K,) the tracked points' indices into points(configuration)


class ClearanceGuard:
    """Slows and stops motion toward metal (module docstring); one per control worker."""

    def __init__(
        self, config: Config, model: ManipulatorModel, engine: EngineModel | None = None
    ) -> None:
        g = config.guard
        if engine is None and g.engine_model != "none":
            engine = load_engine(g.engine_model)
        self.engine = engine
        self.model = model
        self.radius = 0.5 * config.geometry.disk_outer_diameter_mm
        # points shallower than this are in the port's guide (module docstring)
        self.guide_depth = -math.inf if engine is None else guide_depth_mm(engine)
        self.guided: tuple[bool, bool, bool] = (False, False, False)  # section bases in the guide
        self.margin = g.margin_mm
        self.stop_gap = g.stop_gap_mm
        self.v_max = g.approach_speed_max_mm_s
        self.every = g.evaluate_every_ticks
        s_max = max(sec.s_max_mm for sec in config.sections)
        self.per_section = max(2, math.ceil(s_max / SPACING_MM) + 1)
        self.override = False
        self.scale = 1.0
        self._ticks = 0
        self._eval: _Evaluation | None = None
        self._raw = np.zeros((3, 3))  # operator velocity (kappa_dot, phi_dot, s_dot)
        self._section: int | None = None
        self._applied: float = 1.0
        self._state = "clear"  # "clear", "slowing", "stopped": for the log
        self._held_bend: tuple[int, ...] = ()  # sections whose bend the guide holds now
        self._fresh = False
        self._sampled: tuple[np.ndarray, np.ndarray] | None = None  # phase 0: C, points
        self._pending: _Evaluation | None = None  # phase 1: gaps done, Jacobians next

    @property
    def active(self) -> bool:
        return self.engine is not None

    @property
    def gap_mm(self) -> float:
        """Minimum clearance at the last evaluation (nan before one / without an engine)."""
        return self._eval.view_gap if self._eval is not None else math.nan

    # -- inputs -------------------------------------------------------------------------------
    def operator(self, cdot: np.ndarray, section: int | None, s_dot: float) -> None:
        """The operator's raw velocity (before the guard), as the worker applied it."""
        raw = np.array(cdot, dtype=float)
        raw[:, 2] = 0.0
        if section is not None:
            raw[section, 2] = s_dot
        self._raw = raw
        self._section = section
        self._applied = 1.0
        self._fresh = True  # the controller runs this velocity unmodified until the next tick

    def set_override(self, enabled: bool) -> None:
        self.override = bool(enabled)

    # -- queries ------------------------------------------------------------------------------
    def points(self, C: np.ndarray) -> np.ndarray:
        return self.model.backbone_points(C, self.per_section).reshape(-1, 3)

    def evaluate(self, C: np.ndarray) -> _Evaluation:
        """Gaps, directions and Jacobians of the points near metal at configuration C."""
        ev = self._measure(C)
        self._add_jacobians(ev)
        self._eval = ev
        return ev

    def _measure(self, C: np.ndarray, p: np.ndarray | None = None) -> _Evaluation:
        """The gaps and directions of an evaluation (Jacobians left zero); ``p`` the points
        at C when already sampled."""
        assert self.engine is not None
        C = np.array(C, dtype=float)
        p = self.points(C) if p is None else p
        cutoff = self.margin + REACH_MM + 1.0
        section_all = np.repeat(np.arange(3), self.per_section)
        self.guided = tuple(  # type: ignore[assignment]
            bool(p[k * self.per_section, 2] < self.guide_depth) for k in range(3)
        )
        free = np.flatnonzero(p[:, 2] >= self.guide_depth + self.radius)
        if free.size == 0:  # the whole tube is in the guide: nothing to keep away from
            empty = np.zeros((0,))
            return _Evaluation(
                C,
                empty,
                np.zeros((0, 3)),
                np.zeros((0, 3, 9)),
                empty.astype(int),
                math.inf,
                ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), "port"),
                (math.inf, math.inf, math.inf),
                empty.astype(int),
            )
        pg = point_gaps(self.engine, p[free], self.radius, cutoff_mm=cutoff)
        section = section_all[free]
        near = np.flatnonzero(pg.gap_mm < self.margin + REACH_MM)
        sec_gap = tuple(
            float(pg.gap_mm[section == k].min()) if np.any(section == k) else math.inf
            for k in range(3)
        )
        n = pg.nearest
        return _Evaluation(
            C,
            pg.gap_mm[near],
            pg.normal[near],
            np.zeros((near.size, 3, 9)),
            section[near],
            n.gap_mm,
            (
                tuple(map(float, n.point)),
                tuple(map(float, n.surface_point)),
                n.describe(self.engine),
            ),
            sec_gap,  # type: ignore[arg-type]
            free[near],
        )

    def _add_jacobians(self, ev: _Evaluation) -> None:
        """Phase 2: d point / d C of the tracked points, by finite differences of only those
        points, all perturbations in one vectorised pass (``points_at_many``)."""
        idx = ev.index
        if idx.size == 0:
            return
        sec, frac = idx // self.per_section, (idx % self.per_section) / (self.per_section - 1)
        cols = [j for j in range(9) if j // 3 <= sec.max()]  # later sections move none
        Cs = np.repeat(ev.configuration[None], 1 + len(cols), axis=0)
        steps = _FD_STEP[[j % 3 for j in cols]]
        for b, j in enumerate(cols, start=1):
            Cs[b, j // 3, j % 3] += steps[b - 1]
        pts = points_at_many(self.model, Cs, sec, frac)  # pts[0]: the tracked points, same path
        ev.jac[:, :, cols] = ((pts[1:] - pts[0]) / steps[:, None, None]).transpose(1, 2, 0)

    def _commanded_reaches_stop_gap(self, measured: np.ndarray, commanded: np.ndarray) -> bool:
        """Confirms the linearised lag test with the tracked points' exact positions at the
        measured and the commanded shape: the linear model takes a near-straight section's
        arbitrary bend-plane angle (the estimate's phi at kappa ~ 5e-4 /mm differs from the
        command's by radians) as a large rotation, and its hold cancelled a plan's first go-to
        at start-up. Holds only if the commanded shape itself comes inside the stop gap and
        closer than the measured one."""
        ev = self._eval
        assert ev is not None
        idx = ev.index
        sec, frac = idx // self.per_section, (idx % self.per_section) / (self.per_section - 1)
        Cs = np.stack([ev.configuration, np.asarray(measured, float), np.asarray(commanded, float)])
        try:
            pts = points_at_many(self.model, Cs, sec, frac)
        except ValueError:  # an infeasible command: the controller refuses it anyway
            return True
        now = ev.gap + np.einsum("kj,kj->k", ev.normal, pts[1] - pts[0])
        then = ev.gap + np.einsum("kj,kj->k", ev.normal, pts[2] - pts[0])
        return bool(np.any((then < self.stop_gap) & (then < now - 1e-9)))

    def gaps_now(self, C: np.ndarray) -> np.ndarray:
        """Linearised gaps of the tracked points at configuration C (since the evaluation)."""
        ev = self._eval
        assert ev is not None
        d = np.asarray(C, dtype=float) - ev.configuration
        d[:, 1] = (d[:, 1] + math.pi) % (2 * math.pi) - math.pi
        moved = ev.jac @ d.ravel()  # (K, 3)
        gaps: np.ndarray = ev.gap + np.einsum("kj,kj->k", ev.normal, moved)
        return gaps

    def approach_rates(self, cdot: np.ndarray) -> np.ndarray:
        """(K,) approach speed of each tracked point under Cdot [mm/s]; > 0 = toward metal."""
        ev = self._eval
        assert ev is not None
        vel = ev.jac @ np.asarray(cdot, dtype=float).ravel()
        rates: np.ndarray = -np.einsum("kj,kj->k", ev.normal, vel)
        return rates

    def allowed_rate(self, gap: np.ndarray) -> np.ndarray:
        frac = np.clip((gap - self.stop_gap) / (self.margin - self.stop_gap), 0.0, None)
        return np.where(frac >= 1.0, np.inf, self.v_max * frac)

    def scale_for(self, C: np.ndarray, cdot: np.ndarray) -> float:
        """Largest factor in [0, 1] on cdot keeping every near point within its allowed rate."""
        if self.override or self._eval is None or self._eval.gap.size == 0:
            return 1.0
        rate = self.approach_rates(cdot)
        toward = rate > 1e-9
        if not toward.any():
            return 1.0  # moving away (or sideways) is always allowed
        allowed = self.allowed_rate(self.gaps_now(C))[toward]
        return float(min(1.0, np.min(allowed / rate[toward])))

    # -- the tick -----------------------------------------------------------------------------
    def tick(
        self,
        measured: np.ndarray,
        commanded: np.ndarray,
        controller: _Controller,
        actuator: _Actuator,
        *,
        operating: bool = True,
    ) -> str:
        """Once per control tick before the controller steps; returns a log line or "".

        ``operating``: the operator's velocity is in force (not stopped or timed out)."""
        if self.engine is None:
            return ""
        if not operating:
            self._raw = np.zeros((3, 3))
            self._section = None
        # An evaluation is spread over three ticks (backbone points, gaps, Jacobians) so no
        # tick carries all of it; until it is done the previous linearisation stays in force.
        phase = self._ticks % self.every
        if self._eval is None or self.every < 3:
            if phase == 0 or self._eval is None:
                self.evaluate(measured)
        elif phase == 0:
            C = np.array(measured, dtype=float)
            self._sampled = (C, self.points(C))
        elif phase == 1 and self._sampled is not None:
            self._pending = self._measure(*self._sampled)
            self._sampled = None
        elif phase == 2 and self._pending is not None:
            self._add_jacobians(self._pending)
            self._eval, self._pending = self._pending, None
        self._ticks += 1
        if self.override:
            self.scale = 1.0
            return ""
        held = tuple(k for k in range(3) if self.guided[k] and self._raw[k, 0] > 0.0)
        raw_ok = self._raw.copy()
        raw_ok[list(held), 0] = 0.0  # a section may not bend with its base in the guide
        scale = self.scale_for(measured, raw_ok)
        notice = ""
        if held != self._held_bend:
            self._held_bend = held
            if held:
                names = ", ".join(SECTION_NAMES[k] for k in held)
                notice = (
                    f"{names}: base still in the port, bending held (extend the sections "
                    "before it to bring it out first)"
                )
            held_changed = True
        else:
            held_changed = False
        lag = np.asarray(commanded, dtype=float) - np.asarray(measured, dtype=float)
        lag[:, 1] = (lag[:, 1] + math.pi) % (2 * math.pi) - math.pi
        if self._eval is not None and self._eval.gap.size:
            closing = self.approach_rates(lag)  # mm the lag still closes (linearised)
            room = self.gaps_now(measured) - self.stop_gap
            flagged = (closing > 1e-9) & (closing >= np.maximum(room, 0.0))
            if np.any(flagged) and self._commanded_reaches_stop_gap(measured, commanded):
                controller.hold()  # the loop would carry the robot past the stop gap
                scale = 0.0
        changed = abs(scale - self._applied) > 1e-3 or (scale == 0.0) != (self._applied == 0.0)
        fresh, self._fresh = self._fresh, False
        if (changed or held_changed or (held and fresh)) and np.any(self._raw):
            # Only the operator's velocity is scaled. With none (a go-to or a plan drives the
            # robot, or nothing does) there is nothing to scale: a stop here would cancel the
            # goal on the first tick after any hold. A goal toward metal is held above.
            raw = raw_ok * scale
            if np.any(raw[:, :2]):
                controller.set_velocity(np.column_stack([raw[:, :2], np.zeros(3)]))
            else:
                controller.stop()
            s_dot = float(raw[self._section, 2]) if self._section is not None else 0.0
            actuator.request(self._section if s_dot else None, s_dot)
        if changed:
            self._applied = scale
        state = "stopped" if scale == 0.0 else "slowing" if scale < 1.0 else "clear"
        if state != self._state and self._eval is not None:
            _, _, name = self._eval.view
            said = f"clearance {self._eval.view_gap:.2f} mm to {name}: {state}"
            notice = f"{notice}; {said}" if notice else said
        self._state = state
        self.scale = scale
        return notice

    def view(self) -> ClearanceView | None:
        """What the console shows; None without an engine, before the first evaluation, or
        with the whole tube still in the port's guide (no metal within reach)."""
        ev = self._eval
        if ev is None or not math.isfinite(ev.view_gap):
            return None
        point, surface, name = ev.view
        return ClearanceView(
            gap_mm=ev.view_gap,
            point=(point[0], point[1], point[2]),
            surface_point=(surface[0], surface[1], surface[2]),
            object=name,
            section_gap_mm=ev.section_gap,
            scale=self.scale,
            margin_mm=self.margin,
            stop_gap_mm=self.stop_gap,
            override=self.override,
        )
