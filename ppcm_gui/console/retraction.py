"""Follow-the-leader retraction: record the insertion path, then drive it backwards.

The path is kept in configuration space (decimated, bounded memory) with a metric that makes a
curvature change and a length change comparable (:func:`path_distance`).
"""

from __future__ import annotations

import math

import numpy as np

from ppcm_gui.console.rates import (
    POLL_DT_S,
    S_DEADBAND,
    RateLimits,
    check_configuration,
    curvature_vectors,
    rates_from_udot,
    stick,
)
from ppcm_gui.core.config import ControlConfig

#: Retraction path metric: a curvature change |du| counts as the tip displacement it causes on a
#: 100 mm arc, ell^2 |du| / 2 (mm), so one spacing is comparable in bend and in length.
CURVATURE_SCALE_MM2 = 5000.0


def path_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Configuration-space distance (mm-equivalent): CURVATURE_SCALE_MM2 |du| and |ds|."""
    du = curvature_vectors(a) - curvature_vectors(b)
    ds = a[:, 2] - b[:, 2]
    return float(
        math.sqrt(float(np.sum(du * du)) * CURVATURE_SCALE_MM2**2 + float(np.sum(ds * ds)))
    )


class PathRecorder:
    """The insertion path in configuration space, decimated and of bounded memory.

    A configuration is kept when it is at least ``spacing`` (mm-equivalent, :func:`path_distance`)
    from the last kept one. When ``max_points`` is reached every other point is dropped and the
    spacing doubled, so the start and the whole path survive, only more coarsely.
    """

    def __init__(self, spacing: float = 1.0, max_points: int = 4096) -> None:
        if not (math.isfinite(spacing) and spacing > 0.0):
            raise ValueError(f"spacing = {spacing!r}: expected a finite value > 0")
        if isinstance(max_points, bool) or not isinstance(max_points, int) or max_points < 4:
            raise ValueError(f"max_points = {max_points!r}: expected an integer >= 4")
        self.spacing = float(spacing)
        self.max_points = max_points
        self.points: list[np.ndarray] = []

    def __len__(self) -> int:
        return len(self.points)

    def clear(self) -> None:
        self.points.clear()

    def add(self, C: object) -> bool:
        """Offer a measured configuration; True if it was kept."""
        arr = check_configuration(C).copy()
        if self.points and path_distance(arr, self.points[-1]) < self.spacing:
            return False
        self.points.append(arr)
        if len(self.points) >= self.max_points:
            last = self.points[-1]
            self.points = self.points[::2]
            if self.points[-1] is not last:
                self.points.append(last)
            self.spacing *= 2.0
        return True


class Retraction:
    """Follow-the-leader retraction: drive the recorded path backwards to its start.

    :meth:`velocity` heads for the newest remaining waypoint within the rate limits (times the
    operator's ``speed`` in [0, 1]) and pops it once within ``tolerance``; the start is the last
    target, after which :attr:`done` is set. Waypoints are popped from the recorder itself, so a
    partial retraction followed by new driving records on from where the robot is.
    """

    def __init__(
        self,
        recorder: PathRecorder,
        control: ControlConfig,
        *,
        tolerance: float | None = None,
        dt: float = POLL_DT_S,
    ) -> None:
        self.recorder = recorder
        self.limits = RateLimits.from_control(control)
        self.tolerance = recorder.spacing / 2.0 if tolerance is None else float(tolerance)
        if not self.tolerance > 0.0:
            raise ValueError(f"tolerance = {tolerance!r}: expected > 0")
        self.dt = dt

    @property
    def done(self) -> bool:
        return not self.recorder.points

    def velocity(self, C: object, speed: float = 1.0) -> np.ndarray:
        arr = check_configuration(C)
        points = self.recorder.points
        speed = stick("speed", speed)
        if speed < 0.0:
            raise ValueError(f"speed = {speed!r}: out of range, allowed [0, 1]")
        while points and path_distance(arr, points[-1]) < self.tolerance:
            if len(points) == 1:
                points.pop()
                return np.zeros((3, 3))
            points.pop()
        if not points or speed == 0.0:
            return np.zeros((3, 3))
        target = points[-1]
        udot = (curvature_vectors(target) - curvature_vectors(arr)) / self.dt
        ds = target[:, 2] - arr[:, 2]
        sdot = np.zeros(3)
        k = int(np.argmax(np.abs(ds)))
        if abs(ds[k]) >= S_DEADBAND * self.tolerance:
            sdot[k] = ds[k] / self.dt  # one section's length at a time (worker rule)
        cdot = rates_from_udot(arr, udot, sdot, self.limits)
        return cdot * speed
