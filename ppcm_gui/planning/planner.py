"""Assisted insertion: a collision-free push-pull path to a chosen view, or a refusal that says why.

Strategy (the paper's Sec. IV-B): the proximal section stays straight in the insertion tube and
feeds the robot in; the middle section is the platform that carries the camera toward the row;
the distal section, contracted, bends and then extends. A section that lengthens at constant
curvature with everything distal of it fixed grows along its own arc, so the distal extension is
follow-the-leader exactly (the body passes where the tip passed) and the proximal feed is a
straight translation; bends at fixed length sweep, and are checked as such.

1. The goal configuration: a seeded batch of configurations (proximal straight) scored at once
   (one batched clearance query), then five rounds of refinement around the best (the start pose
   first when it already sees the view: no motion at all). Usable: the
   margin kept, the viewed blade edge within 55 deg of the camera axis and its ray meeting the
   chosen blade first, each row to cross passed by the distal through the gap centre along the
   channel. Cost: off-axis angle, distance from ``distance_mm``, gap error, little clearance.
2. The path: phase orders are tried (bend the platform then extend it, or extend then bend; the
   distal likewise), each checked densely (backbone every <= 2 mm, no backbone point moving more
   than 2 mm between checked configurations: the sphere envelope errs by < 0.13 mm) against the
   engine model; the first order that keeps the margin wins.

Everything is Qt-free; the engine model is the console-side object (planning/engine_model.py).
"""

from __future__ import annotations

import itertools
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ppcm_gui.planning.crossing import crossing_candidates
from ppcm_gui.planning.views import PlanRefused, ViewGeometry, ViewTarget, view_geometry

if TYPE_CHECKING:
    from ppcm_gui.control.kinematics import ManipulatorModel
    from ppcm_gui.planning.engine_model import ConsoleEngine

VIA_TOL_MM = 1.5  # a crossing passes within this of the gap's mid-plane (mm-equivalent error)
VIA_CONE_COS = math.cos(math.radians(25.0))  # the distal within this of the channel direction
CHECK_SPACING_MM = 2.0  # backbone sampling of the path checks (sphere envelope error < 0.13 mm)
MOTION_STEP_MM = 2.0  # no backbone point moves more than this between checked configurations
SOLVE_SPACING_MM = 4.0  # backbone sampling of the goal search (coarse, fast)
GOAL_SAMPLES = 200  # uniform goal candidates
REFINE_SAMPLES = 20  # perturbed candidates per refinement round and seed
VIEW_HALF_ANGLE_DEG = 55.0  # the viewed point within this of the camera axis (lens: 60)
VIEW_MAX_DISTANCE_FACTOR = 3.0  # and no farther than this times the preferred distance
CURVATURE_WAYPOINT = 0.002  # 1/mm: a bend phase is sent in steps of at most this


class PlanCancelled(PlanRefused):
    """The request was withdrawn (a newer one superseded it) before the planner finished."""


@dataclass
class Plan:
    """A checked path: ``waypoints`` go to the worker as GoToConfiguration, one after another."""

    view: str
    goal: np.ndarray  # (3, 3)
    waypoints: list[np.ndarray]  # (3, 3) each, the first is the start
    phases: list[tuple[str, int]]  # (name, index of the waypoint that ends it)
    dense: np.ndarray  # (K, 3, 3) configurations every <= MOTION_STEP_MM along the path
    tip_path: np.ndarray  # (K, 3) base frame
    clearance_mm: np.ndarray  # (K,) minimum gap of each dense configuration
    margin_mm: float
    crossings: tuple[str, ...]
    seen: str  # what the camera axis hits at the goal ("NGV2 blade 0" or "")
    plan_time_s: float
    notes: list[str] = field(default_factory=list)

    @property
    def min_clearance_mm(self) -> float:
        return float(self.clearance_mm.min())

    def reversed_waypoints(self, upto: int) -> list[np.ndarray]:
        """Waypoints from ``upto`` back to the start: retraction along the same path."""
        return [w.copy() for w in self.waypoints[upto::-1]]


class Planner:
    """Plans views on one engine model for one manipulator model (both console-side objects)."""

    def __init__(
        self,
        engine: ConsoleEngine,
        model: ManipulatorModel,
        *,
        margin_mm: float = 1.0,
        disk_mm: float = 8.0,
    ) -> None:
        """``disk_mm``: guide disk diameter (config ``geometry.disk_outer_diameter_mm``)."""
        if not (math.isfinite(margin_mm) and 0.0 <= margin_mm <= 10.0):
            raise ValueError(f"margin_mm = {margin_mm!r}: out of range, allowed [0, 10]")
        if not (math.isfinite(disk_mm) and 1.0 <= disk_mm <= 50.0):
            raise ValueError(f"disk_mm = {disk_mm!r}: out of range, allowed [1, 50]")
        self.engine = engine
        self.model = model
        self.margin_mm = float(margin_mm)
        self.disk_mm = float(disk_mm)
        self._distance = 14.0
        self.view_half_angle_deg = VIEW_HALF_ANGLE_DEG
        self.radius = 0.5 * self.disk_mm
        self.s_min = np.asarray(model.s_min, dtype=float)
        self.s_max = np.asarray(model.s_max, dtype=float)
        self.kmax = 0.95 * np.asarray(model.kappa_max, dtype=float)
        self.bmax = 0.95 * np.asarray(model.bend_max, dtype=float)
        self.nh = np.array([sec.disk_length for sec in model.sections])
        self._local = (
            threading.local()
        )  # the cancel flag per calling thread (one Planner may serve several jobs)
        self._solve_count = math.ceil(float(self.s_max.max()) / SOLVE_SPACING_MM) + 1

    # ------------------------------------------------------------------ public

    def plan(
        self,
        target: ViewTarget,
        start: np.ndarray,
        *,
        budget_s: float = 1.8,
        seed: int = 0,
        cancelled: Callable[[], bool] | None = None,
    ) -> Plan:
        """A checked path from ``start`` to a pose viewing ``target``, or PlanRefused (why).

        ``cancelled`` is polled between search rounds and candidate paths (a background job's
        cancel flag, ``planning/job.py``): when it turns true, PlanCancelled is raised."""
        t0 = time.perf_counter()
        self._local.cancelled = cancelled
        start = np.asarray(start, dtype=float)
        if start.shape != (3, 3) or not np.all(np.isfinite(start)):
            raise ValueError(f"start = {start!r}: expected a finite (3, 3) configuration")
        geo = view_geometry(self.engine, target, self.disk_mm, self.margin_mm)
        if len(geo.crossings) > 1:
            names = ", ".join(c.name for c in geo.crossings)
            raise PlanRefused(
                f"{geo.label}: {len(geo.crossings)} rows in the way ({names}); the distal "
                "section passes one row, so plan a view in the next stage first"
            )
        self._distance = target.distance_mm
        rng = np.random.default_rng(seed)
        if (
            self._usable(start, geo, target)
            and self.clearances([start], CHECK_SPACING_MM)[0] >= self.margin_mm
        ):
            goals = [start.copy()]  # already in sight: no motion at all
        else:
            goals = self._goals(geo, target, rng, t0 + 0.6 * budget_s, start)
        if not goals:
            how = (
                f"that passes the {geo.crossings[0].name} gap along its channel "
                if geo.crossings
                else ""
            )
            raise PlanRefused(
                f"{geo.label}: no pose within reach {how}sees the blade with "
                f">= {self.margin_mm:g} mm clearance"
            )
        failure = ""
        for n, goal in enumerate(goals):
            self._check_cancel()
            if n and time.perf_counter() - t0 > budget_s:
                break
            try:
                plan = self._path(start, goal, geo)
            except PlanRefused as exc:
                failure = str(exc)
                continue
            plan.plan_time_s = time.perf_counter() - t0
            return plan
        raise PlanRefused(
            f"{geo.label}: no collision-free path keeping {self.margin_mm:g} mm "
            f"({failure or 'time budget spent'})"
        )

    def _check_cancel(self) -> None:
        cancelled: Callable[[], bool] | None = getattr(self._local, "cancelled", None)
        if cancelled is not None and cancelled():
            raise PlanCancelled("planning cancelled: superseded by a newer request")

    def clearances(
        self, configs: Sequence[np.ndarray] | np.ndarray, spacing_mm: float
    ) -> np.ndarray:
        """Minimum gap (mm) of each configuration, backbone sampled every ``spacing_mm``."""
        pts, owner = [], []
        for i, c in enumerate(configs):
            p = self.points(c, spacing_mm)
            pts.append(p)
            owner.append(np.full(len(p), i))
        cutoff = self.radius + self.margin_mm + 6.0  # exact where it matters, cheap elsewhere
        gaps = self.engine.point_clearance(np.concatenate(pts), self.radius, cutoff)
        out = np.full(len(pts), np.inf)
        np.minimum.at(out, np.concatenate(owner), gaps)
        return out

    def points(self, c: np.ndarray, spacing_mm: float) -> np.ndarray:
        n = max(3, math.ceil(float(np.max(c[:, 2])) / spacing_mm) + 1)
        return np.asarray(self.model.backbone_points(c, n)).reshape(-1, 3)

    # ------------------------------------------------------------------ goal

    def _sample(
        self, rng: np.random.Generator, n: int, around: np.ndarray | None, scale: float
    ) -> np.ndarray:
        """``n`` configurations: uniform in the usable set, or perturbed around ``around``.

        Usable: the proximal straight, and a section bent only when its base is out of the
        insertion tube / port bore (a bend inside a bore only a few mm wider than the disks is
        a collision, so those samples would be wasted).
        """
        bore = self.engine.bore_depth_mm
        if around is None:
            c = np.zeros((n, 3, 3))
            # Insertion depth first (shallow is likelier: a small engine), split at random.
            spare = rng.uniform(0.0, 1.0, n) ** 2 * float(np.sum(self.s_max - self.s_min))
            share = rng.dirichlet(np.ones(3), n) * spare[:, None]
            c[:, :, 2] = np.minimum(self.s_min + share, self.s_max)
            kind = rng.integers(0, 2, n)  # 0: the middle bends, 1: only the distal bends
            lo = np.clip(bore - 4.0, self.s_min[0], self.s_max[0])
            c[kind == 0, 0, 2] = np.maximum(c[kind == 0, 0, 2], lo)
            c[:, 1:, 0] = rng.uniform(0.0, 1.0, (n, 2)) ** 2 * self.kmax[1:]  # mostly gentle
            c[:, 1:, 1] = rng.uniform(-math.pi, math.pi, (n, 2))
            c[kind == 1, 1, 0] = 0.0
        else:
            c = np.repeat(around[None], n, axis=0)
            c[:, :, 2] += rng.normal(0.0, 15.0 * scale, (n, 3))
            c[:, 1:, 0] += rng.normal(0.0, 0.003 * scale, (n, 2))
            c[:, 1:, 1] += rng.normal(0.0, 0.4 * scale, (n, 2))
        c[:, 0, :2] = 0.0
        c[:, :, 2] = np.clip(c[:, :, 2], self.s_min, self.s_max)
        # A section whose base is still in the bore stays straight.
        c[c[:, 0, 2] < bore - 4.0, 1, 0] = 0.0
        c[c[:, 0, 2] + c[:, 1, 2] < bore - 4.0, 2, 0] = 0.0
        ell = c[:, :, 2] - self.nh
        c[:, :, 0] = np.clip(np.abs(c[:, :, 0]), 0.0, np.minimum(self.kmax, self.bmax / ell))
        return c

    def _scores(self, configs: np.ndarray, geo: ViewGeometry) -> np.ndarray:
        """View cost of each configuration (lower is better), inf when it collides.

        Smooth beyond the field of view too, so the refinement can walk into it: the off-axis
        angle over the usable half-angle, the distance against ``distance_mm``, the gap error of
        each row to cross, and a little for low clearance.
        """
        gaps = self.clearances(configs, SOLVE_SPACING_MM)
        if geo.crossings:
            # The path's other extremes must be clear too (a crossing goal is reached platform
            # first): fed straight, the middle bent at its contracted length, the platform pose
            # (distal contracted and straight).
            n = len(configs)
            poses = np.repeat(np.asarray(configs, dtype=float)[None], 3, axis=0)
            poses[:, :, 2] = [0.0, 0.0, self.s_min[2]]
            poses[:2, :, 1, 2] = self.s_min[1]
            poses[0, :, 1, :2] = 0.0
            more = self.clearances(poses.reshape(-1, 3, 3), SOLVE_SPACING_MM).reshape(3, n)
            gaps = np.minimum(gaps, more.min(axis=0))
        out = np.full(len(configs), np.inf)
        for i in np.flatnonzero(gaps >= self.margin_mm + 0.3):
            alpha, rho = self._aim(configs[i], geo)
            via = self._via_error(configs[i], geo)
            out[i] = (
                (alpha / self.view_half_angle_deg) ** 2
                + ((rho - self._distance) / self._distance) ** 2
                + (via / VIA_TOL_MM) ** 2
                + 0.2 * max(0.0, 3.0 - float(gaps[i]))
            )
        return out

    def _aim(self, c: np.ndarray, geo: ViewGeometry) -> tuple[float, float]:
        """(off-axis angle in degrees, distance in mm) of the viewed point from the camera."""
        pose = self.model.tip_pose(c)
        ray = geo.point - pose[:3, 3]
        rho = float(np.linalg.norm(ray))
        cos = float(np.clip(ray @ pose[:3, 2] / max(rho, 1e-9), -1.0, 1.0))
        return math.degrees(math.acos(cos)), rho

    def _usable(self, c: np.ndarray, geo: ViewGeometry, target: ViewTarget) -> bool:
        alpha, rho = self._aim(c, geo)
        return (
            alpha <= self.view_half_angle_deg
            and 4.0 <= rho <= VIEW_MAX_DISTANCE_FACTOR * self._distance
            and self._via_error(c, geo) <= VIA_TOL_MM
            and self._sees(c, geo, target)
        )

    def _via_error(self, c: np.ndarray, geo: ViewGeometry) -> float:
        """How far the distal misses each crossing (mm-equivalent; <= VIA_TOL_MM passes).

        Measured against the gap's mid-plane: the off-plane offset and 20 x the off-plane
        heading of the distal point nearest the gap centre (the blades are a few tenths of a
        millimetre away), plus what lies beyond 3 mm along the radial (the gap is wide open
        there, between hub and casing), its distance along the channel (the distal must reach
        the gap) and a heading more than 25 deg off the channel."""
        if not geo.crossings:
            return 0.0
        distal = np.asarray(self.model.backbone_points(c, math.ceil(c[2, 2] / 2.0) + 1))[2]
        worst = 0.0
        for cr in geo.crossings:
            k = int(np.argmin(np.linalg.norm(distal - cr.point, axis=1)))
            k = min(max(k, 1), len(distal) - 2)
            t = distal[k + 1] - distal[k - 1]
            t /= np.linalg.norm(t)
            rel = distal[k] - cr.point
            err = (
                abs(float(rel @ cr.normal))
                + 20.0 * abs(float(t @ cr.normal))
                + max(0.0, abs(float(rel @ cr.radial)) - 3.0)
                + abs(float(rel @ cr.direction))
                + 20.0 * max(0.0, VIA_CONE_COS - float(t @ cr.direction))
            )
            worst = max(worst, err)
        return worst

    def _sees(self, c: np.ndarray, geo: ViewGeometry, target: ViewTarget) -> bool:
        """The ray from the camera to the viewed point meets the chosen blade first."""
        tip = self.model.tip_pose(c)[:3, 3]
        hit = self.engine.blade_at_ray(tip, geo.aim - tip)
        return hit is not None and (hit.stage, hit.blade) == (target.stage, target.blade)

    def _goals(
        self,
        geo: ViewGeometry,
        target: ViewTarget,
        rng: np.random.Generator,
        deadline: float,
        start: np.ndarray,
    ) -> list[np.ndarray]:
        """Goal candidates, best first: a uniform batch (and the start: the view may already be
        in sight), then refinement around the best; the start goes first when usable."""
        seeds = [start[None]]
        if geo.crossings:  # a random pose practically never threads a gap: build candidates
            seeds.append(
                crossing_candidates(
                    self.model,
                    geo.crossings[0],
                    kmax=self.kmax,
                    bmax=self.bmax,
                    bore_mm=self.engine.bore_depth_mm,
                )
            )
        uniform = GOAL_SAMPLES // 4 if geo.crossings else GOAL_SAMPLES  # seldom of use there
        batch = np.concatenate([*seeds, self._sample(rng, uniform, None, 1.0)])
        scores = self._scores(batch, geo)
        pool = [(float(sc), c) for sc, c in zip(scores, batch, strict=True) if math.isfinite(sc)]
        pool.sort(key=lambda x: x[0])
        pool = pool[:4]
        for scale in (1.0, 0.6, 0.35, 0.2, 0.1):
            self._check_cancel()
            if not pool or time.perf_counter() > deadline:
                break
            more: list[tuple[float, np.ndarray]] = []
            for _, c in pool[:3]:
                cand = self._sample(rng, REFINE_SAMPLES, c, scale)
                sc = self._scores(cand, geo)
                more += [(float(v), x) for v, x in zip(sc, cand, strict=True) if math.isfinite(v)]
            pool = sorted(pool + more, key=lambda x: x[0])[:4]
        out = [c for _, c in pool if self._usable(c, geo, target)]
        if self._usable(start, geo, target):  # no motion beats a better angle
            out.insert(0, start.copy())
        return out

    # ------------------------------------------------------------------ path

    def _path(self, start: np.ndarray, goal: np.ndarray, geo: ViewGeometry) -> Plan:
        worst = None
        for order in _ORDERS:
            self._check_cancel()
            waypoints, phases = self._phases(start, goal, order)
            dense, at = _densify(self.model, waypoints, MOTION_STEP_MM)
            gaps = self.clearances(dense, CHECK_SPACING_MM)
            k = int(np.argmin(gaps))
            if gaps[k] >= self.margin_mm:
                tips = np.array([self.model.tip_pose(c)[:3, 3] for c in dense])
                pose = self.model.tip_pose(goal)
                hit = self.engine.blade_at_ray(pose[:3, 3], pose[:3, 2])
                seen = f"{self.engine.stages[hit.stage].name} blade {hit.blade}" if hit else ""
                return Plan(
                    geo.label, goal, waypoints, phases, dense, tips, gaps, self.margin_mm,
                    tuple(c.name for c in geo.crossings), seen, 0.0,
                    [f"phase order: {', '.join(order)}"],
                )  # fmt: skip
            phase = next(name for name, end in phases if at[end] >= k)
            where = self.engine.nearest_object(self.points(dense[k], CHECK_SPACING_MM), self.radius)
            if worst is None or gaps[k] > worst[0]:
                worst = (float(gaps[k]), phase, where)
        assert worst is not None
        raise PlanRefused(
            f"every phase order comes too close: best keeps {worst[0]:.2f} mm "
            f"< {self.margin_mm:g} mm margin during '{worst[1]}' near {worst[2]}"
        )

    def _phases(
        self, start: np.ndarray, goal: np.ndarray, order: tuple[str, ...]
    ) -> tuple[list[np.ndarray], list[tuple[str, int]]]:
        c = start.copy()
        waypoints = [c.copy()]
        phases: list[tuple[str, int]] = []

        def add(name: str, nxt: np.ndarray, bend: bool) -> None:
            nonlocal c
            if np.allclose(_u(nxt), _u(c), atol=1e-9) and np.allclose(nxt[:, 2], c[:, 2]):
                return
            steps = 1
            if bend:
                du = _u(nxt) - _u(c)
                steps = max(1, math.ceil(float(np.max(np.abs(du))) / CURVATURE_WAYPOINT))
            for i in range(1, steps + 1):
                waypoints.append(_interp(c, nxt, i / steps))
            phases.append((name, len(waypoints) - 1))
            c = nxt.copy()

        if np.any(start[:, 0] > 0):
            add("straighten", _with(start, rows=(0, 1, 2), kappa=0.0), True)
        for step in order:
            nxt = c.copy()
            if step == "feed proximal":
                nxt[0, 2] = goal[0, 2]
            elif step in ("bend middle", "bend distal"):
                k = 1 if step == "bend middle" else 2
                nxt[k, :2] = goal[k, :2]
            elif step in ("extend middle", "extend distal"):
                k = 1 if step == "extend middle" else 2
                nxt[k, 2] = goal[k, 2]
            add(step, nxt, step.startswith("bend"))
        return waypoints, phases


_ORDERS = (
    ("feed proximal", "bend middle", "extend middle", "bend distal", "extend distal"),
    ("feed proximal", "extend middle", "bend middle", "bend distal", "extend distal"),
    ("bend middle", "feed proximal", "extend middle", "bend distal", "extend distal"),
    ("feed proximal", "bend middle", "extend middle", "extend distal", "bend distal"),
    ("feed proximal", "extend middle", "bend middle", "extend distal", "bend distal"),
)


def _u(c: np.ndarray) -> np.ndarray:
    u: np.ndarray = c[:, :1] * np.column_stack([np.cos(c[:, 1]), np.sin(c[:, 1])])
    return u


def _interp(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    """Linear in the curvature vectors and lengths (no detour through a plane change)."""
    u = (1 - t) * _u(a) + t * _u(b)
    out = np.empty((3, 3))
    out[:, 0] = np.hypot(u[:, 0], u[:, 1])
    phi_b = np.where(b[:, 0] > 0, b[:, 1], a[:, 1])
    out[:, 1] = np.where(out[:, 0] > 1e-12, np.arctan2(u[:, 1], u[:, 0]), phi_b)
    out[:, 2] = (1 - t) * a[:, 2] + t * b[:, 2]
    return out


def _with(c: np.ndarray, rows: Sequence[int], kappa: float) -> np.ndarray:
    out = c.copy()
    out[list(rows), 0] = kappa
    return out


def _densify(
    model: ManipulatorModel, waypoints: list[np.ndarray], step_mm: float
) -> tuple[np.ndarray, list[int]]:
    """Configurations between waypoints such that no backbone point moves more than ``step_mm``
    (checked on 16 points per section), and the dense index of every waypoint."""
    out, at = [waypoints[0]], [0]
    for a, b in itertools.pairwise(waypoints):
        pa = np.asarray(model.backbone_points(a, 16))
        pb = np.asarray(model.backbone_points(b, 16))
        n = max(1, math.ceil(float(np.max(np.linalg.norm(pa - pb, axis=2))) / step_mm))
        out += [_interp(a, b, i / n) for i in range(1, n + 1)]
        at.append(len(out) - 1)
    return np.array(out), at
