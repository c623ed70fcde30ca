"""Measure mode's sequence on the robot: mark -> move -> settle -> grab -> match -> triangulate
-> return the tip. Qt-free; the console's timer (or a lock-step test) calls :meth:`update` with
every snapshot and the newest camera frame and sends the commands it returns.

No new worker command: the baseline move and the return are ``GoToConfiguration`` (the worker's
rate limits, limit checks and clearance guard apply; curvatures only, see ``baseline_move``).
The camera poses are the *measured* ones (the controller's configuration estimate, averaged
over a window while the robot is still: its load-cell noise averages out), and the motion
covariance comes from the kinematic model and the tendon state at both views
(``motion_error``), so every result carries the robot's real pose uncertainty.

Phases: ``SETTLE_A`` (robot still, view-A pose averaged), ``MOVING`` (commanded configuration
on its way to view B), ``SETTLE_B`` (wait, then average B), ``GRAB`` (first frame taken inside
B's window), ``RETURNING`` (back to view A's commanded configuration), then ``DONE``; any safe
stop, refusal or timeout ends in ``FAILED`` with a stop (and the return when the tip had moved).

Third view (multi-baseline stereo, ``multiview.py``): when the pair's result needs it
(``multiview.needs_third_view``: a mark not trusted, an inconsistent fit or an unreliable result
through the marks), the sequence runs once more from view A with a move about perpendicular
to the first (``plan_baseline(across=...)``): MOVING, SETTLE_B, GRAB (view C), RETURNING, and
the points are matched over both views. The matching runs on ``executor`` when one is given
(measure mode: a worker thread, so the GUI thread never waits on it; the robot returns to A
meanwhile), and its result is collected by a later ``update`` call in the caller's thread.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, Future
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.core import commands as cmd
from ppcm_gui.core.camera_model import MountedCamera
from ppcm_gui.measurement.baseline import (
    MAX_BASELINE_MM,
    MIN_BASELINE_MM,
    ClearanceFn,
    baseline_length,
    plan_baseline,
)
from ppcm_gui.measurement.baseline_move import baseline_configuration
from ppcm_gui.measurement.measure import PointSet
from ppcm_gui.measurement.motion_error import KinematicMotionError, TendonErrorModel
from ppcm_gui.measurement.multiview import MultiPointSet, needs_third_view
from ppcm_gui.measurement.stereo import Match, StereoPair

Array = NDArray[np.float64]
#: A configuration is reached when the commanded one is this close (curvature vector, 1/mm).
U_TOL_PER_MM = 2e-5
#: The robot counts as still when no configuration velocity is in force (the tension PID
#: keeps trimming tendons at rest, so tendon speeds are no test).
STILL_CDOT = 1e-9
#: ...and its measured tip drifts slower than this (mm/s, the fitted slope over the window: the
#: plant creeps for a while after the commanded configuration has stopped).
DRIFT_MAX_MM_S = 0.3


class Phase(enum.Enum):
    SETTLE_A = "settle A"
    MOVING = "moving"
    SETTLE_B = "settle B"
    GRAB = "grab B"
    RETURNING = "returning"
    DONE = "done"
    FAILED = "failed"


def _no_clearance(_points: Array, _radius: float) -> float:
    return math.inf


@dataclass(frozen=True)
class AcquisitionSettings:
    settle_s: float = 0.5  # wait after the commanded configuration has arrived
    average_s: float = 1.0  # then average the measured pose this long
    timeout_s: float = 45.0  # the whole sequence, a third view included
    radius_mm: float = 1.0  # the tip's radius for the clearance check of the move
    margin_mm: float = 0.5
    distance_mm: float = 20.0  # guess of the feature distance (sets the baseline length)
    baseline_ratio: float = 0.12
    baseline_mm: float | None = None  # the inspector's choice; None: ratio x distance
    third_view: bool = True  # take view C when the pair's result needs it

    def length_mm(self) -> float:
        if self.baseline_mm is None:
            return baseline_length(self.distance_mm, self.baseline_ratio)
        if not (MIN_BASELINE_MM <= self.baseline_mm <= MAX_BASELINE_MM):
            raise ValueError(
                f"baseline_mm = {self.baseline_mm!r}: allowed "
                f"[{MIN_BASELINE_MM}, {MAX_BASELINE_MM}]"
            )
        return float(self.baseline_mm)


@dataclass
class _Window:
    start: float
    times: list[float] = field(default_factory=list)
    tips: list[Array] = field(default_factory=list)
    configs: list[Array] = field(default_factory=list)
    tensions: list[Array] = field(default_factory=list)
    rates: list[Array] = field(default_factory=list)

    def add(self, snap: Any, now: float) -> None:
        self.times.append(now)
        self.tips.append(np.asarray(snap.tip_pose, dtype=float))
        self.configs.append(np.asarray(snap.configuration, dtype=float))
        self.tensions.append(np.asarray(snap.tendon_tension_n, dtype=float))
        self.rates.append(np.asarray(snap.tendon_velocity_mm_s, dtype=float))

    def _fit(self) -> tuple[Array, Array, float]:
        """Least-squares line through the tip positions: (mean, slope per s, mean time)."""
        t = np.asarray(self.times)
        p = np.array([tip[:3, 3] for tip in self.tips])
        tm = float(t.mean())
        dt = t - tm
        den = float(dt @ dt)
        slope = (dt @ (p - p.mean(axis=0))) / den if den > 0 else np.zeros(3)
        return p.mean(axis=0), slope, tm

    def drift_mm_s(self) -> float:
        return float(np.linalg.norm(self._fit()[1])) if len(self.times) > 2 else 0.0

    def pose(self, at: float | None = None) -> Array:
        """Mean tip pose (rotation: the nearest rotation to the mean matrix); with ``at``, the
        position from the window's line fit at that time (a slow creep is followed, not
        averaged into a bias)."""
        t = np.mean(self.tips, axis=0)
        if at is not None and len(self.times) > 2:
            mean, slope, tm = self._fit()
            t[:3, 3] = mean + slope * (at - tm)
        u, _, vt = np.linalg.svd(t[:3, :3])
        r = u @ vt
        if np.linalg.det(r) < 0:
            u[:, -1] *= -1
            r = u @ vt
        out: Array = np.eye(4)
        out[:3, :3] = r
        out[:3, 3] = t[:3, 3]
        return out

    def configuration(self) -> Array:
        c = np.array(self.configs)
        u = c[:, :, 0:1] * np.stack([np.cos(c[:, :, 1]), np.sin(c[:, :, 1])], axis=-1)
        um = u.mean(axis=0)
        kappa = np.hypot(um[:, 0], um[:, 1])
        phi = np.where(kappa > 1e-12, np.arctan2(um[:, 1], um[:, 0]), c[-1, :, 1])
        out: Array = np.column_stack([kappa, phi, c[:, :, 2].mean(axis=0)])
        return out


def reached(commanded: Array, goal: Array) -> bool:
    c, g = np.asarray(commanded, float), np.asarray(goal, float)
    uc = c[:, :1] * np.column_stack([np.cos(c[:, 1]), np.sin(c[:, 1])])
    ug = g[:, :1] * np.column_stack([np.cos(g[:, 1]), np.sin(g[:, 1])])
    return bool(
        np.all(np.abs(uc - ug) <= U_TOL_PER_MM) and np.all(np.abs(c[:, 2] - g[:, 2]) < 0.05)
    )


def _goto(c: Array) -> cmd.GoToConfiguration:
    rows = np.asarray(c, dtype=float).reshape(3, 3)
    return cmd.GoToConfiguration(tuple((float(r[0]), float(r[1]), float(r[2])) for r in rows))


class StereoAcquisition:
    """One stereo-from-motion acquisition (see the module docstring)."""

    def __init__(
        self,
        model: ManipulatorModel,
        camera: MountedCamera,
        tendons: TendonErrorModel,
        image_a: np.ndarray,
        marks: Sequence[Sequence[float]],
        now: float,
        *,
        clearance: ClearanceFn | None = None,
        settings: AcquisitionSettings | None = None,
        noise_dn: float = 2.0,
        kappa_max: Array | None = None,
        log: Callable[[str], None] | None = None,
        executor: Executor | None = None,
    ) -> None:
        self.model = model
        self.camera = camera
        self.motion = KinematicMotionError(model, tendons, np.asarray(camera.T_tip_camera))
        self.image_a = image_a
        self.marks: Array = np.atleast_2d(np.asarray(marks, dtype=float)).reshape(-1, 2)
        if len(self.marks) < 1:
            raise ValueError("measure: mark at least one point in view A")
        self.clearance: ClearanceFn = clearance or _no_clearance
        self.clearance_checked = clearance is not None
        self.settings = settings or AcquisitionSettings()
        self.noise_dn = noise_dn
        self.kappa_max = kappa_max
        self.phase = Phase.SETTLE_A
        self.failure = ""
        self.log: list[str] = []
        self._log = log
        self._t0 = now
        self._window = _Window(now)
        self._a: _Window | None = None
        self._b: _Window | None = None
        self._cmd_a: Array | None = None
        self._goal: Array | None = None
        self._phase_t = now
        self._stop_sent = False
        self.pair: StereoPair | None = None
        self.pair_c: StereoPair | None = None
        self.points: PointSet | MultiPointSet | None = None
        self.baseline_move: Array | None = None
        self.baseline_move_c: Array | None = None
        self.view = "B"  # the view the move is for
        self._executor = executor
        self._job: Future[Any] | None = None

    # ------------------------------------------------------------------ helpers
    def _note(self, text: str) -> None:
        self.log.append(text)
        if self._log is not None:
            self._log(text)

    def _fail(self, reason: str, *, return_tip: bool = True) -> list[cmd.Command]:
        """Stop; take the tip back to view A unless ``return_tip`` is False (a safe stop or an
        emergency stop: nothing but the stop is sent, the operator drives from there)."""
        moved = self.phase in (Phase.MOVING, Phase.SETTLE_B, Phase.GRAB)
        self.phase = Phase.FAILED
        self.failure = reason
        out: list[cmd.Command] = [cmd.StopMotion()]
        if moved and return_tip and self._cmd_a is not None:
            out.append(_goto(self._cmd_a))  # take the tip back to where the inspector had it
            self._note(f"measurement failed: {reason}; returning the tip to view A")
        elif moved:
            self._note(f"measurement failed: {reason}; the tip stays where it stopped")
        else:
            self._note(f"measurement failed: {reason}")
        return out

    def cancel(self, *, return_tip: bool = True) -> list[cmd.Command]:
        """The operator's cancel (returns the tip) or emergency stop (``return_tip=False``)."""
        if self.phase in (Phase.DONE, Phase.FAILED):
            return []
        return self._fail("cancelled by the operator", return_tip=return_tip)

    @property
    def busy(self) -> bool:
        return self.phase not in (Phase.DONE, Phase.FAILED)

    # ------------------------------------------------------------------ the loop
    def update(self, snapshot: Any, frame: Any, now: float) -> list[cmd.Command]:
        """Commands for this tick; ``frame`` has ``image`` and ``t`` (the newest camera frame)."""
        if not self.busy or snapshot is None:
            return []
        if snapshot.safe_stop is not None:
            detail = snapshot.safe_stop.detail or snapshot.safe_stop.cause
            return self._fail(f"safe stop: {detail}", return_tip=False)
        for message in snapshot.messages:
            if message.startswith("GoToConfiguration refused"):
                return self._fail(message)
        if now - self._t0 > self.settings.timeout_s:
            return self._fail(f"timed out in phase {self.phase.value}")
        still = float(np.max(np.abs(snapshot.velocity_cmd))) <= STILL_CDOT
        s = self.settings
        if self.phase is Phase.SETTLE_A:
            if not still:
                self._window = _Window(now)  # the robot must be still while A is averaged
                if not self._stop_sent:
                    self._stop_sent = True
                    self._note("waiting for the robot to stand still")
                    return [cmd.StopMotion()]
                return []
            self._window.add(snapshot, now)
            if now - self._window.start >= s.average_s:
                if self._window.drift_mm_s() > DRIFT_MAX_MM_S:
                    self._window = _Window(now)  # still creeping: average again
                    return []
                return self._plan(snapshot, now)
        elif self.phase is Phase.MOVING:
            if self._goal is not None and reached(snapshot.commanded, self._goal):
                self.phase, self._phase_t = Phase.SETTLE_B, now
        elif self.phase is Phase.SETTLE_B:
            if now - self._phase_t < s.settle_s or not still:
                self._window = _Window(now)
                return []
            self._window.add(snapshot, now)
            if now - self._window.start >= s.average_s:
                if self._window.drift_mm_s() > DRIFT_MAX_MM_S:
                    self._window = _Window(now)
                    return []
                self.phase = Phase.GRAB
        elif self.phase is Phase.GRAB:
            self._window.add(snapshot, now)
            if frame is not None and frame.t >= self._window.start and still:
                return self._grab(frame)
        elif (
            self.phase is Phase.RETURNING
            and self._cmd_a is not None
            and reached(snapshot.commanded, self._cmd_a)
        ):
            if self._job is not None:
                if not self._job.done():
                    return []  # the tip is back; the matching is still running
                job, self._job = self._job, None
                try:
                    self.points = job.result()
                except Exception as exc:
                    return self._fail(f"matching failed: {exc}")
                self._matched()
            if (
                self.view == "B"
                and s.third_view
                and self.points is not None
                and needs_third_view(self.points)
            ):
                self.view = "C"
                self._window = _Window(now)
                return self._plan(snapshot, now)
            self.phase = Phase.DONE
            self._note("measurement done; tip back at view A")
        return []

    def _plan(self, snapshot: Any, now: float) -> list[cmd.Command]:
        if self.view == "B":
            self._a = self._window
            self._cmd_a = np.asarray(snapshot.commanded, dtype=float)
        assert self._a is not None and self._cmd_a is not None
        pose_a = self.camera.camera_pose(self._a.pose())
        try:
            length = self.settings.length_mm()
            plan = plan_baseline(
                pose_a,
                self.clearance,
                length_mm=length,
                radius_mm=self.settings.radius_mm,
                margin_mm=self.settings.margin_mm,
                image=self.image_a,
                marks=self.marks,
                across=self.baseline_move if self.view == "C" else None,
            )
            goal = baseline_configuration(
                self.model,
                self._a.configuration(),
                plan.move_base,
                mount=np.asarray(self.camera.T_tip_camera),
                kappa_max=self.kappa_max,
            )
        except ValueError as exc:
            return self._fail(str(exc))
        # The move is solved from the measured configuration; command it relative to the
        # commanded one so the controller's standing offset does not become a jump.
        goal = self._cmd_a + (goal - self._a.configuration())
        if self.view == "B":
            self.baseline_move = plan.move_base
        else:
            self.baseline_move_c = plan.move_base
        self._goal = goal
        self.phase, self._phase_t = Phase.MOVING, now
        note = "" if self.clearance_checked else " (no engine model: clearance not checked)"
        why = "" if self.view == "B" else ", across the first baseline (view B was not enough)"
        self._note(f"moving the tip {length:.1f} mm sideways for view {self.view}{why}{note}")
        return [_goto(goal)]

    def _grab(self, frame: Any) -> list[cmd.Command]:
        assert self._a is not None and self._cmd_a is not None
        self._b = self._window
        a, b = self._a, self._b
        pose_a = self.camera.camera_pose(a.pose())
        pose_b = self.camera.camera_pose(b.pose(at=float(frame.t)))
        n = min(len(a.tips), len(b.tips))
        cov = self.motion.covariance(
            a.configuration(),
            b.configuration(),
            np.mean(a.tensions, axis=0),
            np.mean(b.tensions, axis=0),
            rate_a=np.mean(a.rates, axis=0),  # net drift: the tension PID's trimming averages out
            rate_b=np.mean(b.rates, axis=0),
            n_samples=n,
        )
        view = StereoPair(
            self.image_a, np.asarray(frame.image), pose_a, pose_b, self.camera.camera, cov,
            self.noise_dn,
        )  # fmt: skip
        if self.view == "B":
            self.pair = view
            job: Callable[[], Any] = partial(PointSet.mark, view, self.marks)
        else:
            assert self.pair is not None and self.points is not None
            self.pair_c = view
            assert isinstance(self.points, PointSet)
            known: list[list[Match] | None] = [list(self.points.matches)]
            job = partial(MultiPointSet.mark, (self.pair, view), self.marks, known=known)
        self.phase = Phase.RETURNING
        if self._executor is None:
            self.points = job()
            self._matched()
        else:
            self._job = self._executor.submit(job)
            self._note(f"view {self.view} taken ({view.baseline_mm:.2f} mm baseline); matching")
        return [_goto(self._cmd_a)]

    def _matched(self) -> None:
        assert self.points is not None
        found = sum(self.points.point_ok(i) for i in range(self.points.n))
        self._note(
            f"view {self.view} matched ({len(self.points.views)} baseline(s), {found}/"
            f"{len(self.marks)} points found); returning the tip"
        )
