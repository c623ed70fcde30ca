"""Uncertainty of stereo-from-motion measurements, from first principles.

Three sources, each with its own model:

- **Robot motion error**: the baseline move A -> B is commanded; the tip really moves by a
  slightly different rigid motion. :class:`MotionErrorModel` gives its 6x6 covariance (3
  translation mm, 3 rotation rad, camera-A frame) from the move length and the tendon state:
  a fixed floor (encoder resolution, ~10 um at the tip) plus a part proportional to the move
  (kinematic-model error of the bending sections, a few % of the motion) that grows when the
  tendons are slack (tension below the reference: backlash and friction make the moved
  distance uncertain) [assumed figures, see docs/measurement.md; a hardware campaign replaces
  them].
- **Image localisation**: where the inspector marks the feature in A (``mark_px``) and where
  the epipolar search finds it in B (per match, from the image gradient along the search and
  the sensor noise: the Cramér-Rao bound of a translation estimate, with a floor for the
  patch's perspective change).
- **Geometry**: baseline and depth enter through the triangulation itself: the Jacobian of the
  result with respect to all of the above is taken numerically on the full model (fisheye
  rays, triangulation, the measurement's own formula), so the +/- follows the geometry of each
  view instead of a rule of thumb. First-order propagation ``sigma^2 = J Sigma J^T``; the tests
  check it against Monte Carlo.

Stated +/- is ``COVERAGE_K`` sigma (about 95 % for a Gaussian).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

COVERAGE_K = 2.0
RELIABLE_REL = 0.10  # a result whose +/- exceeds 10 % of its value is unreliable
RELIABLE_ABS_MM = 0.25  # ...unless the +/- is below this anyway (tiny features),
RELIABLE_REL_MAX = 0.4  # ...and never above 40 % (there the propagation is not linear)


@dataclass(frozen=True)
class MotionErrorModel:
    """Covariance of the real tip motion around the commanded baseline move."""

    floor_mm: float = 0.01
    fraction: float = 0.01  # 1-sigma translation error per mm moved, each axis
    rot_floor_rad: float = 2e-4
    rot_per_mm_rad: float = 5e-4  # 1-sigma rotation per mm moved (sections bend to translate)
    slack_gain: float = 3.0  # error multiplier growth as the tension falls to zero

    def covariance(self, baseline_mm: float, tension_ratio: float = 1.0) -> np.ndarray:
        """6x6 (dx, dy, dz mm, rx, ry, rz rad) for a move of ``baseline_mm`` with the tendon
        tension at ``tension_ratio`` of its reference (1 = nominal, 0 = slack)."""
        if not (math.isfinite(baseline_mm) and baseline_mm >= 0):
            raise ValueError(f"baseline_mm = {baseline_mm!r}: must be finite and >= 0")
        if not 0.0 <= tension_ratio <= 10.0:
            raise ValueError(f"tension_ratio = {tension_ratio!r}: allowed [0, 10]")
        gain = 1.0 + self.slack_gain * max(0.0, 1.0 - tension_ratio)
        st = self.floor_mm + self.fraction * baseline_mm * gain
        sr = self.rot_floor_rad + self.rot_per_mm_rad * baseline_mm * gain
        return np.diag([st**2] * 3 + [sr**2] * 3)


def propagate(
    fn: Callable[[np.ndarray], np.ndarray], theta: np.ndarray, cov: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First-order propagation: (value, covariance, Jacobian) of ``fn`` at ``theta``.

    Central differences with steps of a tenth of each parameter's sigma: small enough for the
    linearisation, large enough to stay far above rounding.
    """
    theta = np.asarray(theta, dtype=float)
    value = np.atleast_1d(np.asarray(fn(theta), dtype=float))
    sig = np.sqrt(np.maximum(np.diag(cov), 0.0))
    jac = np.zeros((value.size, theta.size))
    for i in np.flatnonzero(sig > 0):
        h = 0.1 * sig[i]
        dp = np.zeros_like(theta)
        dp[i] = h
        jac[:, i] = (np.atleast_1d(fn(theta + dp)) - np.atleast_1d(fn(theta - dp))) / (2 * h)
    return value, jac @ cov @ jac.T, jac


def second_order(
    fn: Callable[[np.ndarray], np.ndarray], theta: np.ndarray, cov: np.ndarray
) -> tuple[float, float]:
    """(extra variance, bias) of a scalar ``fn`` from its curvature: ``0.5 ||H||_F^2`` and
    ``0.5 tr H`` with H the Hessian in whitened parameters (Gaussian inputs).

    Why: a length whose endpoints' errors are mostly across it (depth errors of a short
    feature seen face-on) is a norm near its minimum; there the first-order term misses most
    of the spread and the value is biased long. The Monte-Carlo property test found this.
    """
    theta = np.asarray(theta, dtype=float)
    w, v = np.linalg.eigh(cov)
    keep = w > 1e-18 * max(float(w.max()), 1e-300)
    basis = v[:, keep] * np.sqrt(w[keep])  # theta = theta0 + basis @ z, z ~ N(0, I)
    m = basis.shape[1]
    h = 0.5  # whitened step: the curvature over the +-sigma range is what matters

    def g(z: np.ndarray) -> float:
        return float(np.atleast_1d(fn(theta + basis @ z))[0])

    f0 = g(np.zeros(m))
    hess = np.zeros((m, m))
    plus = np.array([g(h * e) for e in np.eye(m)])
    minus = np.array([g(-h * e) for e in np.eye(m)])
    np.fill_diagonal(hess, (plus - 2 * f0 + minus) / h**2)
    for i in range(m):
        for j in range(i + 1, m):
            ei, ej = np.eye(m)[i], np.eye(m)[j]
            fpp = g(h * (ei + ej))
            hess[i, j] = hess[j, i] = (fpp - plus[i] - plus[j] + f0) / h**2
    return 0.5 * float(np.sum(hess * hess)), 0.5 * float(np.trace(hess))


def monte_carlo(
    fn: Callable[[np.ndarray], np.ndarray],
    theta: np.ndarray,
    cov: np.ndarray,
    n: int = 2000,
    seed: int = 0,
) -> np.ndarray:
    """Samples of ``fn`` with ``theta`` drawn from N(theta, cov): the independent check."""
    rng = np.random.default_rng(seed)
    draws = rng.multivariate_normal(np.asarray(theta, dtype=float), cov, size=n)
    return np.array([np.atleast_1d(fn(d)) for d in draws])


@dataclass(frozen=True)
class MeasuredValue:
    """A measurement result: value, 1-sigma, the stated +/- and what to do if unreliable."""

    kind: str  # "length", "polyline", "depth", "area", "distance"
    value: float
    sigma: float
    unit: str = "mm"
    reliable: bool = True
    advice: str = ""
    budget: dict[str, float] | None = None  # 1-sigma share per source

    @property
    def plus_minus(self) -> float:
        return COVERAGE_K * self.sigma

    @property
    def accuracy_index(self) -> float:
        """Stated +/- as a percentage of the value (lower is better; < 10 reliable)."""
        return 100.0 * self.plus_minus / max(abs(self.value), 1e-9)

    def text(self) -> str:
        flag = "" if self.reliable else " (unreliable)"
        return f"{self.value:.2f} ± {self.plus_minus:.2f} {self.unit}{flag}"

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "value": self.value,
            "sigma": self.sigma,
            "plus_minus": self.plus_minus,
            "unit": self.unit,
            "accuracy_index_pct": self.accuracy_index,
            "reliable": self.reliable,
            "advice": self.advice,
            "budget": dict(self.budget or {}),
        }


def judge(
    kind: str,
    value: float,
    sigma: float,
    budget: dict[str, float],
    *,
    unit: str = "mm",
    match_ok: bool = True,
    consistent: bool = True,
) -> MeasuredValue:
    """Flag a result whose +/- is too large, or whose matches disagree with the motion model
    (``consistent``: the joint fit's chi-square), and say which source to attack."""
    pm = COVERAGE_K * sigma
    ok = (
        match_ok
        and consistent
        and (
            pm <= RELIABLE_REL * abs(value)
            or (pm <= RELIABLE_ABS_MM and pm <= RELIABLE_REL_MAX * abs(value))
        )
    )
    advice = ""
    if not match_ok:
        advice = "the feature was not found reliably in the second view: mark a textured point"
    elif not consistent:
        advice = (
            "the matches disagree with the robot's motion model: re-mark the points "
            "on texture or take view B again"
        )
    elif not ok:
        worst = max(budget, key=lambda k: budget[k]) if budget else ""
        advice = {
            "motion": "robot motion dominates: use a larger baseline, tension slack tendons",
            "matching": "image localisation dominates: move closer or use a larger baseline",
            "marking": "marking dominates: zoom in and mark the points more precisely",
        }.get(worst, "move closer and use a larger baseline")
    return MeasuredValue(kind, float(value), float(sigma), unit, ok, advice, budget)
