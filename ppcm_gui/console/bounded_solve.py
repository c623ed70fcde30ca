"""Damped least squares with hard section limits: the solver behind the teleoperation modes.

A mode asks for a task-space velocity; :func:`solve_mode` finds the configuration velocity that
realises it best within the rate limits while never driving a section beyond kappa_max,
bend_max or its length range (an active set on the limits that have no slack left).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ppcm_gui.console.rates import (
    RateLimits,
    convert_udot,
    curvature_vectors,
    realised_udot,
    scale_to_limits,
)
from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.core.limits import bend_angle

#: Damping of the least-squares solves, relative to the largest singular value.
DLS_DAMPING = 0.02


def dls(A: np.ndarray, v: np.ndarray, damping: float = DLS_DAMPING) -> np.ndarray:
    """Damped least squares A^T (A A^T + lambda^2 I)^-1 v, lambda relative to A's norm."""
    if A.size == 0:
        return np.zeros(A.shape[1])
    lam = damping * float(np.linalg.norm(A, 2))
    return A.T @ np.linalg.solve(A @ A.T + lam * lam * np.eye(A.shape[0]), v)


def solve_with_bounds(
    A: np.ndarray,
    v: np.ndarray,
    G: np.ndarray,
    slack: np.ndarray,
    dt: float,
    damping: float = DLS_DAMPING,
) -> np.ndarray:
    """DLS of A x = v subject to G x <= slack / dt, with bounds at zero slack made hard.

    Active set: a bound with no slack left that the solution would push outward is added, the
    problem is re-solved in the null space of the active gradients (the outward component zeroed,
    the remaining parameters take over). Bounds with slack left limit the step by one common
    factor so none is crossed within ``dt`` and the direction is kept.
    """
    m = A.shape[1]
    active: list[int] = []
    x = np.zeros(m)
    for _ in range(len(slack) + 1):
        if active:
            _, sv, vt = np.linalg.svd(G[active])
            rank = int(np.sum(sv > 1e-12 * max(sv[0], 1e-300)))
            null = vt[rank:].T
        else:
            null = np.eye(m)
        if null.shape[1] == 0:
            return np.zeros(m)
        x = null @ dls(A @ null, v, damping)
        rates = G @ x
        new = [
            i
            for i in range(len(slack))
            if i not in active and slack[i] <= 1e-12 and rates[i] > 1e-15
        ]
        if not new:
            break
        active += new
    rates = G @ x
    factor = 1.0
    for i in range(len(slack)):
        if i not in active and rates[i] > 0.0:
            factor = min(factor, max(float(slack[i]), 0.0) / (dt * rates[i]))
    return x * factor


def section_bounds(
    model: ManipulatorModel, C: np.ndarray, params: Sequence[tuple[int, int]]
) -> tuple[np.ndarray, np.ndarray]:
    """Gradients (c, len(params)) and slacks (c,) of kappa_max, bend_max and the s range.

    ``params`` lists the free parameters as (section, column) with column 0 = ux, 1 = uy, 2 = s.
    """
    index = {p: i for i, p in enumerate(params)}
    rows: list[np.ndarray] = []
    slacks: list[float] = []
    u = curvature_vectors(C)
    for k in sorted({p[0] for p in params}):
        kappa, s = float(C[k, 0]), float(C[k, 2])
        disk = model.sections[k].disk_length
        ell = s - disk
        e = u[k] / kappa if kappa > 0.0 else np.zeros(2)

        def gradient(du: np.ndarray, ds: float, k: int = k) -> np.ndarray:
            g = np.zeros(len(params))
            for j, value in ((0, du[0]), (1, du[1]), (2, ds)):
                if (k, j) in index:
                    g[index[(k, j)]] = value
            return g

        rows.append(gradient(e, 0.0))
        slacks.append(float(model.kappa_max[k]) - kappa)
        rows.append(gradient(ell * e, kappa))
        slacks.append(float(model.bend_max[k]) - bend_angle(kappa, s, disk))
        if (k, 2) in index:
            rows.append(gradient(np.zeros(2), 1.0))
            slacks.append(float(model.s_max[k]) - s)
            rows.append(gradient(np.zeros(2), -1.0))
            slacks.append(s - float(model.s_min[k]))
    return np.array(rows).reshape(-1, len(params)), np.array(slacks)


def _scales(params: Sequence[tuple[int, int]], limits: RateLimits) -> np.ndarray:
    """Per-parameter rate limit: solving for x / scale balances curvature against length."""
    return np.array([limits.s if j == 2 else limits.kappa for _, j in params])


def _solve_params(
    model: ManipulatorModel,
    C: np.ndarray,
    A_full: np.ndarray,
    v: np.ndarray,
    params: Sequence[tuple[int, int]],
    limits: RateLimits,
    dt: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Bounded DLS of ``A_full[:, params] x = v`` in rate-normalised units; (u_dot, s_dot)."""
    udot, sdot = np.zeros((3, 2)), np.zeros(3)
    if not params:
        return udot, sdot
    w = _scales(params, limits)
    A = A_full[:, [3 * k + j for k, j in params]] * w
    G, slack = section_bounds(model, C, params)
    x = solve_with_bounds(A, v, G * w, slack, dt) * w
    for (k, j), value in zip(params, x, strict=True):
        if j == 2:
            sdot[k] = value
        else:
            udot[k, j] = value
    return udot, sdot


def solve_mode(
    model: ManipulatorModel,
    C: np.ndarray,
    task: np.ndarray,
    jac: np.ndarray,
    v: np.ndarray,
    params: Sequence[tuple[int, int]],
    limits: RateLimits,
    dt: float,
) -> np.ndarray:
    """Solve ``task @ jac[:, params] x = v`` within bounds; (3, 3) configuration velocity.

    A near-straight section can only realise part of its u_dot this period (its plane turns
    first); the other parameters are then re-solved for what it leaves undone.
    """
    A_full = task @ jac
    udot, sdot = _solve_params(model, C, A_full, v, params, limits, dt)
    cdot, near = convert_udot(C, udot, sdot, limits)
    fixed = [p for p in params if p[0] in near and p[1] != 2]
    rest = [p for p in params if p not in fixed]
    if fixed and rest:
        done = realised_udot(C, cdot)
        v_rest = v - sum(A_full[:, 3 * k + j] * done[k, j] for k, j in fixed)
        udot2, sdot2 = _solve_params(model, C, A_full, v_rest, rest, limits, dt)
        cdot2, _ = convert_udot(C, udot2, sdot2, limits)
        cdot2[near, :2] = cdot[near, :2]
        cdot = cdot2
    return scale_to_limits(cdot, limits)
