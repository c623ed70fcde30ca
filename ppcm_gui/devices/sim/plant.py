"""Quasi-static physical plant of the simulated drive station and manipulator.

At each step the station's actuators move (stepper tendon units, ballscrew, pneumatic grippers,
tubes sliding under tension), then the backbone settles into the minimum of its elastic energy
(bending of the Ni-Ti tubes and disk springs + stretch of the taut tendons) over the six
curvature components, by a warm-started, line-searched Newton iteration. The formulation is
deliberately independent of ``ppcm_gui.control`` (see ``geometry.py``), so the simulator checks
the console's kinematics instead of echoing them. Every modelling choice is in docs/simulator.md.

Ground truth is exposed only through ``sim_*`` methods; the station node reports the ``read_*``
values, which carry sensor noise, offsets and injected faults.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from ppcm_gui.core import table_i
from ppcm_gui.core.config import Config, ConfigError
from ppcm_gui.core.station import GripperState, StationFault
from ppcm_gui.devices.sim.geometry import (
    N_SECTIONS,
    N_TENDONS,
    PlantGeometry,
    section_disk_sums,
    sinc_q,
)

MAX_SUBSTEP_S = 0.002  # longer steps are split so slip and motor integration stay accurate
MAX_STEP_S = 1.0
STUCK_SAMPLES = 20  # identical noisy readings in a row (40 ms) that reveal a frozen load cell
_MOVE_EPS_MM_S = 1e-6  # a velocity command above this counts as "commanded to move"
_DU_MAX = 0.01  # trust region: largest curvature change per Newton iteration [1/mm]
_DECREMENT_TOL = 1e-10  # Newton decrement [N mm] for convergence: ~30x the energy roundoff
_GRAVITY_FD_STEP = 1e-7
_FULL_STEP_DONE = 1e-4  # after a full Newton step from a decrement below this, the next is ~0
_DIAG6 = np.diag_indices(2 * N_SECTIONS)
# station fault bits as plain ints inside the step (IntFlag arithmetic is slow)
_INVALID = int(StationFault.INVALID_GRIPPER_COMBINATION)
_PRESSURE_LOW = int(StationFault.PRESSURE_LOW)
_MOTOR_STALL = int(StationFault.MOTOR_STALL)
_TENSION_SENSOR = int(StationFault.TENSION_SENSOR)
_BALLSCREW_LIMIT = int(StationFault.BALLSCREW_LIMIT)

# Table I: gripper a, b, c closed? -> areas of gripper d allowed while d is closed. Derived from
# the one definition in devices/table_i.py (shared with the station and the console).
VALID_COMBINATIONS: dict[tuple[bool, bool, bool], frozenset[int]] = {
    abc: frozenset(a for a in row if a != 0) for abc, row in table_i.TABLE_I.items()
}


class PlantFault(enum.Enum):
    """Faults the simulator can inject (tests, the GUI's simulator menu)."""

    TENDON_BREAK = "tendon break"  # per tendon: carries no tension any more
    SENSOR_STUCK = "sensor stuck"  # per tendon: load cell reading frozen
    SENSOR_DROPPED = "sensor dropped"  # per tendon: load cell reads 0
    PRESSURE_LOSS = "pressure loss"  # supply pressure decays to 0
    MOTOR_STALL = "motor stall"  # per tendon motor, or tendon=None for the ballscrew motor


_PER_TENDON = {PlantFault.TENDON_BREAK, PlantFault.SENSOR_STUCK, PlantFault.SENSOR_DROPPED}


def is_valid_combination(closed_abc: tuple[bool, bool, bool], d_area: int) -> bool:
    """True if (a, b, c closed?, area of d) is one of Table I's rows with d closed."""
    abc = tuple(bool(x) for x in closed_abc)
    return d_area != 0 and table_i.allows((*abc, True), d_area)  # type: ignore[arg-type]


def _bending_stiffness(config: Config) -> np.ndarray:
    """EI per section [N mm^2]: the concentric Ni-Ti tubes it holds plus the disk springs."""
    e_n_mm2 = config.backbone.youngs_modulus_gpa * 1e3
    tube_i = np.array(
        [
            math.pi / 64.0 * (sec.tube_outer_diameter_mm**4 - sec.tube_inner_diameter_mm**4)
            for sec in config.sections
        ]
    )
    # proximal: tubes 1, 2, 3; middle: tubes 2, 3; distal: tube 3
    summed = np.array([tube_i.sum(), tube_i[1:].sum(), tube_i[2]])
    return e_n_mm2 * summed + config.backbone.spring_bending_stiffness_nmm2


@dataclass
class _Evaluation:
    energy: float
    grad: np.ndarray  # (6,)
    hess: np.ndarray  # (6, 6) exact (piecewise) Hessian, may be indefinite
    hess_gn: np.ndarray  # (6, 6) Gauss-Newton part, always positive definite


class ElasticModel:
    """Elastic energy of the backbone and tendons as a function of the curvature vectors u.

    ``set_state`` fixes the section lengths and the tendon free lengths for one solve; the
    energy, its analytic gradient and Hessian, tensions and axial section forces follow.
    """

    def __init__(self, geom: PlantGeometry, config: Config) -> None:
        self.geom = geom
        self.ea_n = config.tendon.axial_stiffness_n
        self.ei = _bending_stiffness(config)
        self.gravity_m_s2 = config.sim.gravity_m_s2
        self.disk_mass_kg = np.array(
            [sec.section_mass_g / 1000.0 / sec.n_segments for sec in config.sections]
        )
        self._mask = geom.crosses.astype(float)
        self._straight = geom.drive_path_mm + geom.disk_height_mm * (
            self._mask @ geom.n_segments
        )  # the part of every path that does not depend on u: drive path + disks
        self.set_state(
            geom.s_min_mm.copy(), np.full(N_TENDONS, 1.0), np.ones(N_TENDONS, dtype=bool)
        )

    def set_state(self, s: np.ndarray, free: np.ndarray, carrying: np.ndarray) -> None:
        """Section lengths (3,), tendon free lengths (9,) and which tendons carry load (9,)."""
        g = self.geom
        self.s = np.array(s, dtype=float)  # copies: callers may change theirs in place
        self.a = g.arc_lengths(self.s)
        self.free = np.array(free, dtype=float)
        self.carrying = np.array(carrying, dtype=bool)
        self._w = self._mask * (g.n_segments * self.a)  # (9, 3)
        self._bend = np.repeat(self.ei * g.n_segments * self.a, 2)  # (6,)
        self._ka = np.where(self.carrying, self.ea_n / self.free, 0.0)
        self._a2 = self.a * self.a
        self._a2_list = self._a2.tolist()
        self._cache: tuple[np.ndarray | None, np.ndarray] = (None, np.zeros(N_TENDONS))

    # -- pieces -----------------------------------------------------------------------------
    def _sinc(self, u3: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """q_k = a_k^2 |u_k|^2 / 4 and S, dS/dq, d2S/dq2 per section (scalar math: 3 values)."""
        rows = []
        for (ux, uy), a2 in zip(u3.tolist(), self._a2_list, strict=True):
            q = a2 * (ux * ux + uy * uy) / 4.0
            rows.append((q, *sinc_q(q)))
        vals = np.array(rows)
        return vals[:, 0], vals[:, 1], vals[:, 2], vals[:, 3]

    def paths(self, u: np.ndarray) -> np.ndarray:
        """Geometric length drum -> anchor of every tendon (drive path included). (9,)"""
        u3 = u.reshape(N_SECTIONS, 2)
        _, s0, _, _ = self._sinc(u3)
        m = 1.0 - self.geom.pitch_radius_mm * (self.geom.hole_dirs @ u3.T)
        return self._straight + (self._w * m) @ s0

    def tensions(self, u: np.ndarray) -> np.ndarray:
        """True tendon tensions [N]: EA * stretch / free length, zero when slack or broken."""
        cached_u, ext = self._cache
        if cached_u is not u:  # the solver's last evaluation is usually at this very u
            ext = self.paths(u) - self.free
        return self._ka * np.maximum(ext, 0.0)

    def gravity_energy(self, u: np.ndarray) -> float:
        """Potential of the disk-lumped section masses, gravity along the port frame's -y."""
        if self.gravity_m_s2 == 0.0:
            return 0.0
        u3 = u.reshape(N_SECTIONS, 2)
        rot = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))  # section base, port frame
        pos = (0.0, 0.0, 0.0)
        total = 0.0
        for k in range(N_SECTIONS):
            n = int(self.geom.n_segments[k])
            summed, last, end = section_disk_sums(
                u3[k], float(self.a[k]), self.geom.disk_height_mm, n
            )
            total += self.disk_mass_kg[k] * (n * pos[1] + _dot(rot[1], summed))
            pos = tuple(pos[i] + _dot(rot[i], last) for i in range(3))
            rot = tuple(
                tuple(sum(rot[i][m] * end[m][j] for m in range(3)) for j in range(3))
                for i in range(3)
            )
        return self.gravity_m_s2 * total

    def energy(self, u: np.ndarray) -> float:
        """Bending + tendon stretch (+ gravity) energy [N mm]."""
        ext = self.paths(u) - self.free
        self._cache = (u, ext)
        ext = np.maximum(ext, 0.0)
        return 0.5 * float(self._bend @ (u * u) + self._ka @ (ext * ext)) + self.gravity_energy(u)

    def evaluate(self, u: np.ndarray) -> _Evaluation:
        """Energy, analytic gradient, exact and Gauss-Newton Hessians at u."""
        g = self.geom
        d = g.pitch_radius_mm
        e = g.hole_dirs
        u3 = u.reshape(N_SECTIONS, 2)
        _, s0, s1, s2 = self._sinc(u3)
        gk = s1 * self._a2 / 2.0  # d sinc / d u = gk * u
        hk = (s2 * self._a2 * self._a2 / 4.0).tolist()
        m = 1.0 - d * (e @ u3.T)  # (9, 3)
        ext = self._straight + (self._w * m) @ s0 - self.free
        self._cache = (u, ext)
        taut = ext > 0.0
        kt = np.where(taut, self._ka, 0.0)
        t = kt * ext
        # dP_i/du_k = w_ik [m_ik gk u_k - d s0_k e_i]
        jac = (
            self._w[:, :, None]
            * (m[:, :, None] * (gk[:, None] * u3)[None] - d * s0[None, :, None] * e[:, None, :])
        ).reshape(N_TENDONS, 2 * N_SECTIONS)
        energy = 0.5 * float(self._bend @ (u * u) + t @ ext)
        grad = self._bend * u + jac.T @ t
        hess_gn = (jac.T * kt) @ jac
        hess_gn[_DIAG6] += self._bend
        gk = gk.tolist()
        # curvature of the paths, block-diagonal per section:
        # sum_i t_i d2P_i/du_k2 = alpha_k (gk I + hk u u^T) - d gk (u beta^T + beta u^T)
        tw = t[:, None] * self._w
        alpha = np.sum(tw * m, axis=0).tolist()
        beta = (tw.T @ e).tolist()  # (3, 2)
        hess = hess_gn.copy()
        for k, ((ux, uy), (bx, by)) in enumerate(zip(u3.tolist(), beta, strict=True)):
            ag, ah, dg = alpha[k] * gk[k], alpha[k] * hk[k], d * gk[k]
            i = 2 * k
            hess[i, i] += ag + ah * ux * ux - 2.0 * dg * ux * bx
            hess[i + 1, i + 1] += ag + ah * uy * uy - 2.0 * dg * uy * by
            off = ah * ux * uy - dg * (ux * by + bx * uy)
            hess[i, i + 1] += off
            hess[i + 1, i] += off
        if self.gravity_m_s2 != 0.0:
            energy += self.gravity_energy(u)
            grad = grad + self._gravity_gradient(u)
        return _Evaluation(energy, grad, hess, hess_gn)

    def _gravity_gradient(self, u: np.ndarray) -> np.ndarray:
        # central differences: gravity is optional and small, its cost only paid when enabled
        out = np.empty(6)
        for j in range(6):
            du = np.zeros(6)
            du[j] = _GRAVITY_FD_STEP
            out[j] = (self.gravity_energy(u + du) - self.gravity_energy(u - du)) / (
                2.0 * _GRAVITY_FD_STEP
            )
        return out

    def axial_forces(self, u: np.ndarray) -> np.ndarray:
        """dE/ds_k at fixed u [N]: the force with which tendons and bending shorten section k."""
        u3 = u.reshape(N_SECTIONS, 2)
        q, s0, s1, _ = self._sinc(u3)
        m = 1.0 - self.geom.pitch_radius_mm * (self.geom.hole_dirs @ u3.T)
        t = self.tensions(u)
        dpath_ds = self._mask * m * (s0 + 2.0 * q * s1)[None, :]
        return 0.5 * self.ei * np.einsum("ij,ij->i", u3, u3) + t @ dpath_ds

    # -- equilibrium ------------------------------------------------------------------------
    def solve(
        self, u: np.ndarray, max_iter: int, *, tracking: bool = False
    ) -> tuple[np.ndarray, bool]:
        """Minimise the energy from u (warm start). Returns (u, converged).

        ``tracking`` (the per-step use) ends after a full Newton step from a small decrement
        without the confirming evaluation (reported as not converged): the next step's warm
        start continues from there.
        """
        u = np.array(u, dtype=float)
        for _ in range(max_iter):
            ev = self.evaluate(u)
            step, exact = self._newton_step(ev)
            decrement = -float(ev.grad @ step)
            if decrement < _DECREMENT_TOL:
                return u, True
            biggest = float(np.hypot(step[0::2], step[1::2]).max())
            if biggest > _DU_MAX:
                step *= _DU_MAX / biggest
                decrement *= _DU_MAX / biggest
                exact = False
            t = 1.0
            while True:
                trial = u + t * step
                e_trial = self.energy(trial)
                if e_trial <= ev.energy - 1e-4 * t * decrement:
                    u = trial
                    if tracking and exact and t == 1.0 and decrement < _FULL_STEP_DONE:
                        return u, False  # quadratic convergence: skip the confirming evaluation
                    break
                t *= 0.5
                if t < 1e-3:  # no descent left at the energy roundoff: treat as converged
                    return u, True
        return u, False

    @staticmethod
    def _newton_step(ev: _Evaluation) -> tuple[np.ndarray, bool]:
        """Exact Newton step where the Hessian is convex, else Gauss-Newton; (step, exact)."""
        try:
            np.linalg.cholesky(ev.hess)
            return np.linalg.solve(ev.hess, -ev.grad), True
        except np.linalg.LinAlgError:
            return np.linalg.solve(ev.hess_gn, -ev.grad), False


class _Grippers:
    """Four pneumatic grippers: accepted command, jaw travel and holding, Table I refusal."""

    def __init__(self, config: Config) -> None:
        self.close_time = config.drive.gripper_close_time_s
        self.open_time = config.drive.gripper_open_time_s
        self.command: tuple[bool, bool, bool, bool] = (True, True, True, True)
        self.jaw = np.ones(4)  # 0 open .. 1 closed

    def request(self, cmd: tuple[bool, bool, bool, bool], d_area: int) -> bool:
        """Accept a new command unless Table I forbids it (devices/table_i.py).

        Refused: d closed outside its area's row, and d open unless a, b, c are closed (or all
        four open: the power-up calibration). The previous command is kept.
        """
        if cmd == self.command:
            return True
        if not table_i.allows(cmd, d_area, calibration=True):
            return False
        self.command = cmd
        return True

    def advance(self, dt: float, pressure_ok: bool) -> None:
        if not pressure_ok:
            return  # no air: jaws cannot move
        for i, closed in enumerate(self.command):
            target = 1.0 if closed else 0.0
            duration = self.close_time if closed else self.open_time
            if duration <= 0.0:
                self.jaw[i] = target
            else:
                delta = dt / duration + 1e-12  # absorbs rounding: n steps of T/n arrive
                self.jaw[i] = (
                    min(target, self.jaw[i] + delta) if closed else max(target, self.jaw[i] - delta)
                )

    def holding(self, pressure_ok: bool) -> np.ndarray:
        """Which grippers clamp their tube: fully closed and enough pressure. (4,) bool"""
        return (self.jaw >= 1.0) & pressure_ok

    def states(self, pressure_ok: bool) -> tuple[GripperState, ...]:
        out = []
        for i, closed in enumerate(self.command):
            jaw = self.jaw[i]
            if not pressure_ok and (closed or jaw > 0.0):
                out.append(GripperState.FAULT)
            elif jaw >= 1.0:
                out.append(GripperState.CLOSED)
            elif jaw <= 0.0:
                out.append(GripperState.OPEN)
            else:
                out.append(GripperState.MOVING)
        return tuple(out)


class Plant:
    """The emulated robot and drive station, advanced by the station node at its tick rate."""

    def __init__(self, config: Config, *, seed: int = 0, calibrated: bool = True) -> None:
        if not isinstance(config, Config):
            raise TypeError(
                f"config must be a ppcm_gui.core.config.Config, got {type(config).__name__}"
            )
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise ValueError(f"seed = {seed!r}: expected an integer")
        slack_lo, slack_hi = config.sim.powerup_slack_mm
        if slack_lo > slack_hi:
            raise ConfigError(
                f"sim.powerup_slack_mm = {list(config.sim.powerup_slack_mm)}: must be [min, max] "
                "with min <= max"
            )
        self.config = config
        self.geom = PlantGeometry.from_config(config)
        self.model = ElasticModel(self.geom, config)
        self._rng = np.random.default_rng(seed)
        drive, sim = config.drive, config.sim
        self._area_bounds = np.asarray(drive.area_bounds_mm)
        self._t = 0.0
        # backbone
        self._s = self.geom.s_min_mm.copy()
        self._u = np.zeros(2 * N_SECTIONS)
        # tendons and their motors
        self._broken = np.zeros(N_TENDONS, dtype=bool)
        self._motor_pos = np.zeros(N_TENDONS)
        self._motor_vel = np.zeros(N_TENDONS)
        self._tendon_cmd = np.zeros(N_TENDONS)
        self._motor_stalled = np.zeros(N_TENDONS, dtype=bool)
        self._capstan_sign = np.zeros(N_TENDONS)  # +1 reeling in, -1 paying out (hysteresis)
        self.model.set_state(self._s, np.ones(N_TENDONS), ~self._broken)
        straight_paths = self.model.paths(self._u)
        if calibrated:
            free = straight_paths / (1.0 + config.control.tension_ref_n / self.model.ea_n)
        else:
            free = straight_paths + self._rng.uniform(slack_lo, slack_hi, N_TENDONS)
        self._offset = free  # motor odometry 0 <-> these free lengths (unknown to the console)
        # ballscrew and grippers
        self._ballscrew = 0.0
        self._ballscrew_vel = 0.0
        self._ballscrew_cmd = 0.0
        self._ballscrew_stalled = False
        self._grippers = _Grippers(config)
        self._pressure = drive.supply_pressure_mpa
        self._pressure_loss = False
        self._held = False
        # sensors
        self._sensor_offset = self._rng.uniform(
            -sim.tension_offset_max_n, sim.tension_offset_max_n, N_TENDONS
        )
        self._stuck = np.zeros(N_TENDONS, dtype=bool)
        self._stuck_value = np.zeros(N_TENDONS)
        self._dropped = np.zeros(N_TENDONS, dtype=bool)
        self._same_count = np.zeros(N_TENDONS, dtype=int)
        self._faults = StationFault.NONE
        self._settled = False
        self._sync_model()
        self._u, _ = self.model.solve(self._u, 100)
        self._tensions = self.model.tensions(self._u)
        self._readings = self._sample_sensors()
        self._prev_readings = self._readings.copy()

    # -- commands ---------------------------------------------------------------------------
    def step(
        self,
        dt: float,
        tendon_velocity_cmd_mm_s: np.ndarray,
        ballscrew_velocity_cmd_mm_s: float,
        gripper_cmd: tuple[bool, bool, bool, bool],
    ) -> None:
        """Advance the plant by dt seconds under the given station commands."""
        dt = _finite("dt", dt, 0.0, MAX_STEP_S, low_open=True)
        vel = np.asarray(tendon_velocity_cmd_mm_s, dtype=float)
        if vel.shape != (N_TENDONS,) or not np.all(np.isfinite(vel)):
            raise ValueError(
                f"tendon_velocity_cmd_mm_s = {tendon_velocity_cmd_mm_s!r}: expected 9 finite "
                "velocities in mm/s"
            )
        bs = _finite("ballscrew_velocity_cmd_mm_s", ballscrew_velocity_cmd_mm_s, -1e9, 1e9)
        if (
            not isinstance(gripper_cmd, tuple | list)
            or len(gripper_cmd) != 4
            or not all(isinstance(x, bool | np.bool_) for x in gripper_cmd)
        ):
            raise ValueError(f"gripper_cmd = {gripper_cmd!r}: expected 4 booleans (a, b, c, d)")
        faults = 0
        if self._held:
            vel, bs, grip = np.zeros(N_TENDONS), 0.0, (True, True, True, True)
        else:
            grip = tuple(bool(x) for x in gripper_cmd)
        if not self._grippers.request(grip, self.d_area()):
            faults |= _INVALID
        if bs != 0.0 and self._d_on_fixed_tube():
            faults |= _INVALID
            bs = 0.0
        self._tendon_cmd = vel.copy()
        self._ballscrew_cmd = bs
        n_sub = max(1, math.ceil(dt / MAX_SUBSTEP_S - 1e-9))
        h = dt / n_sub
        for _ in range(n_sub):
            faults |= self._advance(h)
        self._t += dt
        self._readings = self._sample_sensors()
        faults |= self._sensor_faults()
        if self._pressure < self.config.drive.min_hold_pressure_mpa:
            faults |= _PRESSURE_LOW
        self._faults = StationFault(faults)

    def hold(self) -> None:
        """Station safe hold (latched until :meth:`release_hold`): motors stop, grippers close.

        While held, ``step`` ignores the console's motion and gripper commands.
        """
        self._held = True
        self._motor_vel[:] = 0.0
        self._ballscrew_vel = 0.0
        self._tendon_cmd[:] = 0.0
        self._ballscrew_cmd = 0.0
        self._grippers.request((True, True, True, True), self.d_area())

    def release_hold(self) -> None:
        """Leave safe hold: ``step`` follows its commands again."""
        self._held = False

    @property
    def held(self) -> bool:
        return self._held

    # -- fault injection --------------------------------------------------------------------
    def inject(self, fault: PlantFault, tendon: int | None = None, **params: float) -> None:
        """Inject a fault. Tendon faults take ``tendon`` 0..8; SENSOR_STUCK accepts ``value``
        (the frozen reading, default the current one); MOTOR_STALL with tendon=None stalls the
        ballscrew motor; PRESSURE_LOSS takes no tendon."""
        fault = _fault(fault)
        allowed = {"value"} if fault is PlantFault.SENSOR_STUCK else set()
        unknown = sorted(set(params) - allowed)
        if unknown:
            raise ValueError(
                f"{unknown[0]} = {params[unknown[0]]!r}: unknown parameter for {fault.name}; "
                f"allowed: {', '.join(sorted(allowed)) or 'none'}"
            )
        i = self._tendon_arg(fault, tendon, required=fault in _PER_TENDON)
        if fault is PlantFault.TENDON_BREAK:
            self._broken[i] = True
            self._sync_model()
            self._tensions = self.model.tensions(self._u)
        elif fault is PlantFault.SENSOR_STUCK:
            value = params.get("value", self._readings[i])
            self._stuck_value[i] = _finite("value", value, -1e6, 1e6)
            self._stuck[i] = True
        elif fault is PlantFault.SENSOR_DROPPED:
            self._dropped[i] = True
        elif fault is PlantFault.PRESSURE_LOSS:
            self._pressure_loss = True
        elif i is None:
            self._ballscrew_stalled = True
        else:
            self._motor_stalled[i] = True

    def clear_fault(self, fault: PlantFault, tendon: int | None = None) -> None:
        """Remove an injected fault; tendon=None clears it on every tendon (and the ballscrew)."""
        fault = _fault(fault)
        i = self._tendon_arg(fault, tendon, required=False)
        sel = slice(None) if i is None else i
        if fault is PlantFault.TENDON_BREAK:
            self._broken[sel] = False  # a replaced tendon, same free length
            self._sync_model()
        elif fault is PlantFault.SENSOR_STUCK:
            self._stuck[sel] = False
        elif fault is PlantFault.SENSOR_DROPPED:
            self._dropped[sel] = False
        elif fault is PlantFault.PRESSURE_LOSS:
            self._pressure_loss = False
        else:
            self._motor_stalled[sel] = False
            if i is None:
                self._ballscrew_stalled = False

    @staticmethod
    def _tendon_arg(fault: PlantFault, tendon: int | None, *, required: bool) -> int | None:
        if tendon is None:
            if required:
                raise ValueError(f"{fault.name} needs tendon = 0..{N_TENDONS - 1}, got None")
            return None
        if fault is PlantFault.PRESSURE_LOSS:
            raise ValueError(f"tendon = {tendon!r}: PRESSURE_LOSS is not per tendon, pass None")
        if isinstance(tendon, bool) or not isinstance(tendon, int | np.integer):
            raise ValueError(f"tendon = {tendon!r}: expected an integer 0..{N_TENDONS - 1}")
        if not 0 <= tendon < N_TENDONS:
            raise ValueError(f"tendon = {tendon}: out of range, allowed 0..{N_TENDONS - 1}")
        return int(tendon)

    # -- sensors (what the station reports) -------------------------------------------------
    def read_tendon_positions(self) -> np.ndarray:
        """Motor odometry [mm] paid out since the station's zero. (9,)"""
        return self._motor_pos.copy()

    def read_tensions(self) -> np.ndarray:
        """Load-cell readings [N] of the last step: noise, offsets and sensor faults applied."""
        return self._readings.copy()

    def read_grippers(self) -> tuple[GripperState, ...]:
        """Confirmed states of grippers a, b, c, d."""
        return self._grippers.states(self._pressure_ok())

    def read_ballscrew_position(self) -> float:
        return float(self._ballscrew)

    def read_pressure(self) -> float:
        return float(self._pressure)

    def faults(self) -> StationFault:
        """Fault conditions the station detected during the last step (not latched)."""
        return self._faults

    def d_area(self) -> int:
        """Area (1, 2, 3 = I, II, III) of gripper d on the ballscrew."""
        b = self._area_bounds
        if self._ballscrew < b[1]:
            return 1
        return 2 if self._ballscrew < b[2] else 3

    # -- ground truth -----------------------------------------------------------------------
    def sim_configuration(self) -> np.ndarray:
        """(3, 3): rows proximal/middle/distal, columns kappa >= 0 [1/mm], phi [rad], s [mm]."""
        u3 = self._u.reshape(N_SECTIONS, 2)
        kappa = np.hypot(u3[:, 0], u3[:, 1])
        phi = np.where(kappa > 0.0, np.arctan2(u3[:, 1], u3[:, 0]), 0.0)
        return np.column_stack([kappa, phi, self._s])

    def sim_curvature_vectors(self) -> np.ndarray:
        """(3, 2) curvature vectors u_k = kappa (cos phi, sin phi) [1/mm]."""
        return self._u.reshape(N_SECTIONS, 2).copy()

    def sim_tensions(self) -> np.ndarray:
        """True tendon tensions inside the manipulator [N]. (9,)"""
        return self._tensions.copy()

    def sim_section_lengths(self) -> np.ndarray:
        return self._s.copy()

    def sim_free_lengths(self) -> np.ndarray:
        """Unstretched tendon lengths drum -> anchor [mm] (odometry + hidden offset). (9,)"""
        return self._offset + self._motor_pos

    def sim_energy(self) -> float:
        """Elastic (+ gravity) energy of the current state [N mm]."""
        return self.model.energy(self._u)

    # -- internals --------------------------------------------------------------------------
    def _pressure_ok(self) -> bool:
        return self._pressure >= self.config.drive.min_hold_pressure_mpa

    def _sync_model(self) -> None:
        self.model.set_state(self._s, self._offset + self._motor_pos, ~self._broken)
        self._settled = False

    def _model_current(self) -> bool:
        """The model already holds this state and its solution was confirmed: nothing to do."""
        m = self.model
        return (
            self._settled
            and np.array_equal(m.s, self._s)
            and np.array_equal(m.free, self._offset + self._motor_pos)
        )

    def _d_on_fixed_tube(self) -> bool:
        """Accepted command closes d on a tube its own gripper fixes (Table I "Fixed")."""
        cmd = self._grippers.command
        return bool(cmd[3] and cmd[self.d_area() - 1])

    def _advance(self, h: float) -> int:
        faults = 0
        drive = self.config.drive
        # pneumatics
        supply = drive.supply_pressure_mpa
        rate = supply / self.config.sim.pressure_decay_time_s * h
        self._pressure = (
            max(0.0, self._pressure - rate)
            if self._pressure_loss
            else min(supply, self._pressure + rate)
        )
        ok = self._pressure_ok()
        self._grippers.advance(h, ok)
        holding = self._grippers.holding(ok)
        # tendon motors: velocity with acceleration and speed limits; a stalled one stays put
        if self._tendon_cmd.any() or self._motor_vel.any():
            faults |= self._advance_motors(h)
        # ballscrew and the tube it drives
        faults |= self._advance_ballscrew(h, holding)
        # free tubes slide back under the axial load (Coulomb + viscous)
        self._slip(h, holding)
        # quasi-static equilibrium of the backbone (skipped while nothing changes)
        if not self._model_current():
            self._sync_model()
            self._u, self._settled = self.model.solve(
                self._u, self.config.sim.newton_iterations_per_step, tracking=True
            )
            self._tensions = self.model.tensions(self._u)
        return faults

    def _advance_motors(self, h: float) -> int:
        drive = self.config.drive
        faults = 0
        target = np.clip(
            self._tendon_cmd, -drive.tendon_speed_max_mm_s, drive.tendon_speed_max_mm_s
        )
        dv = np.clip(
            target - self._motor_vel,
            -drive.tendon_accel_max_mm_s2 * h,
            drive.tendon_accel_max_mm_s2 * h,
        )
        self._motor_vel = np.where(self._motor_stalled, 0.0, self._motor_vel + dv)
        self._motor_pos = self._motor_pos + self._motor_vel * h
        if np.any(self._motor_stalled & (np.abs(self._tendon_cmd) > _MOVE_EPS_MM_S)):
            faults |= _MOTOR_STALL
        moving = self._motor_vel != 0.0
        self._capstan_sign = np.where(moving, -np.sign(self._motor_vel), self._capstan_sign)
        return faults

    def _advance_ballscrew(self, h: float, holding: np.ndarray) -> int:
        drive = self.config.drive
        faults = 0
        target = float(
            np.clip(
                self._ballscrew_cmd, -drive.ballscrew_speed_max_mm_s, drive.ballscrew_speed_max_mm_s
            )
        )
        if self._ballscrew_stalled:
            self._ballscrew_vel = 0.0
            if abs(self._ballscrew_cmd) > _MOVE_EPS_MM_S:
                faults |= _MOTOR_STALL
            return faults
        dv = float(
            np.clip(
                target - self._ballscrew_vel,
                -drive.ballscrew_accel_max_mm_s2 * h,
                drive.ballscrew_accel_max_mm_s2 * h,
            )
        )
        self._ballscrew_vel += dv
        area = self.d_area()
        lo, hi = 0.0, drive.ballscrew_travel_mm
        if self._grippers.jaw[3] > 0.0:  # a closing or closed jaw cannot leave its area
            b = self._area_bounds
            lo = float(b[area - 1])
            hi = float(b[area]) - (1e-6 if area < 3 else 0.0)
        dx = self._ballscrew_vel * h
        new = min(hi, max(lo, self._ballscrew + dx))
        j = area - 1
        if holding[3]:
            if holding[j]:  # d and the tube's own gripper both clamp: the screw cannot turn
                new = self._ballscrew
                if abs(target) > _MOVE_EPS_MM_S:
                    faults |= _MOTOR_STALL
            else:
                ds = float(
                    np.clip(
                        new - self._ballscrew,
                        self.geom.s_min_mm[j] - self._s[j],
                        self.geom.s_max_mm[j] - self._s[j],
                    )
                )
                new = self._ballscrew + ds
                self._s[j] += ds
        if new != self._ballscrew + dx:  # stopped by an end of travel or a mechanical stop
            self._ballscrew_vel = 0.0
            if abs(target) > _MOVE_EPS_MM_S:
                faults |= _BALLSCREW_LIMIT
        self._ballscrew = new
        return faults

    def _slip(self, h: float, holding: np.ndarray) -> None:
        """Tubes no gripper holds or drives slide relative to their outer tube (or the port).

        A free tube carries the free tubes inside it along (Table I "Movable"); it moves when
        the axial load of the tendons exceeds the static friction, at a viscous rate beyond it.
        """
        sim = self.config.sim
        driven = np.zeros(3, dtype=bool)
        if holding[3]:
            driven[self.d_area() - 1] = True
        constrained = holding[:3] | driven
        if constrained.all():
            return
        force = self.model.axial_forces(self._u)
        velocity = np.zeros(3)  # absolute tip velocities of tubes 1..3 from sliding only
        for j in range(3):
            if constrained[j]:
                continue
            inner = next((m for m in range(j + 1, 3) if constrained[m]), None)
            load = force[j] - (force[inner] if inner is not None else 0.0)
            excess = abs(load) - sim.tube_friction_n
            outer = velocity[j - 1] if j > 0 else 0.0
            slide = (
                -math.copysign(excess, load) / sim.tube_slip_damping_n_s_per_mm
                if excess > 0
                else 0.0
            )
            velocity[j] = outer + slide
        ds = np.diff(np.concatenate([[0.0], velocity])) * h
        self._s = np.clip(self._s + ds, self.geom.s_min_mm, self.geom.s_max_mm)

    def _sample_sensors(self) -> np.ndarray:
        sim = self.config.sim
        noise = (
            self._rng.normal(0.0, sim.tension_noise_std_n, N_TENDONS)
            if (sim.tension_noise_std_n > 0.0)
            else np.zeros(N_TENDONS)
        )
        at_sensor = self._tensions
        if sim.capstan_mu > 0.0:
            wrap = math.radians(sim.capstan_wrap_angle_deg)
            at_sensor = at_sensor * np.exp(sim.capstan_mu * wrap * self._capstan_sign)
        reading = at_sensor + self._sensor_offset + noise
        reading = np.where(self._stuck, self._stuck_value, reading)
        return np.where(self._dropped, 0.0, reading)

    def _sensor_faults(self) -> int:
        same = self._readings == self._prev_readings
        self._same_count = np.where(same, self._same_count + 1, 0)
        self._prev_readings = self._readings.copy()
        dropped = np.any(self._readings == 0.0)
        stuck = self.config.sim.tension_noise_std_n > 0.0 and np.any(
            self._same_count >= STUCK_SAMPLES
        )
        return _TENSION_SENSOR if (dropped or stuck) else 0


def _dot(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _fault(fault: object) -> PlantFault:
    if not isinstance(fault, PlantFault):
        raise ValueError(
            f"fault = {fault!r}: expected a PlantFault ({', '.join(f.name for f in PlantFault)})"
        )
    return fault


def _finite(name: str, value: object, lo: float, hi: float, *, low_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise ValueError(f"{name} = {value!r}: expected a number in [{lo}, {hi}]")
    v = float(value)
    bad_low = v <= lo if low_open else v < lo
    if not math.isfinite(v) or bad_low or v > hi:
        bracket = "(" if low_open else "["
        raise ValueError(f"{name} = {value!r}: out of range, allowed {bracket}{lo}, {hi}]")
    return v
