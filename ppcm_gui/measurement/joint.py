"""The pair's motion error estimated jointly with the marked points, and the joint match.

All marks of one stereo pair share one motion error (the robot's real move minus the measured
one). Each match found in B sits off its epipolar curve by that error's image displacement;
along the curve the displacement is absorbed by the point's unknown depth, across it it is a
measurement of the motion. So the pair is a small bundle adjustment: unknowns the motion error
``delta`` (6: translation mm, rotation vector rad, ``stereo.perturbed_relative``'s
convention) and each point's distance ``z`` along its A-ray; observations the matches in B
(their localisation covariance) and the motion model's prior ``delta ~ N(delta0, P)``. Each
point adds two observations and one unknown: ``n`` redundant numbers that narrow the motion
error in the directions the points see (``JointSolution.motion_cov``). Gauss-Newton on whitened
residuals; the motion is solved in the prior's whitened coordinates (``delta = delta0 + L w``,
``P = L L^T``), so translation and rotation are equally scaled.

Marks whose match is not trusted (ambiguous, low score) do not pull the motion estimate: their
rows have no motion columns (their depth is solved given the estimate from the others).

``joint_matches``: the marks are matched one by one with the prior band first; when some are
confident and others are not, the confident ones give the motion posterior, and the others are
searched again in the band of that posterior around the curve of the corrected pose; marks
that stay ambiguous are resolved, when exactly one of their candidates is consistent with the
other marks, by hypothesis (``joint_matches``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ppcm_gui.core.camera_model import FisheyeCamera
from ppcm_gui.measurement.stereo import (
    Match,
    StereoPair,
    find_match,
    perturbed_relative,
    triangulate,
)

_STEP_W = 1e-4  # whitened motion step of the numeric Jacobian (1e-4 sigma)
_STEP_Z = 1e-4  # mm along the ray
CHI2_PROBABILITY = 0.999  # a pair beyond this quantile disagrees with its motion model


@dataclass(frozen=True)
class JointSolution:
    delta: np.ndarray  # (6,) estimated motion error
    depth: np.ndarray  # (n,) distance along each A-ray (nan: no match)
    motion_cov: np.ndarray  # 6x6 posterior covariance of delta (from the trusted matches)
    chi2: float  # whitened residual sum of the trusted matches and the prior
    dof: int  # number of trusted matches (the redundancy)
    pinv: np.ndarray  # fixed-Jacobian solver for nearby inputs (see solve_near)

    @property
    def consistent(self) -> bool:
        """Whether the residual is plausible for the stated covariances (chi-square test)."""
        return self.dof == 0 or self.chi2 <= chi2_quantile(CHI2_PROBABILITY, self.dof)


def chi2_survival(x: float, k: int) -> float:
    """P(X > x) for a chi-square variable with ``k`` (integer >= 1) degrees of freedom, by the
    closed forms (even k: a Poisson sum; odd k: the normal tail plus a series)."""
    if x <= 0:
        return 1.0
    if k % 2 == 0:
        term, total = 1.0, 1.0
        for j in range(1, k // 2):
            term *= (x / 2.0) / j
            total += term
        return float(math.exp(-x / 2.0) * total)
    q = math.erfc(math.sqrt(x / 2.0))
    term = math.sqrt(2.0 * x / math.pi) * math.exp(-x / 2.0)  # j = 1: x^(1/2) / 1
    for j in range(1, (k - 1) // 2 + 1):
        q += term
        term *= x / (2 * j + 1)
    return float(q)


def chi2_quantile(p: float, k: int) -> float:
    """The ``p`` quantile of chi-square with ``k`` degrees of freedom (bisection on
    ``chi2_survival``; no scipy here)."""
    lo, hi = 0.0, 10.0 * k + 100.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if chi2_survival(mid, k) > 1.0 - p:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


class JointProblem:
    """The fixed part of a pair's bundle adjustment: camera, measured relative pose, A-rays,
    match covariances, which matches are trusted, the prior covariance."""

    def __init__(
        self,
        camera: FisheyeCamera,
        rel: np.ndarray,
        rays_a: np.ndarray,
        cov_b: Sequence[np.ndarray],
        trusted: Sequence[bool],
        prior_cov: np.ndarray,
    ) -> None:
        self.camera = camera
        self.rel = np.asarray(rel, float)
        self.rays = np.atleast_2d(np.asarray(rays_a, float))
        self.rays = self.rays / np.linalg.norm(self.rays, axis=1, keepdims=True)
        self.n = len(self.rays)
        self.trusted = np.asarray(trusted, bool).reshape(self.n)
        p = np.asarray(prior_cov, float)
        # A floor far below any real motion error keeps a degenerate prior factorisable.
        self.chol = np.linalg.cholesky(0.5 * (p + p.T) + 1e-15 * np.eye(6))
        whiten = [np.linalg.inv(np.linalg.cholesky(np.asarray(c, float))) for c in cov_b]
        self.whiten_b = np.array(whiten, float).reshape(self.n, 2, 2)

    def project(self, delta: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Pixels in B (n, 2) of the points at ``depth`` along the A-rays, motion error
        ``delta``."""
        r, t = perturbed_relative(self.rel, delta)
        pts = depth[:, None] * self.rays
        out: np.ndarray = self.camera.project((pts - t) @ r)
        return out

    def residual(
        self, w: np.ndarray, depth: np.ndarray, delta0: np.ndarray, uv_b: np.ndarray, rows: Any
    ) -> np.ndarray:
        delta = delta0 + self.chol @ w
        e = uv_b[rows] - self.project(delta, depth)[rows]
        rb = np.einsum("nij,nj->ni", self.whiten_b[rows], e).reshape(-1)
        return np.concatenate([w, rb])

    def jacobian(
        self, w: np.ndarray, depth: np.ndarray, delta0: np.ndarray, rows: np.ndarray
    ) -> np.ndarray:
        """d residual / d [w (6), depth of the rows], numeric (central differences)."""
        m = len(rows)
        jac = np.zeros((6 + 2 * m, 6 + m))
        jac[:6, :6] = np.eye(6)
        wb = self.whiten_b[rows]

        def pix(ww: np.ndarray, zz: np.ndarray) -> np.ndarray:
            out: np.ndarray = self.project(delta0 + self.chol @ ww, zz)[rows]
            return out

        for k in range(6):
            h = np.zeros(6)
            h[k] = _STEP_W
            d = (pix(w + h, depth) - pix(w - h, depth)) / (2 * _STEP_W)
            col = -np.einsum("nij,nj->ni", wb, d)
            trusted = self.trusted[rows]
            col[~trusted] = 0.0  # untrusted matches do not pull the motion estimate
            jac[6:, k] = col.reshape(-1)
        dz = (pix(w, depth + _STEP_Z) - pix(w, depth - _STEP_Z)) / (2 * _STEP_Z)
        dz = -np.einsum("nij,nj->ni", wb, dz)
        for i in range(m):
            jac[6 + 2 * i : 8 + 2 * i, 6 + i] = dz[i]
        return jac

    def solve(
        self, delta0: np.ndarray, uv_b: np.ndarray, start_depth: np.ndarray | None = None
    ) -> JointSolution:
        """Gauss-Newton from the measured poses (``delta = delta0``) and ``start_depth`` (else
        each ray's depth from the matches with ``delta0``)."""
        delta0 = np.asarray(delta0, float)
        uv_b = np.atleast_2d(np.asarray(uv_b, float)).reshape(self.n, 2)
        rows = np.flatnonzero(np.all(np.isfinite(uv_b), axis=1))
        depth = np.full(self.n, np.nan)
        if start_depth is None:
            depth[rows] = self._initial_depth(delta0, uv_b, rows)
        else:
            depth[rows] = np.asarray(start_depth, float)[rows]
        w = np.zeros(6)
        jac = self.jacobian(w, depth, delta0, rows)
        for _ in range(30):
            r = self.residual(w, depth, delta0, uv_b, rows)
            step = np.linalg.lstsq(jac, -r, rcond=None)[0]
            w = w + step[:6]
            depth[rows] += step[6:]
            jac = self.jacobian(w, depth, delta0, rows)
            if np.max(np.abs(step[:6]), initial=0.0) < 1e-10 and np.max(
                np.abs(step[6:]), initial=0.0
            ) < 1e-10 * (1.0 + np.max(depth[rows], initial=0.0)):
                break
        return self._solution(w, depth, delta0, uv_b, rows, jac)

    def solve_near(
        self, ref: JointSolution, delta0: np.ndarray, uv_b: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(motion error (6,), depths (n,)) for inputs near a solved reference: Gauss-Newton
        with the reference's fixed Jacobian (inputs a fraction of a sigma away; the iteration
        converges to the same fixed point as ``solve``)."""
        uv_b = np.atleast_2d(np.asarray(uv_b, float)).reshape(self.n, 2)
        rows = np.flatnonzero(np.all(np.isfinite(ref.depth[:, None]), axis=1))
        delta0 = np.asarray(delta0, float)
        w = np.linalg.solve(self.chol, ref.delta - delta0)
        depth = ref.depth.copy()
        for _ in range(12):
            r = self.residual(w, depth, delta0, uv_b, rows)
            step = -ref.pinv @ r
            w = w + step[:6]
            depth[rows] += step[6:]
            if np.max(np.abs(step), initial=0.0) < 1e-13 * (1.0 + np.max(depth[rows], initial=0)):
                break
        return delta0 + self.chol @ w, depth

    def motion_sensitivity(self, ref: JointSolution, uv_b: np.ndarray) -> np.ndarray:
        """d(estimated motion error)/d[prior mean (6), matches in B (2n)] (6, 6 + 2n) at the
        reference, by central differences of ``solve_near`` (the estimate is linear in its
        inputs to far below their sigmas; columns of matches not found are zero)."""
        uv_b = np.atleast_2d(np.asarray(uv_b, float)).reshape(self.n, 2)
        x0 = np.concatenate([np.zeros(6), uv_b.reshape(-1)])
        steps = np.concatenate(
            [1e-2 * np.sqrt(np.diag(self.chol @ self.chol.T)), np.full(2 * self.n, 1e-2)]
        )
        out = np.zeros((6, x0.size))
        for k in np.flatnonzero(np.isfinite(x0)):
            dx = np.zeros_like(x0)
            dx[k] = steps[k]
            plus = self.solve_near(ref, (x0 + dx)[:6], (x0 + dx)[6:])[0]
            minus = self.solve_near(ref, (x0 - dx)[:6], (x0 - dx)[6:])[0]
            out[:, k] = (plus - minus) / (2 * steps[k])
        return out

    def _initial_depth(self, delta0: np.ndarray, uv_b: np.ndarray, rows: np.ndarray) -> np.ndarray:
        r, t = perturbed_relative(self.rel, delta0)
        db = self.camera.unproject(uv_b[rows]) @ r.T
        pts = triangulate(self.rays[rows], np.broadcast_to(t, (len(rows), 3)), db)
        z: np.ndarray = np.maximum(np.einsum("ij,ij->i", pts, self.rays[rows]), 0.5)
        return z

    def _solution(
        self,
        w: np.ndarray,
        depth: np.ndarray,
        delta0: np.ndarray,
        uv_b: np.ndarray,
        rows: np.ndarray,
        jac: np.ndarray,
    ) -> JointSolution:
        r = self.residual(w, depth, delta0, uv_b, rows)
        trusted_rows = self.trusted[rows]
        keep = np.concatenate([np.ones(6, bool), np.repeat(trusted_rows, 2)])
        chi2 = float(np.sum(r[keep] ** 2))
        # Posterior of the motion from the prior and the trusted rows only.
        jt = jac[keep][:, np.concatenate([np.ones(6, bool), trusted_rows])]
        cov_w = np.linalg.inv(jt.T @ jt)
        motion_cov = self.chol @ cov_w[:6, :6] @ self.chol.T
        return JointSolution(
            delta0 + self.chol @ w,
            depth,
            0.5 * (motion_cov + motion_cov.T),
            chi2,
            int(trusted_rows.sum()),
            np.linalg.pinv(jac),
        )


def problem_for(pair: StereoPair, uv_a: np.ndarray, matches: Sequence[Match]) -> JointProblem:
    """The bundle adjustment of a pair's marks and matches (trusted: ``Match.ok``)."""
    uv = np.atleast_2d(np.asarray(uv_a, float)).reshape(-1, 2)
    return JointProblem(
        pair.camera,
        pair.relative,
        pair.camera.unproject(uv),
        [m.cov_px for m in matches],
        [m.ok for m in matches],
        np.asarray(pair.motion_cov, float),
    )


def corrected_pair(pair: StereoPair, delta: np.ndarray, motion_cov: np.ndarray) -> StereoPair:
    """The pair with view B at the estimated true pose and the posterior as its motion
    covariance (what the search for the remaining marks should assume)."""
    r, t = perturbed_relative(pair.relative, np.asarray(delta, float))
    rel = np.eye(4)
    rel[:3, :3], rel[:3, 3] = r, t
    pose_b = np.asarray(pair.pose_a, float) @ rel
    return StereoPair(
        pair.image_a, pair.image_b, pair.pose_a, pose_b, pair.camera, motion_cov, pair.noise_dn
    )


MAX_HYPOTHESES = 4  # candidates (best and rivals) of an ambiguous mark tried in turn


def joint_matches(pair: StereoPair, uv_a: np.ndarray, **kw: Any) -> list[Match]:
    """Matches of all marks, found together (see the module docstring).

    1. Each mark alone, in the band of the prior (``find_match``).
    2. Each untrusted mark again in the band of the motion posterior from the trusted ones,
       until no more become trusted.
    3. Still some ambiguous: each candidate (the best and its rivals) of the ambiguous mark
       with the fewest is taken as a hypothesis; the others are searched in the band it
       implies, and the mark itself again in the band the others then imply (it must be found
       there, within 2 px of the candidate), and the whole set must pass the chi-square test.
       Exactly one surviving hypothesis is accepted; none or several leave the marks as they
       were (ambiguous: the console gives no size).

    With one mark, or when every mark is trusted on its own, this is ``find_match`` per mark.
    """
    uv = np.atleast_2d(np.asarray(uv_a, float)).reshape(-1, 2)
    matches = _narrow(pair, uv, [find_match(pair, p, **kw) for p in uv], kw)
    if len(uv) < 2 or all(m.ok for m in matches):
        return matches
    return _hypotheses(pair, uv, matches, kw) or matches


def _narrow(
    pair: StereoPair, uv: np.ndarray, matches: list[Match], kw: dict[str, Any]
) -> list[Match]:
    """Step 2 of ``joint_matches``."""
    matches = list(matches)
    tried: set[tuple[int, int]] = set()
    while True:
        ok = [m.ok for m in matches]
        if all(ok) or not any(ok):
            return matches
        narrowed = _posterior_pair(pair, uv, matches)
        gained = False
        for i in np.flatnonzero(~np.asarray(ok)):
            key = (int(i), int(sum(ok)))
            if key in tried:
                continue
            tried.add(key)
            m = find_match(narrowed, uv[i], **kw)
            if m.ok:
                matches[i] = m
                gained = True
        if not gained:
            return matches


def _posterior_pair(pair: StereoPair, uv: np.ndarray, matches: list[Match]) -> StereoPair:
    """The pair corrected by the motion posterior of the trusted matches."""
    sol = problem_for(pair, uv, matches).solve(np.zeros(6), _uv_b(matches))
    return corrected_pair(pair, sol.delta, sol.motion_cov)


def _hypotheses(
    pair: StereoPair, uv: np.ndarray, matches: list[Match], kw: dict[str, Any]
) -> list[Match] | None:
    """Step 3 of ``joint_matches``: the one consistent hypothesis, or None."""
    cands = [i for i, m in enumerate(matches) if m.found and not m.ok and m.score > 0.6]
    if not cands:
        return None
    i = min(cands, key=lambda k: len(matches[k].rivals))
    m = matches[i]
    options = [np.asarray(m.uv_b, float), *(np.asarray(r, float) for r in m.rivals)]
    valid: list[list[Match]] = []
    for c in options[:MAX_HYPOTHESES]:
        trial = list(matches)
        trial[i] = Match(c, m.score, m.cov_px, False, True)
        trial = _narrow(pair, uv, trial, kw)
        if not all(t.ok for t in trial):
            continue
        trial[i] = Match(c, m.score, m.cov_px, True, True)  # untrusted: the others decide
        again = find_match(_posterior_pair(pair, uv, trial), uv[i], **kw)
        if not again.ok or np.linalg.norm(again.uv_b - c) > 2.0:
            continue
        trial[i] = again
        if problem_for(pair, uv, trial).solve(np.zeros(6), _uv_b(trial)).consistent:
            valid.append(trial)
    return valid[0] if len(valid) == 1 else None


def _uv_b(matches: Sequence[Match]) -> np.ndarray:
    if not matches:
        return np.zeros((0, 2))
    return np.array([np.asarray(m.uv_b, float) for m in matches]).reshape(-1, 2)
