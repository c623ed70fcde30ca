"""Lengths, depths and areas in millimetres from marked points of a stereo pair, each with its
uncertainty (motion, marking, matching: ``uncertainty.py``) and a reliability flag.

All points of one pair share the same motion error, so the points are estimated jointly with
it (``joint.py``: the matches' distances off their epipolar curves measure the motion error)
and every measurement is propagated on the one parameter vector
``[motion prior (6), feature pixel in A (2n), match in B (2n)]`` through that estimator:
common errors of two endpoints (most of the motion error) cancel in a length instead of being
added twice, and what the matches tell about the motion narrows every +/-.

The marking error (the click misses the feature by ``mark_px``) moves the surface point the
matcher follows in both views alike (the template is cut round the mark), so it is a lateral
error of the point at its depth, not a disparity error: the estimator triangulates the mark's
ray, and the reported point sits at that distance on the ray of the feature pixel.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ppcm_gui.measurement.joint import JointProblem, JointSolution, joint_matches, problem_for
from ppcm_gui.measurement.stereo import Match, StereoPair, perturbed_relative, triangulate
from ppcm_gui.measurement.uncertainty import MeasuredValue, judge, propagate, second_order

MARK_PX = 0.3  # 1-sigma of the inspector's mark on a zoomed image [assumption]


class Measurements:
    """Length, polyline, depth and area of marked points through ``evaluate`` (the value with
    its propagated uncertainty): shared by :class:`PointSet` (two views) and
    ``multiview.MultiPointSet`` (N views)."""

    def evaluate(
        self, kind: str, fn: Callable[[np.ndarray], float], idx: list[int], unit: str = "mm"
    ) -> MeasuredValue:
        raise NotImplementedError

    def length(self, i: int = 0, j: int = 1) -> MeasuredValue:
        return self.evaluate("length", lambda p: float(np.linalg.norm(p[i] - p[j])), [i, j])

    def polyline(self, idx: list[int]) -> MeasuredValue:
        if len(idx) < 2:
            raise ValueError(f"polyline of {len(idx)} points: need >= 2")
        return self.evaluate(
            "polyline", lambda p: float(np.linalg.norm(np.diff(p[idx], axis=0), axis=1).sum()), idx
        )

    def depth(self, plane: list[int], point: int) -> MeasuredValue:
        """Distance of ``point`` from the best-fit plane of the ``plane`` points (>= 3)."""
        if len(plane) < 3:
            raise ValueError(f"plane of {len(plane)} points: need >= 3")
        return self.evaluate(
            "depth", lambda p: point_plane_distance(p[plane], p[point]), [*plane, point]
        )

    def area(self, idx: list[int]) -> MeasuredValue:
        """Area of the polygon through the points (in order, >= 3), on its best-fit plane."""
        if len(idx) < 3:
            raise ValueError(f"area of {len(idx)} points: need >= 3")
        return self.evaluate("area", lambda p: polygon_area(p[idx]), idx, unit="mm²")


@dataclass
class PointSet(Measurements):
    """Marked points of one stereo pair, matched in B, ready to measure."""

    pair: StereoPair
    uv_a: np.ndarray  # (n, 2)
    matches: list[Match]
    mark_px: float = MARK_PX

    @classmethod
    def mark(
        cls, pair: StereoPair, uv_a: ArrayLike, *, mark_px: float = MARK_PX, **kw: Any
    ) -> PointSet:
        uv = np.atleast_2d(np.asarray(uv_a, dtype=float)).reshape(-1, 2)
        return cls(pair, uv, joint_matches(pair, uv, **kw), mark_px)

    @property
    def n(self) -> int:
        return len(self.uv_a)

    @property
    def views(self) -> tuple[StereoPair, ...]:
        """The further views (one: B), as ``multiview.MultiPointSet`` has them."""
        return (self.pair,)

    @property
    def all_found(self) -> bool:
        return all(m.ok for m in self.matches)

    def point_ok(self, i: int) -> bool:
        """Whether mark ``i``'s match is trusted."""
        return self.matches[i].ok

    def theta(self) -> np.ndarray:
        uvb = np.array([m.uv_b for m in self.matches]).reshape(-1)
        return np.concatenate([np.zeros(6), self.uv_a.reshape(-1), uvb])

    def blocks(self) -> dict[str, np.ndarray]:
        """Parameter covariance per source (same shape each; their sum is the total)."""
        n = self.n
        size = 6 + 4 * n
        out = {k: np.zeros((size, size)) for k in ("motion", "marking", "matching")}
        out["motion"][:6, :6] = self.pair.motion_cov
        ia = np.arange(6, 6 + 2 * n)
        out["marking"][ia, ia] = self.mark_px**2
        for i, m in enumerate(self.matches):
            j = 6 + 2 * n + 2 * i
            out["matching"][j : j + 2, j : j + 2] = m.cov_px
        return out

    @cached_property
    def problem(self) -> JointProblem:
        return problem_for(self.pair, self.uv_a, self.matches)

    @cached_property
    def solution(self) -> JointSolution:
        """The joint estimate at the measured values (motion error, depths, posterior)."""
        uvb = np.array([m.uv_b for m in self.matches], float).reshape(self.n, 2)
        return self.problem.solve(np.zeros(6), uvb)

    @property
    def consistent(self) -> bool:
        """Whether the matches agree with the motion model (chi-square of the joint fit)."""
        return self.solution.consistent

    @cached_property
    def _sensitivity(self) -> np.ndarray:
        uvb = np.array([m.uv_b for m in self.matches], float).reshape(self.n, 2)
        return self.problem.motion_sensitivity(self.solution, uvb)

    def motion_estimate(self, theta: np.ndarray | None = None) -> np.ndarray:
        """The estimated motion error (6,) for the inputs ``theta``: the joint fit at the
        measured values, first order around it elsewhere (``motion_sensitivity``)."""
        ref = self.solution.delta
        if theta is None:
            return ref
        n = self.n
        d = np.concatenate([theta[:6], theta[6 + 2 * n :]]) - np.concatenate(
            [np.zeros(6), self.theta()[6 + 2 * n :]]
        )
        k = self._sensitivity
        use = np.any(k != 0.0, axis=0)
        out: np.ndarray = ref + k[:, use] @ d[use]
        return out

    @cached_property
    def _mark_rays(self) -> np.ndarray:
        da = self.pair.camera.unproject(self.uv_a)
        out: np.ndarray = da / np.linalg.norm(da, axis=1, keepdims=True)
        return out

    def points_cam(self, theta: np.ndarray | None = None) -> np.ndarray:
        """Points (n, 3) in the camera-A frame: each match triangulated (midpoint) with view B
        at the estimated true pose (the measured one corrected by the joint fit's motion
        error), the mark's ray for the depth and the feature pixel's ray for the direction."""
        n = self.n
        th = self.theta() if theta is None else np.asarray(theta, float)
        r, t = perturbed_relative(self.pair.relative, self.motion_estimate(theta))
        cam = self.pair.camera
        da = self._mark_rays
        db = cam.unproject(th[6 + 2 * n : 6 + 4 * n].reshape(n, 2)) @ r.T
        depth = np.einsum("ij,ij->i", triangulate(da, np.broadcast_to(t, (n, 3)), db), da)
        rays = cam.unproject(th[6 : 6 + 2 * n].reshape(n, 2))
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        pts: np.ndarray = depth[:, None] * rays
        return pts

    def points_base(self) -> np.ndarray:
        p = self.points_cam()
        pose = np.asarray(self.pair.pose_a, float)
        out: np.ndarray = p @ pose[:3, :3].T + pose[:3, 3]
        return out

    def point_sigma_mm(self) -> np.ndarray:
        """1-sigma position error of each point (n,), all sources (first order)."""
        total = self._total()
        _, cov, _ = propagate(lambda th: self.points_cam(th).reshape(-1), self.theta(), total)
        blocks = cov.reshape(self.n, 3, self.n, 3)
        sd: np.ndarray = np.sqrt(np.einsum("iaia->i", blocks))
        return sd

    def _total(self) -> np.ndarray:
        blocks = list(self.blocks().values())
        total: np.ndarray = np.sum(blocks, axis=0)
        return total

    def evaluate(
        self, kind: str, fn: Callable[[np.ndarray], float], idx: list[int], unit: str = "mm"
    ) -> MeasuredValue:
        """Value of ``fn(points)`` with its propagated uncertainty and reliability."""
        if not idx or max(idx) >= self.n or min(idx) < 0:
            raise ValueError(f"point indices {idx!r}: allowed 0..{self.n - 1}")

        def f(th: np.ndarray) -> np.ndarray:
            return np.array([fn(self.points_cam(th))])

        blocks = self.blocks()
        total = self._total()
        value, cov, jac = propagate(f, self.theta(), total)
        budget = {k: float(np.sqrt(max((jac @ b @ jac.T)[0, 0], 0.0))) for k, b in blocks.items()}
        # Curvature term and bias (as mean-square error about the value), see second_order.
        extra, bias = second_order(f, self.theta(), total)
        budget["nonlinearity"] = float(np.sqrt(extra + bias * bias))
        sigma = float(np.sqrt(cov[0, 0] + extra + bias * bias))
        ok = all(self.matches[i].ok for i in idx)
        return judge(
            kind, float(value[0]), sigma, budget, unit=unit, match_ok=ok, consistent=self.consistent
        )


def plane_fit(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(centroid, unit normal) of the least-squares plane."""
    c = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - c)
    return c, vt[-1]


def point_plane_distance(plane_pts: np.ndarray, p: np.ndarray) -> float:
    c, n = plane_fit(plane_pts)
    return float(abs((p - c) @ n))


def polygon_area(pts: np.ndarray) -> float:
    _, n = plane_fit(pts)
    s = np.sum(np.cross(pts, np.roll(pts, -1, axis=0)), axis=0)
    return float(0.5 * abs(s @ n))
