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

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ppcm_gui.measurement.joint import (
    CHI2_PROBABILITY,
    JointProblem,
    chi2_quantile,
    joint_matches,
    problem_for,
)
from ppcm_gui.measurement.joint import (
    _posterior_pair as posterior_pair,
)
from ppcm_gui.measurement.measure import MARK_PX, PointSet, point_plane_distance, polygon_area
from ppcm_gui.measurement.stereo import (
    AMBIGUOUS,
    Match,
    StereoPair,
    find_match,
    motion_pixel_jacobian,
    perturbed_relative,
    triangulate,
)
from ppcm_gui.measurement.uncertainty import MeasuredValue, judge, propagate, second_order

WINDOW_K = 3.0  # depth window half-width in sigma (depth_window)
MAX_CANDIDATES = 6  # depth hypotheses (best and rivals) of a mark trusted in no view


def check_views(pairs: Sequence[StereoPair]) -> tuple[StereoPair, ...]:
    """The views as a tuple; ValueError unless they share view A (image, pose, lens)."""
    views = tuple(pairs)
    if not views:
        raise ValueError("views: need at least one view besides A")
    a = views[0]
    for k, p in enumerate(views[1:], start=2):
        if p.image_a is not a.image_a and not np.array_equal(p.image_a, a.image_a):
            raise ValueError(f"view {k}: a different view A image")
        if not np.allclose(p.pose_a, a.pose_a) or p.camera != a.camera:
            raise ValueError(f"view {k}: a different view A pose or lens")
    return views


# ------------------------------------------------------------------------ the joint estimate


@dataclass(frozen=True)
class MultiSolution:
    delta: np.ndarray  # (m, 6) estimated motion error of each view
    depth: np.ndarray  # (n,) distance along each A-ray (nan: no used match)
    motion_cov: np.ndarray  # (6m, 6m) posterior of all motions (trusted matches)
    chi2: float  # whitened residual of the trusted matches and the priors
    dof: int  # 2 x trusted observations - points they fix
    pinv: np.ndarray

    @property
    def consistent(self) -> bool:
        return self.dof == 0 or self.chi2 <= chi2_quantile(CHI2_PROBABILITY, self.dof)

    def view_cov(self, k: int) -> np.ndarray:
        out: np.ndarray = self.motion_cov[6 * k : 6 * k + 6, 6 * k : 6 * k + 6]
        return out


class MultiJointProblem:
    """One ``JointProblem`` per view (its rel, match covariances, trust, prior), sharing the
    A-rays and so the depths. Matches not used are NaN in ``uv`` (excluded rows)."""

    def __init__(self, problems: Sequence[JointProblem]) -> None:
        self.views = list(problems)
        self.m = len(self.views)
        self.n = self.views[0].n
        if any(p.n != self.n for p in self.views):
            raise ValueError("views: every view needs one match entry per mark")

    def _rows(self, uv: np.ndarray) -> list[np.ndarray]:
        return [np.flatnonzero(np.all(np.isfinite(uv[k]), axis=1)) for k in range(self.m)]

    def residual(
        self,
        w: np.ndarray,
        depth: np.ndarray,
        delta0: np.ndarray,
        uv: np.ndarray,
        rows: list[np.ndarray],
    ) -> np.ndarray:
        parts = [w]
        for k, p in enumerate(self.views):
            parts.append(p.residual(w[6 * k : 6 * k + 6], depth, delta0[k], uv[k], rows[k])[6:])
        return np.concatenate(parts)

    def jacobian(
        self,
        w: np.ndarray,
        depth: np.ndarray,
        delta0: np.ndarray,
        rows: list[np.ndarray],
        cols: np.ndarray,
    ) -> np.ndarray:
        """d residual / d [w (6m), depth of ``cols``] from each view's own numeric Jacobian."""
        nr = 6 * self.m + sum(2 * len(r) for r in rows)
        jac = np.zeros((nr, 6 * self.m + len(cols)))
        jac[: 6 * self.m, : 6 * self.m] = np.eye(6 * self.m)
        where = {int(c): i for i, c in enumerate(cols)}
        r0 = 6 * self.m
        for k, p in enumerate(self.views):
            jk = p.jacobian(w[6 * k : 6 * k + 6], depth, delta0[k], rows[k])[6:]
            jac[r0 : r0 + len(jk), 6 * k : 6 * k + 6] = jk[:, :6]
            for i, row in enumerate(rows[k]):
                jac[r0 + 2 * i : r0 + 2 * i + 2, 6 * self.m + where[int(row)]] = jk[
                    2 * i : 2 * i + 2, 6 + i
                ]
            r0 += len(jk)
        return jac

    def solve(self, delta0: np.ndarray, uv: np.ndarray) -> MultiSolution:
        """Gauss-Newton from the measured poses (``delta = delta0``, (m, 6)); ``uv`` (m, n, 2)
        with NaN for matches not used."""
        delta0 = np.asarray(delta0, float).reshape(self.m, 6)
        uv = np.asarray(uv, float).reshape(self.m, self.n, 2)
        rows = self._rows(uv)
        cols = np.unique(np.concatenate([r for r in rows] + [np.zeros(0, int)])).astype(int)
        depth = np.full(self.n, np.nan)
        start = np.zeros(self.n)
        count = np.zeros(self.n)
        for k, p in enumerate(self.views):
            if len(rows[k]):
                start[rows[k]] += p._initial_depth(delta0[k], uv[k], rows[k])
                count[rows[k]] += 1
        depth[cols] = start[cols] / count[cols]
        wv = np.zeros(6 * self.m)
        jac = self.jacobian(wv, depth, delta0, rows, cols)
        for _ in range(30):
            r = self.residual(wv, depth, delta0, uv, rows)
            if not (np.all(np.isfinite(r)) and np.all(np.isfinite(jac))):
                break  # diverged (a point behind a view): _solution says so
            step = np.linalg.lstsq(jac, -r, rcond=None)[0]
            wv = wv + step[: 6 * self.m]
            # a depth stays in front of view A (matches that disagree can pull it through)
            depth[cols] = np.maximum(depth[cols] + step[6 * self.m :], 0.5)
            jac = self.jacobian(wv, depth, delta0, rows, cols)
            if np.max(np.abs(step[: 6 * self.m]), initial=0.0) < 1e-10 and np.max(
                np.abs(step[6 * self.m :]), initial=0.0
            ) < 1e-10 * (1.0 + np.max(depth[cols], initial=0.0)):
                break
        return self._solution(wv, depth, delta0, uv, rows, cols, jac)

    def _delta(self, w: np.ndarray, delta0: np.ndarray) -> np.ndarray:
        return np.array(
            [delta0[k] + p.chol @ w[6 * k : 6 * k + 6] for k, p in enumerate(self.views)]
        )

    def _solution(
        self,
        w: np.ndarray,
        depth: np.ndarray,
        delta0: np.ndarray,
        uv: np.ndarray,
        rows: list[np.ndarray],
        cols: np.ndarray,
        jac: np.ndarray,
    ) -> MultiSolution:
        r = self.residual(w, depth, delta0, uv, rows)
        keep_rows = [np.ones(6 * self.m, bool)]
        fixed = np.zeros(self.n, bool)
        for k, p in enumerate(self.views):
            t = p.trusted[rows[k]]
            keep_rows.append(np.repeat(t, 2))
            fixed[rows[k][t]] = True
        keep = np.concatenate(keep_rows)
        chi2 = float(np.sum(r[keep] ** 2))
        ntrusted = int(keep[6 * self.m :].sum() // 2)
        keep_cols = np.concatenate([np.ones(6 * self.m, bool), fixed[cols]])
        jt = jac[keep][:, keep_cols]
        chol = np.zeros((6 * self.m, 6 * self.m))
        for k, p in enumerate(self.views):
            chol[6 * k : 6 * k + 6, 6 * k : 6 * k + 6] = p.chol
        if not (np.isfinite(chi2) and np.all(np.isfinite(jac))):
            # No fit (the matches put a point behind a view): the prior, and a chi-square
            # that fails the consistency test, so the result is flagged, never a size.
            dof = max(2 * ntrusted - int(fixed.sum()), 1)
            return MultiSolution(
                delta0.copy(), depth, chol @ chol.T, math.inf, dof,
                np.zeros((jac.shape[1], jac.shape[0])),
            )  # fmt: skip
        cov_w = np.linalg.pinv(jt.T @ jt)[: 6 * self.m, : 6 * self.m]
        mc = chol @ cov_w @ chol.T
        return MultiSolution(
            self._delta(w, delta0),
            depth,
            0.5 * (mc + mc.T),
            chi2,
            2 * ntrusted - int(fixed.sum()),
            np.linalg.pinv(jac),
        )

    def solve_near(
        self, ref: MultiSolution, delta0: np.ndarray, uv: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(motion errors (m, 6), depths) near a solved reference, fixed Jacobian (as
        ``JointProblem.solve_near``)."""
        delta0 = np.asarray(delta0, float).reshape(self.m, 6)
        uv = np.asarray(uv, float).reshape(self.m, self.n, 2)
        rows = self._rows(uv)
        cols = np.flatnonzero(np.isfinite(ref.depth))
        w = np.concatenate(
            [np.linalg.solve(p.chol, ref.delta[k] - delta0[k]) for k, p in enumerate(self.views)]
        )
        depth = ref.depth.copy()
        for _ in range(12):
            r = self.residual(w, depth, delta0, uv, rows)
            step = -ref.pinv @ r
            w = w + step[: 6 * self.m]
            depth[cols] += step[6 * self.m :]
            if np.max(np.abs(step), initial=0.0) < 1e-13 * (1.0 + np.max(depth[cols], initial=0)):
                break
        return self._delta(w, delta0), depth

    def motion_sensitivity(self, ref: MultiSolution, uv: np.ndarray) -> np.ndarray:
        """d(motion errors, flattened 6m)/d[prior means (6m), matches (2n per view)]."""
        uv = np.asarray(uv, float).reshape(self.m, self.n, 2)
        x0 = np.concatenate([np.zeros(6 * self.m), uv.reshape(-1)])
        prior_sd = np.concatenate([np.sqrt(np.diag(p.chol @ p.chol.T)) for p in self.views])
        steps = np.concatenate([1e-2 * prior_sd, np.full(uv.size, 1e-2)])
        out = np.zeros((6 * self.m, x0.size))
        split = 6 * self.m
        for k in np.flatnonzero(np.isfinite(x0)):
            dx = np.zeros_like(x0)
            dx[k] = steps[k]
            plus = self.solve_near(ref, (x0 + dx)[:split], (x0 + dx)[split:])[0]
            minus = self.solve_near(ref, (x0 - dx)[:split], (x0 - dx)[split:])[0]
            out[:, k] = (plus - minus).reshape(-1) / (2 * steps[k])
        return out


def used_matches(views_matches: Sequence[Sequence[Match]]) -> np.ndarray:
    """(m, n, 2) matches the estimate uses: a trusted match always; an untrusted one only for
    a mark trusted in no view (its depth then comes from it, flagged unreliable), else NaN
    (an ambiguous match beside a trusted one may be the rival)."""
    m, n = len(views_matches), len(views_matches[0])
    trusted_any = [any(views_matches[k][i].ok for k in range(m)) for i in range(n)]
    out = np.full((m, n, 2), np.nan)
    for k in range(m):
        for i, mt in enumerate(views_matches[k]):
            if mt.found and (mt.ok or not trusted_any[i]):
                out[k, i] = mt.uv_b
    return out


# ------------------------------------------------------------------------ the points


@dataclass
class MultiPointSet:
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

    def length(self, i: int = 0, j: int = 1) -> MeasuredValue:
        return self.evaluate("length", lambda p: float(np.linalg.norm(p[i] - p[j])), [i, j])

    def polyline(self, idx: list[int]) -> MeasuredValue:
        if len(idx) < 2:
            raise ValueError(f"polyline of {len(idx)} points: need >= 2")
        return self.evaluate(
            "polyline", lambda p: float(np.linalg.norm(np.diff(p[idx], axis=0), axis=1).sum()), idx
        )

    def depth(self, plane: list[int], point: int) -> MeasuredValue:
        if len(plane) < 3:
            raise ValueError(f"plane of {len(plane)} points: need >= 3")
        return self.evaluate(
            "depth", lambda p: point_plane_distance(p[plane], p[point]), [*plane, point]
        )

    def area(self, idx: list[int]) -> MeasuredValue:
        if len(idx) < 3:
            raise ValueError(f"area of {len(idx)} points: need >= 3")
        return self.evaluate("area", lambda p: polygon_area(p[idx]), idx, unit="mm²")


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


# ------------------------------------------------------------------------ matching


def depth_sigma(
    pair: StereoPair,
    uv_a: np.ndarray,
    uv_b: np.ndarray,
    cov_px: np.ndarray,
    *,
    with_motion: bool = True,
) -> tuple[float, float]:
    """(depth, sigma) on the A-ray of the match ``uv_b`` in ``pair``: the midpoint depth at the
    measured pose, its 1-sigma from the pair's motion covariance (unless ``with_motion`` is
    False) and the match covariance (first order, numeric)."""
    cam = pair.camera
    da = cam.unproject(np.asarray(uv_a, float)[None])
    da = da / np.linalg.norm(da)

    def z(delta: np.ndarray, uv: np.ndarray) -> float:
        r, t = perturbed_relative(pair.relative, delta)
        db = cam.unproject(np.asarray(uv, float)[None]) @ r.T
        return float(triangulate(da, t[None], db)[0] @ da[0])

    cov = np.asarray(pair.motion_cov, float) if with_motion else np.zeros((6, 6))
    sd = np.sqrt(np.maximum(np.diag(np.asarray(pair.motion_cov, float)), 1e-30))
    z0 = z(np.zeros(6), uv_b)
    jd = np.zeros(6)
    for j in range(6):
        h = np.zeros(6)
        h[j] = 0.1 * sd[j]
        jd[j] = (z(h, uv_b) - z(-h, uv_b)) / (0.2 * sd[j])
    ju = np.zeros(2)
    for a in range(2):
        h2 = np.zeros(2)
        h2[a] = 0.1
        ju[a] = (z(np.zeros(6), uv_b + h2) - z(np.zeros(6), uv_b - h2)) / 0.2
    return z0, float(np.sqrt(jd @ cov @ jd + ju @ np.asarray(cov_px, float) @ ju))


def depth_window(
    pair: StereoPair, uv_a: np.ndarray, uv_b: np.ndarray, cov_px: np.ndarray
) -> tuple[float, float, float]:
    """(depth, low, high): ``depth_sigma`` +- ``WINDOW_K`` sigma."""
    z0, sig = depth_sigma(pair, uv_a, uv_b, cov_px)
    return z0, max(z0 - WINDOW_K * sig, 1.0), z0 + WINDOW_K * sig


def _back_range(pair: StereoPair, uv_a: np.ndarray, lo: float, hi: float) -> tuple[float, float]:
    """Distances along the B-rays of the A-ray's points at ``lo`` and ``hi``, widened 20 %."""
    d = pair.camera.unproject(np.asarray(uv_a, float)[None])[0]
    d = d / np.linalg.norm(d)
    t = pair.relative[:3, 3]
    dist = [float(np.linalg.norm(z * d - t)) for z in (lo, hi)]
    return 0.8 * min(dist), 1.2 * max(dist)


def _ranged(pair: StereoPair, uv_a: np.ndarray, lo: float, hi: float, kw: dict[str, Any]) -> Match:
    return find_match(
        pair, uv_a, depth_range_mm=(lo, hi), back_range_mm=_back_range(pair, uv_a, lo, hi), **kw
    )


GATE_CHI2 = 13.8  # chi-square(2) 0.999: a candidate farther from the predicted place is out


def windowed_match(
    pair: StereoPair, uv_a: np.ndarray, z: float, sigma_z: float, **kw: Any
) -> Match:
    """The match in ``pair`` of a mark whose A-ray depth another view gives as ``z`` +-
    ``sigma_z``: the point at that depth predicts a place in this view (covariance: the depth's
    sigma along the curve, this pair's own motion, 1.5 px), the search covers the depths whose
    candidates can pass the gate, and of the best and its rivals exactly one may lie within
    the gate (chi-square(2) 0.999 of the predicted place); a rival at another depth then no
    longer makes the match ambiguous."""
    cam = pair.camera
    d = cam.unproject(np.asarray(uv_a, float)[None])[0]
    d = d / np.linalg.norm(d)
    rel = pair.relative
    x = z * d
    uv_pred = cam.project(((x - rel[:3, 3]) @ rel[:3, :3])[None])[0]
    jz = (
        cam.project((((z + 1e-3) * d - rel[:3, 3]) @ rel[:3, :3])[None])[0]
        - cam.project((((z - 1e-3) * d - rel[:3, 3]) @ rel[:3, :3])[None])[0]
    ) / 2e-3
    jm = motion_pixel_jacobian(cam, rel, x[None])[0]
    cov = np.outer(jz, jz) * sigma_z**2 + jm @ np.asarray(pair.motion_cov, float) @ jm.T
    cov_inv = np.linalg.inv(cov + 1.5**2 * np.eye(2))
    _, own = depth_sigma(pair, uv_a, uv_pred, np.zeros((2, 2)))
    half = math.sqrt(GATE_CHI2) * math.hypot(sigma_z, own)
    m = _ranged(pair, uv_a, max(z - half, 1.0), z + half, kw)

    def gated(uv: np.ndarray) -> bool:
        e = np.asarray(uv, float) - uv_pred
        return bool(e @ cov_inv @ e < GATE_CHI2)

    if not m.found or m.score <= 0.6:
        return m
    if m.ok:
        return m if gated(m.uv_b) else replace(m, found=False)
    cands = [np.asarray(m.uv_b, float), *(np.asarray(r, float) for r in m.rivals)]
    inside = [c for c in cands if gated(c)]
    if len(inside) != 1:
        return m
    # the one candidate at the predicted place: search again round its depth (+-2 px along
    # the curve; the left-right check then runs over the same narrow range)
    c = inside[0]
    zc, per_px = depth_sigma(pair, uv_a, c, np.eye(2), with_motion=False)
    again = _ranged(pair, uv_a, max(zc - 2.0 * per_px, 1.0), zc + 2.0 * per_px, kw)
    if again.ok and np.linalg.norm(again.uv_b - c) < 2.0 and gated(again.uv_b):
        return again
    return m


def multi_matches(
    views: Sequence[StereoPair],
    uv_a: np.ndarray,
    known: Sequence[list[Match] | None] = (),
    **kw: Any,
) -> list[list[Match]]:
    """Matches [view][mark] of all marks in all views (see the module docstring); ``known``
    the pair matches (``joint.joint_matches``) of the first views, if already found."""
    uv = np.atleast_2d(np.asarray(uv_a, float)).reshape(-1, 2)
    pre = list(known) + [None] * (len(views) - len(known))
    out: list[list[Match]] = []
    for k, p in enumerate(views):
        given_k = pre[k]
        out.append(list(given_k) if given_k is not None else joint_matches(p, uv, **kw))
    if len(views) < 2:
        return out
    for _ in range(2):  # a mark gained in one view can narrow that view's band for others
        searched = [
            posterior_pair(p, uv, out[k]) if any(mt.ok for mt in out[k]) else p
            for k, p in enumerate(views)
        ]
        gained = False
        for i in range(len(uv)):
            ok = [out[k][i].ok for k in range(len(views))]
            if all(ok):
                continue
            if any(ok):
                j = ok.index(True)
                z, sig = depth_sigma(searched[j], uv[i], out[j][i].uv_b, out[j][i].cov_px)
                for kk in np.flatnonzero(~np.asarray(ok)):
                    k = int(kk)
                    got = windowed_match(searched[k], uv[i], z, sig, **kw)
                    if got.ok:
                        out[k][i] = got
                        gained = True
            else:
                got_all = _hypotheses(searched, uv[i], [out[k][i] for k in range(len(views))], kw)
                if got_all is not None:
                    for k, mt in enumerate(got_all):
                        out[k][i] = mt
                    gained = True
        if not gained:
            break
    return out


def _hypotheses(
    views: Sequence[StereoPair], uv: np.ndarray, matches: list[Match], kw: dict[str, Any]
) -> list[Match] | None:
    """A mark trusted in no view: each candidate of the view with the fewest rivals is a depth
    hypothesis; every other view is searched at that depth (``windowed_match``), and the view
    itself again at the depth of the others' matches (found within 2 px of the candidate).
    Exactly one surviving depth, or one whose summed NCC beats every other by ``AMBIGUOUS``,
    is taken."""
    cand = [k for k, mt in enumerate(matches) if mt.found and mt.score > 0.6]
    if not cand:
        return None
    k = min(cand, key=lambda c: len(matches[c].rivals))
    mk = matches[k]
    options = [np.asarray(mk.uv_b, float), *(np.asarray(r, float) for r in mk.rivals)]
    survivors: list[tuple[float, float, list[Match]]] = []
    for c in options[:MAX_CANDIDATES]:
        z, sig = depth_sigma(views[k], uv, c, mk.cov_px)
        trial: list[Match] = list(matches)
        good = True
        for j, p in enumerate(views):
            if j == k:
                continue
            got = windowed_match(p, uv, z, sig, **kw)
            if not got.ok:
                good = False
                break
            trial[j] = got
        if not good:
            continue
        # the others' depth (inverse-variance mean), back in view k
        zs = [depth_sigma(views[j], uv, trial[j].uv_b, trial[j].cov_px) for j in range(len(views))
              if j != k]  # fmt: skip
        wts = np.array([1.0 / s**2 for _, s in zs])
        zo = float(np.sum(wts * np.array([zz for zz, _ in zs])) / wts.sum())
        again = windowed_match(views[k], uv, zo, float(1.0 / np.sqrt(wts.sum())), **kw)
        if not again.ok or np.linalg.norm(again.uv_b - c) > 2.0:
            continue
        trial[k] = again
        if any(abs(z - s[0]) < 1e-6 + 0.02 * z for s in survivors):
            continue  # the same depth reached from two candidates
        survivors.append((z, float(sum(t.score for t in trial)), trial))
    if not survivors:
        return None
    survivors.sort(key=lambda s: -s[1])
    if len(survivors) == 1 or survivors[1][1] < AMBIGUOUS * survivors[0][1]:
        return survivors[0][2]
    return None
