"""Teleoperation modes beyond section-by-section driving: camera, platform, retraction.

Pure logic (no Qt, no threads), evaluated by the input mapper at the poll rate from the newest
measured configuration. Every mode returns a configuration velocity (3, 3) (rows proximal,
middle, distal; columns kappa_dot [1/(mm s)], phi_dot [rad/s], s_dot [mm/s]) that is within the
``[control]`` rate limits, pushes at most one section's length (the worker's push-pull rule) and
never drives a section beyond kappa_max, bend_max or its length range.

Solving happens on the singularity-free curvature vector ``u = kappa (cos phi, sin phi)`` of each
section, so a straight section is no special case; only the final conversion to
(kappa_dot, phi_dot) has to pick a bending plane near straight (:func:`rates_from_udot`).
Conventions (see docs/teleoperation.md): the camera is the tip frame, it looks along +z, image
right is +x and image up is -y (as in the endoscope renderer).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.core.config import ControlConfig
from ppcm_gui.core.limits import bend_angle

#: Default poll period of the input thread (s): limits look one period ahead.
POLL_DT_S = 0.01
#: Damping of the least-squares solves, relative to the largest singular value.
DLS_DAMPING = 0.02
#: Near straight, the bending plane turns towards the wanted one in about this time (s).
PHI_SETTLE_S = 0.1
#: Near straight, curvature grows only once the plane is within this angle of the wanted one.
ALIGN_RAD = math.radians(10.0)
#: Length rates below this fraction of the limit are dropped: each one starts a push-pull
#: (re-gripping) sequence in the worker, which a negligible s_dot is not worth.
S_DEADBAND = 0.02
#: Retraction path metric: a curvature change |du| counts as the tip displacement it causes on a
#: 100 mm arc, ell^2 |du| / 2 (mm), so one spacing is comparable in bend and in length.
CURVATURE_SCALE_MM2 = 5000.0


@dataclass(frozen=True, slots=True)
class RateLimits:
    """Operator rate limits from ``[control]``, phi in rad/s."""

    kappa: float
    phi: float
    s: float
    straight_kappa: float

    @classmethod
    def from_control(cls, control: ControlConfig) -> RateLimits:
        return cls(
            control.kappa_rate_max_per_mm_s,
            math.radians(control.phi_rate_max_deg_s),
            control.s_rate_max_mm_s,
            control.straight_kappa_per_mm,
        )

    @property
    def array(self) -> np.ndarray:
        return np.array([self.kappa, self.phi, self.s])


# --------------------------------------------------------------------------- conversions


def check_configuration(C: object) -> np.ndarray:
    """C as a finite (3, 3) float array, or a ValueError naming the value."""
    arr = np.asarray(C, dtype=float)
    if arr.shape != (3, 3) or not np.all(np.isfinite(arr)):
        raise ValueError(f"configuration = {C!r}: expected a finite (3, 3) array")
    return arr


def steering_configuration(
    measured: object, commanded: object, straight_kappa: float
) -> np.ndarray:
    """Measured configuration with the commanded phi where a section is nearly straight.

    What a ``configuration_provider`` should return from a snapshot: the controller bends a
    near-straight section in its *commanded* plane (the measured phi there is noise), so the
    modes must turn that plane, not the measured one.
    """
    out = check_configuration(measured).copy()
    cmd = check_configuration(commanded)
    near = out[:, 0] < straight_kappa
    out[near, 1] = cmd[near, 1]
    return out


def stick(name: str, value: float) -> float:
    """A stick deflection checked to be finite and in [-1, 1]."""
    x = float(value)
    if not (math.isfinite(x) and -1.0 <= x <= 1.0):
        raise ValueError(f"{name} = {value!r}: out of range, allowed [-1, 1]")
    return x


def curvature_vectors(C: np.ndarray) -> np.ndarray:
    """(3, 2) u = kappa (cos phi, sin phi) per section."""
    return C[:, :1] * np.column_stack([np.cos(C[:, 1]), np.sin(C[:, 1])])


def configuration_from_u(u: np.ndarray, s: np.ndarray, phi_straight: np.ndarray) -> np.ndarray:
    """(3, 3) configuration with kappa = |u|; a zero u keeps ``phi_straight``."""
    kappa = np.hypot(u[:, 0], u[:, 1])
    phi = np.where(kappa > 0.0, np.arctan2(u[:, 1], u[:, 0]), phi_straight)
    return np.column_stack([kappa, phi, s])


def rates_from_udot(
    C: np.ndarray, udot: np.ndarray, sdot: np.ndarray, limits: RateLimits
) -> np.ndarray:
    """(kappa_dot, phi_dot, s_dot) (3, 3) that realise u_dot (3, 2), scaled into the rate limits.

    Away from straight this is exact: kappa_dot = u_dot . e_phi, phi_dot = u_dot . e_perp / kappa.
    Below ``straight_kappa`` the controller bends in the *commanded* plane, so the plane is turned
    towards u_dot's direction first (never faster than the wanted tangential motion) and
    curvature grows only once it is within ``ALIGN_RAD``; straightening (u_dot against the plane)
    is always allowed. Each realised component is therefore a part of the wanted one, never
    against it. The whole (3, 3) is scaled by one factor, keeping its direction.
    """
    return scale_to_limits(_convert(C, udot, sdot, limits)[0], limits)


def _convert(
    C: np.ndarray, udot: np.ndarray, sdot: np.ndarray, limits: RateLimits
) -> tuple[np.ndarray, list[int]]:
    """Unscaled :func:`rates_from_udot` and the sections it treated as near straight."""
    out = np.zeros((3, 3))
    out[:, 2] = sdot
    near: list[int] = []
    for k in range(3):
        kappa, phi = float(C[k, 0]), float(C[k, 1])
        ux, uy = float(udot[k, 0]), float(udot[k, 1])
        if ux == 0.0 and uy == 0.0:
            continue
        cp, sp = math.cos(phi), math.sin(phi)
        radial, tangential = ux * cp + uy * sp, uy * cp - ux * sp
        if kappa >= limits.straight_kappa and kappa > 0.0:
            out[k, 0], out[k, 1] = radial, tangential / kappa
            continue
        near.append(k)
        delta = math.remainder(math.atan2(uy, ux) - phi, 2.0 * math.pi)
        turn = min(limits.phi, abs(delta) / PHI_SETTLE_S)
        if kappa > 0.0:
            turn = min(turn, abs(tangential) / kappa)
        out[k, 1] = math.copysign(turn, delta)
        if radial < 0.0:
            out[k, 0] = radial if kappa > 0.0 else 0.0
        else:
            cos_a = math.cos(ALIGN_RAD)
            out[k, 0] = radial * max(0.0, (math.cos(delta) - cos_a) / (1.0 - cos_a))
    return out, near


def realised_udot(C: np.ndarray, cdot: np.ndarray) -> np.ndarray:
    """(3, 2) first-order u_dot of a (kappa_dot, phi_dot) command at C."""
    cp, sp = np.cos(C[:, 1]), np.sin(C[:, 1])
    kd, wd = cdot[:, 0], C[:, 0] * cdot[:, 1]
    return np.column_stack([kd * cp - wd * sp, kd * sp + wd * cp])


def scale_to_limits(cdot: np.ndarray, limits: RateLimits) -> np.ndarray:
    """``cdot`` times the largest factor <= 1 that keeps every entry within its rate limit."""
    lim = limits.array
    peak = float(np.max(np.abs(cdot) / lim))
    if peak <= 1.0:
        return cdot
    # The clip only removes rounding: the controller reports any excess as "clamped".
    return np.clip(cdot / peak, -lim, lim)


# --------------------------------------------------------------------------- jacobians


def _hat(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _left_jacobian(r: np.ndarray) -> np.ndarray:
    """SO(3) left Jacobian: spatial angular velocity = J_l(r) r_dot for R = exp([r])."""
    theta = float(np.linalg.norm(r))
    t2 = theta * theta
    if theta < 1e-3:
        a = 0.5 - t2 / 24.0 + t2 * t2 / 720.0
        b = 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0
    else:
        a = (1.0 - math.cos(theta)) / t2
        b = (theta - math.sin(theta)) / (t2 * theta)
    h = _hat(r)
    return np.eye(3) + a * h + b * (h @ h)


def tip_angular_jacobian(model: ManipulatorModel, C: np.ndarray) -> np.ndarray:
    """(3, 9) world angular velocity of the tip per (ux, uy, s) of each section (analytic).

    A torsion-free arc turns about (-sin phi, cos phi, 0) by kappa ell: its rotation vector is
    ell (-uy, ux, 0), linear in u, so only the SO(3) left Jacobian and the base frames enter.
    """
    frames = model.section_frames(C)
    u = curvature_vectors(C)
    out = np.zeros((3, 9))
    for k in range(3):
        ell = float(C[k, 2]) - model.sections[k].disk_length
        r = np.array([-ell * u[k, 1], ell * u[k, 0], 0.0])
        m = frames[k][:3, :3] @ _left_jacobian(r)
        out[:, 3 * k] = m[:, 1] * ell
        out[:, 3 * k + 1] = -m[:, 0] * ell
        out[:, 3 * k + 2] = m @ np.array([-u[k, 1], u[k, 0], 0.0])
    return out


def section_tip_position_jacobian(
    model: ManipulatorModel, C: np.ndarray, tip: int, steps: tuple[float, float] = (1e-6, 1e-3)
) -> np.ndarray:
    """(3, 9) d(position of section ``tip``'s end)/d(ux, uy, s per section), central differences.

    Frames are smooth in u (not in kappa, phi), so differencing in u is exact to O(h^2) even at
    the straight pose. Columns of sections beyond ``tip`` are zero.
    """
    u = curvature_vectors(C)
    base = np.column_stack([u, C[:, 2]])
    out = np.zeros((3, 9))
    for k in range(tip):
        for j in range(3):
            h = steps[1] if j == 2 else steps[0]
            pts = []
            for sign in (1.0, -1.0):
                q = base.copy()
                q[k, j] += sign * h
                c = configuration_from_u(q[:, :2], q[:, 2], C[:, 1])
                pts.append(model.section_frames(c)[tip][:3, 3])
            out[:, 3 * k + j] = (pts[0] - pts[1]) / (2.0 * h)
    return out


# --------------------------------------------------------------------------- constrained DLS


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


def _solve_mode(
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
    cdot, near = _convert(C, udot, sdot, limits)
    fixed = [p for p in params if p[0] in near and p[1] != 2]
    rest = [p for p in params if p not in fixed]
    if fixed and rest:
        done = realised_udot(C, cdot)
        v_rest = v - sum(A_full[:, 3 * k + j] * done[k, j] for k, j in fixed)
        udot2, sdot2 = _solve_params(model, C, A_full, v_rest, rest, limits, dt)
        cdot2, _ = _convert(C, udot2, sdot2, limits)
        cdot2[near, :2] = cdot[near, :2]
        cdot = cdot2
    return scale_to_limits(cdot, limits)


# --------------------------------------------------------------------------- modes


class CameraSteering:
    """Stick -> tip rotation about the camera's x/y axes, as on a videoscope.

    ``up`` turns the view up (tip z towards camera -y: rotation about +x), ``right`` turns it
    right (towards +x: rotation about +y); both in [-1, 1], full stick = ``rate_rad_s``. The
    roll about the viewing axis is left free (the manipulator is torsion-free). Only the
    curvature of ``sections`` moves (default distal only); lengths never change here.
    """

    def __init__(
        self,
        model: ManipulatorModel,
        control: ControlConfig,
        sections: Sequence[int] = (2,),
        *,
        rate_rad_s: float | None = None,
        dt: float = POLL_DT_S,
    ) -> None:
        self.model = model
        self.limits = RateLimits.from_control(control)
        self.sections = sections
        # TODO(config): a [control] key for the camera-mode turn rate; phi's limit meanwhile.
        self.rate = self.limits.phi if rate_rad_s is None else float(rate_rad_s)
        if not self.rate > 0.0:
            raise ValueError(f"rate_rad_s = {rate_rad_s!r}: expected > 0")
        self.dt = dt

    @property
    def sections(self) -> tuple[int, ...]:
        return self._sections

    @sections.setter
    def sections(self, value: Sequence[int]) -> None:
        chosen = tuple(sorted(set(value)))
        if not chosen or any(isinstance(k, bool) or k not in (0, 1, 2) for k in chosen):
            raise ValueError(f"sections = {value!r}: expected a non-empty subset of (0, 1, 2)")
        self._sections = chosen

    def velocity(self, C: object, up: float, right: float) -> np.ndarray:
        arr = check_configuration(C)
        omega = np.array([stick("up", up), stick("right", right)]) * self.rate
        if not np.any(omega):
            return np.zeros((3, 3))
        rot = self.model.tip_pose(arr)[:3, :3]
        params = [(k, j) for k in self._sections for j in (0, 1)]
        jac = tip_angular_jacobian(self.model, arr)
        # Body angular velocity about camera x and y: rows x^T and y^T of the tip rotation.
        return _solve_mode(self.model, arr, rot[:, :2].T, jac, omega, params, self.limits, self.dt)


class PlatformMode:
    """Proximal and middle move the distal section like a mobile base (paper Sec. IV-B).

    ``right``/``up``/``forward`` in [-1, 1] ask the distal base (tip of the middle section) to
    move along camera +x / -y / +z at up to ``speed_mm_s``; the distal configuration is not
    touched. The worker pushes one section's length at a time, so the middle's length is used
    and the proximal's only when the middle's is at its bound.
    """

    def __init__(
        self,
        model: ManipulatorModel,
        control: ControlConfig,
        *,
        speed_mm_s: float | None = None,
        dt: float = POLL_DT_S,
    ) -> None:
        self.model = model
        self.limits = RateLimits.from_control(control)
        self.speed = self.limits.s if speed_mm_s is None else float(speed_mm_s)
        if not self.speed > 0.0:
            raise ValueError(f"speed_mm_s = {speed_mm_s!r}: expected > 0")
        self.dt = dt

    def velocity(self, C: object, right: float, up: float, forward: float) -> np.ndarray:
        arr = check_configuration(C)
        v_cam = np.array([stick("right", right), -stick("up", up), stick("forward", forward)])
        if not np.any(v_cam):
            return np.zeros((3, 3))
        v = self.model.tip_pose(arr)[:3, :3] @ (v_cam * self.speed)
        jac = section_tip_position_jacobian(self.model, arr, tip=2)
        bend = [(k, j) for k in (0, 1) for j in (0, 1)]
        for pusher in (1, 0):
            cdot = _solve_mode(
                self.model, arr, np.eye(3), jac, v, [*bend, (pusher, 2)], self.limits, self.dt
            )
            if abs(cdot[pusher, 2]) >= S_DEADBAND * self.limits.s:
                return cdot
        return _solve_mode(self.model, arr, np.eye(3), jac, v, bend, self.limits, self.dt)


# --------------------------------------------------------------------------- retraction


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
