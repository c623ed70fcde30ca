"""Multi-baseline stereo: view A and two or more further views (B, C, ...) of the same marks.

Why: with one baseline the remaining ambiguity of a mark is *along* its epipolar curve
(repeated texture at other depths), which no motion estimate narrows, and a length's scale is
limited by the along-baseline error of the one move. A second view displaced in another
direction (about perpendicular in the image) puts a rival of one curve off the other
(Okutomi-Kanade: the matching evidence of all baselines summed over the A-ray's depth), and its
motion is an independent draw of the motion model, so the along-baseline scale errors of the
two moves partly average.

- ``multi_matches``: each view's marks matched as a pair (``joint.joint_matches``: prior band,
  posterior band, hypotheses), then across views: a mark trusted in one view gives its depth
  on the A-ray (+- that view's motion and match error); the other views are searched only in
  that depth window (a rival at another depth is outside it). A mark trusted in no view: each
  candidate of one view (best and rivals) is a depth hypothesis, searched in the others'
  windows and back; exactly one surviving depth is accepted.
- ``MultiJointProblem``: the joint bundle adjustment of ``joint.JointProblem`` over all views:
  unknowns each view's motion error (6 per view, each with its own prior) and each point's
  distance along its A-ray, observations every used match. With one view it is
  ``JointProblem`` exactly.
- ``MultiPointSet``: the points (each view's midpoint depth with its corrected pose, combined
  with inverse-variance weights fixed at the fit) and every result propagated on
  ``[motion priors (6 per view), marks in A (2n), matches (2n per view)]``. With one view it
  is ``measure.PointSet`` exactly.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ppcm_gui.measurement.joint import problem_for
from ppcm_gui.measurement.measure import MARK_PX, Measurements, PointSet
from ppcm_gui.measurement.multiview_fit import (
    MultiJointProblem,
    MultiSolution,
    check_views,
    used_matches,
)
from ppcm_gui.measurement.multiview_match import multi_matches
from ppcm_gui.measurement.stereo import Match, StereoPair, perturbed_relative, triangulate
from ppcm_gui.measurement.uncertainty import MeasuredValue, judge, propagate, second_order

__all__ = ["MultiPointSet", "check_views", "mark_views", "multi_matches", "needs_third_view"]


@dataclass
class MultiPointSet(Measurements):
    """Marked points of view A matched in every further view, ready to measure."""

    views: tuple[StereoPair, ...]
    uv_a: np.ndarray  # (n, 2)
    matches: list[list[Match]]  # [view][mark]
    mark_px: float = MARK_PX

    @classmethod
    def mark(
        cls,
        views: Sequence[StereoPair],
        uv_a: ArrayLike,
        *,
        mark_px: float = MARK_PX,
        known: Sequence[list[Match] | None] = (),
        **kw: Any,
    ) -> MultiPointSet:
        """Match the marks in every view (``known``: the matches of the first views already
        found as pairs, e.g. view B's before view C was taken) and keep them."""
        vs = check_views(views)
        uv = np.atleast_2d(np.asarray(uv_a, dtype=float)).reshape(-1, 2)
        return cls(vs, uv, multi_matches(vs, uv, known=known, **kw), mark_px)

    @property
    def n(self) -> int:
        return len(self.uv_a)

    @property
    def m(self) -> int:
        return len(self.views)

    @property
    def pair(self) -> StereoPair:
        """View A and B (what a two-view consumer shows)."""
        return self.views[0]

    def point_ok(self, i: int) -> bool:
        """Whether mark ``i`` has a trusted match in at least one view."""
        return any(self.matches[k][i].ok for k in range(self.m))

    @property
    def all_found(self) -> bool:
        return all(self.point_ok(i) for i in range(self.n))

    @cached_property
    def _uv(self) -> np.ndarray:
        return used_matches(self.matches)

    def theta(self) -> np.ndarray:
        uv = np.nan_to_num(self._uv, nan=0.0)
        return np.concatenate([np.zeros(6 * self.m), self.uv_a.reshape(-1), uv.reshape(-1)])

    def blocks(self) -> dict[str, np.ndarray]:
        n, m = self.n, self.m
        size = 6 * m + 2 * n + 2 * n * m
        out = {k: np.zeros((size, size)) for k in ("motion", "marking", "matching")}
        for k, p in enumerate(self.views):
            out["motion"][6 * k : 6 * k + 6, 6 * k : 6 * k + 6] = p.motion_cov
        ia = np.arange(6 * m, 6 * m + 2 * n)
        out["marking"][ia, ia] = self.mark_px**2
        base = 6 * m + 2 * n
        for k in range(m):
            for i, mt in enumerate(self.matches[k]):
                if np.all(np.isfinite(self._uv[k, i])):
                    j = base + 2 * n * k + 2 * i
                    out["matching"][j : j + 2, j : j + 2] = mt.cov_px
        return out

    @cached_property
    def problem(self) -> MultiJointProblem:
        return MultiJointProblem(
            [problem_for(p, self.uv_a, self.matches[k]) for k, p in enumerate(self.views)]
        )

    @cached_property
    def solution(self) -> MultiSolution:
        return self.problem.solve(np.zeros((self.m, 6)), self._uv)

    @property
    def consistent(self) -> bool:
        return self.solution.consistent

    @cached_property
    def _sensitivity(self) -> np.ndarray:
        return self.problem.motion_sensitivity(self.solution, self._uv)

    def motion_estimate(self, theta: np.ndarray | None = None) -> np.ndarray:
        """(m, 6) estimated motion errors for ``theta``: the fit, first order around it."""
        ref = self.solution.delta
        if theta is None:
            return ref
        m, n = self.m, self.n
        th0 = self.theta()
        d = np.concatenate([theta[: 6 * m], theta[6 * m + 2 * n :]]) - np.concatenate(
            [np.zeros(6 * m), th0[6 * m + 2 * n :]]
        )
        k = self._sensitivity
        use = np.any(k != 0.0, axis=0)
        out: np.ndarray = ref + (k[:, use] @ d[use]).reshape(m, 6)
        return out

    @cached_property
    def _mark_rays(self) -> np.ndarray:
        da = self.views[0].camera.unproject(self.uv_a)
        out: np.ndarray = da / np.linalg.norm(da, axis=1, keepdims=True)
        return out

    def _view_depths(self, theta: np.ndarray, deltas: np.ndarray) -> np.ndarray:
        """(m, n) midpoint depth along each mark ray from each view (nan: no used match)."""
        m, n = self.m, self.n
        cam = self.views[0].camera
        da = self._mark_rays
        out = np.full((m, n), np.nan)
        base = 6 * m + 2 * n
        for k, p in enumerate(self.views):
            rows = np.flatnonzero(np.all(np.isfinite(self._uv[k]), axis=1))
            if not len(rows):
                continue
            r, t = perturbed_relative(p.relative, deltas[k])
            uvk = theta[base + 2 * n * k : base + 2 * n * (k + 1)].reshape(n, 2)[rows]
            db = cam.unproject(uvk) @ r.T
            pts = triangulate(da[rows], np.broadcast_to(t, (len(rows), 3)), db)
            out[k, rows] = np.einsum("ij,ij->i", pts, da[rows])
        return out

    @cached_property
    def weights(self) -> np.ndarray:
        """(m, n) inverse-variance weights of each view's depth (rows sum to 1 per mark),
        fixed at the fit: each view's depth variance from its posterior motion and its
        match (first order)."""
        m, n = self.m, self.n
        th0 = self.theta()
        d0 = self.solution.delta
        var = np.full((m, n), np.inf)
        z0 = self._view_depths(th0, d0)
        base = 6 * m + 2 * n
        for k in range(m):
            cov_k = self.solution.view_cov(k)
            sd = np.sqrt(np.maximum(np.diag(cov_k), 1e-30))
            jd = np.zeros((n, 6))
            for j in range(6):
                dd = np.zeros((m, 6))
                dd[k, j] = 1e-2 * sd[j]
                jd[:, j] = (
                    self._view_depths(th0, d0 + dd)[k] - self._view_depths(th0, d0 - dd)[k]
                ) / (2e-2 * sd[j])
            for i in range(n):
                if not np.isfinite(z0[k, i]):
                    continue
                ju = np.zeros(2)
                for a in range(2):
                    dt = np.zeros_like(th0)
                    dt[base + 2 * n * k + 2 * i + a] = 1e-3
                    ju[a] = (
                        self._view_depths(th0 + dt, d0)[k, i]
                        - self._view_depths(th0 - dt, d0)[k, i]
                    ) / 2e-3
                v = jd[i] @ cov_k @ jd[i] + ju @ self.matches[k][i].cov_px @ ju
                var[k, i] = max(float(v), 1e-18)
        w = 1.0 / var
        tot = w.sum(axis=0)
        out: np.ndarray = np.where(tot > 0, w / np.where(tot > 0, tot, 1.0), 0.0)
        return out

    def points_cam(self, theta: np.ndarray | None = None) -> np.ndarray:
        """Points (n, 3), camera-A frame: the weighted mean of each view's midpoint depth with
        its pose corrected by the fit, on the feature pixel's ray (as ``PointSet``)."""
        m, n = self.m, self.n
        th = self.theta() if theta is None else np.asarray(theta, float)
        z = self._view_depths(th, self.motion_estimate(theta))
        depth = np.nansum(self.weights * np.where(np.isfinite(z), z, 0.0), axis=0)
        depth = np.where(self.weights.sum(axis=0) > 0, depth, np.nan)
        rays = self.views[0].camera.unproject(th[6 * m : 6 * m + 2 * n].reshape(n, 2))
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        pts: np.ndarray = depth[:, None] * rays
        return pts

    def points_base(self) -> np.ndarray:
        pose = np.asarray(self.views[0].pose_a, float)
        out: np.ndarray = self.points_cam() @ pose[:3, :3].T + pose[:3, 3]
        return out

    def evaluate(
        self, kind: str, fn: Callable[[np.ndarray], float], idx: list[int], unit: str = "mm"
    ) -> MeasuredValue:
        if not idx or max(idx) >= self.n or min(idx) < 0:
            raise ValueError(f"point indices {idx!r}: allowed 0..{self.n - 1}")

        def f(th: np.ndarray) -> np.ndarray:
            return np.array([fn(self.points_cam(th))])

        blocks = self.blocks()
        total: np.ndarray = np.sum(list(blocks.values()), axis=0)
        value, cov, jac = propagate(f, self.theta(), total)
        budget = {k: float(np.sqrt(max((jac @ b @ jac.T)[0, 0], 0.0))) for k, b in blocks.items()}
        extra, bias = second_order(f, self.theta(), total)
        budget["nonlinearity"] = float(np.sqrt(extra + bias * bias))
        sigma = float(np.sqrt(cov[0, 0] + extra + bias * bias))
        ok = all(self.point_ok(i) for i in idx)
        if not np.isfinite(value[0]):
            value, sigma, ok = np.array([np.nan]), float("inf"), False
        return judge(
            kind, float(value[0]), sigma, budget, unit=unit, match_ok=ok, consistent=self.consistent
        )


def needs_third_view(points: Any) -> bool:
    """Whether a two-view result should get a third view before the inspector is told to take
    a new pair: a mark not trusted, the matches inconsistent with the motion model, or the
    result through the marks in order (a length for two marks) unreliable. The campaign and
    measure mode use this one rule."""
    if not points.all_found or not points.consistent:
        return True
    if points.n < 2:
        return False
    return not points.polyline(list(range(points.n))).reliable


def mark_views(views: Sequence[StereoPair], uv_a: ArrayLike, **kw: Any) -> Any:
    """``PointSet`` of one further view, ``MultiPointSet`` of several (a re-measurement on a
    saved pair or triple)."""
    vs = check_views(views)
    if len(vs) == 1:
        return PointSet.mark(vs[0], uv_a, **kw)
    return MultiPointSet.mark(vs, uv_a, **kw)
