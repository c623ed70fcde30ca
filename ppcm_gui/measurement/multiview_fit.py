"""The joint bundle adjustment of multi-baseline stereo (``multiview.py``): one
``joint.JointProblem`` per further view (its measured pose, match covariances, trust and
motion prior), the A-rays and so the depths shared. Unknowns: each view's motion error (6,
whitened by its own prior) and each point's distance along its A-ray; observations: every used
match. With one view it is ``JointProblem`` exactly.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ppcm_gui.measurement.joint import CHI2_PROBABILITY, JointProblem, chi2_quantile
from ppcm_gui.measurement.stereo import Match, StereoPair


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
