"""Algorithm 1 of the paper, made safe: decoupled IK velocity + tension compensation + limits.

One :meth:`Controller.step` per control tick: odometry and tensions -> geometric tendon lengths
(tendon stretch removed) -> configuration by the decoupled forward map -> ``J(C) @ Cdot`` ->
compliance feed-forward (the stretch of the tensions the commanded bend needs) -> tension
compensation -> slack guard -> speed saturation (whole vector scaled, so the commanded
shape direction is kept). Pure and single-threaded: the worker owns the clock and the station.

What the paper leaves out (see docs/validation.md): the tendons stretch by far more than a bend
changes their length, so lengths are estimated as ``(p + offset) (1 + T/EA) - drive_path``; and the
paper's per-tendon PID pulls every tension to F_ref, which erases the differential tension a bend
needs, so the default ``"group"`` mode regulates each group's *minimum* tension with a common-mode
velocity (common mode changes tension, not kappa/phi).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ppcm_gui.control.compliance import ComplianceFeedforward
from ppcm_gui.control.params import with_control_changes
from ppcm_gui.core import limits
from ppcm_gui.core.config import Config

if TYPE_CHECKING:
    from ppcm_gui.control.kinematics import ManipulatorModel

# Tendon groups (0-based): A = tendons 1-3 bend the distal section, B = 4-6 the middle,
# C = 7-9 the proximal (paper eq. 3). GROUP_OF_SECTION[k] = tendons that bend section k.
GROUP_OF_SECTION = ((6, 7, 8), (3, 4, 5), (0, 1, 2))
_GROUPS = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8]])
_FAILED_FORWARD_LIMIT = 10  # consecutive infeasible length estimates before the tick raises
_SLACK_HORIZON_S = 0.05  # look-ahead of the slack guard
_ZERO9 = np.zeros(9)
_ZERO9.setflags(write=False)
_KAPPA_FLOOR = 1e-7  # 1/mm; Jacobian evaluation point, so phi_dot = u_dot.e_t / kappa is finite
_FB_RATE_FACTOR = 4.0  # the kappa/phi loop may exceed the operator rate limits by this factor

SECTION_NAMES, _TWO_PI = ("proximal", "middle", "distal"), 2 * math.pi
_PHI_RATE_CEILING = 4 * math.pi  # rad/s: plane turn rate allowed for a straight section


def wrap_angle(x: np.ndarray | float) -> np.ndarray | float:
    """Angle wrapped to (-pi, pi]."""
    return np.pi - np.mod(np.pi - x, 2 * np.pi)


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """Everything one tick decided, for the station, the snapshot and the recorder."""

    tendon_velocity_mm_s: np.ndarray  # (9,) motor velocity to send, positive pays out
    configuration: np.ndarray  # (3, 3) measured (phi of a near-straight section = commanded)
    commanded: np.ndarray  # (3, 3) C_cmd after this tick
    cdot: np.ndarray  # (3, 3) rate of C_cmd this tick (after limits and saturation)
    lengths_mm: np.ndarray  # (9,) estimated geometric tendon lengths inside the manipulator
    compensation_mm_s: np.ndarray  # (9,) tension-compensation part of the velocity
    saturation: float  # factor the velocity vector was scaled by (1 = not saturated)
    slack: np.ndarray  # (9,) bool, tension below the slack threshold
    limit_fault: str | None  # measured state beyond a limit by more than the margin


class Controller:
    """Decoupled configuration-space velocity controller of the three sections."""

    def __init__(self, config: Config, model: ManipulatorModel | None = None) -> None:
        if model is None:
            from ppcm_gui.control.kinematics import ManipulatorModel

            model = ManipulatorModel(config)
        self.model = model
        self._n_h = (
            np.array([s.n_segments for s in config.sections]) * config.geometry.disk_height_mm
        )
        self._offset: np.ndarray | None = None
        self._cmd = np.zeros((3, 3))
        self._cmd[:, 2] = model.s_min
        self._meas = self._cmd.copy()
        self._velocity = np.zeros((3, 3))
        self._goal: np.ndarray | None = None
        self._compensation = True
        self._failed_forward = 0
        lims = (model.s_min, model.s_max, model.kappa_max, model.bend_max, self._n_h)
        self._limits = tuple(a.tolist() for a in lims)  # plain floats for the 3-row pieces
        self._apply_config(config)
        self.reset_pid()

    # ------------------------------------------------------------------ configuration
    @property
    def config(self) -> Config:
        return self._config

    def _apply_config(self, config: Config) -> None:
        self._config = config
        c = config.control
        self._ea = config.tendon.axial_stiffness_n
        self._drive = config.tendon.drive_path_length_mm
        self._vmax = config.drive.tendon_speed_max_mm_s
        self._rate_max = np.array(
            [c.kappa_rate_max_per_mm_s, math.radians(c.phi_rate_max_deg_s), c.s_rate_max_mm_s]
        )
        self._group_mode = c.compensation_mode == "group"
        self._compliance = ComplianceFeedforward(config, self._n_h)

    def update_params(self, changes: Mapping[str, Any]) -> Config:
        """Validate and apply ``[control]`` changes between ticks; raises ConfigError, keeps old."""
        new = with_control_changes(self._config, changes)
        self._apply_config(new)
        if "compensation_mode" in changes:
            self.reset_pid()
        return new

    @property
    def compensation(self) -> bool:
        return self._compensation

    def set_compensation(self, enabled: bool) -> None:
        if enabled != self._compensation:
            self.reset_pid()
        self._compensation = bool(enabled)

    def reset_pid(self) -> None:
        self._integral = np.zeros(9)
        self._deriv = np.zeros(9)
        self._prev_err: np.ndarray | None = None
        self._t_prev: np.ndarray | None = None
        self._t_rate = np.zeros(9)
        self._pending_err = np.zeros(9)  # this tick's error, integrated after saturation is known
        self._pending_dt = 0.0

    # ------------------------------------------------------------------ calibration
    @property
    def calibrated(self) -> bool:
        return self._offset is not None

    def calibrate(
        self,
        positions_mm: np.ndarray,
        tensions_n: np.ndarray | None = None,
        section_lengths_mm: np.ndarray | None = None,
    ) -> None:
        """Zero the odometry: the robot is straight at ``section_lengths_mm`` (default s_min).

        ``tensions_n`` are the tensions at that moment (default F_ref, for a station that starts
        calibrated); the free-length offset makes ``(p + offset)(1 + T/EA) - drive`` equal the
        model's straight tendon lengths.
        """
        s = self.model.s_min if section_lengths_mm is None else np.asarray(section_lengths_mm)
        c0 = np.zeros((3, 3))
        c0[:, 2] = s
        t = (
            np.full(9, self._config.control.tension_ref_n)
            if tensions_n is None
            else np.clip(np.asarray(tensions_n, dtype=float), 0.0, None)
        )
        lengths = self.model.tendon_lengths(c0)
        self._offset = (lengths + self._drive) / (1 + t / self._ea) - np.asarray(positions_mm)
        self._cmd = c0.copy()
        self._meas = c0.copy()
        self._goal = None
        self._velocity[:] = 0.0
        self.reset_pid()

    # ------------------------------------------------------------------ operator input
    def set_velocity(self, cdot: np.ndarray) -> list[str]:
        """Operator configuration velocity (3, 3); clamped to the rate limits (returns why)."""
        cdot = np.asarray(cdot, dtype=float)
        if cdot.shape != (3, 3) or not np.all(np.isfinite(cdot)):
            raise ValueError(f"configuration velocity must be a finite 3x3 array, got {cdot!r}")
        limit = np.tile(self._rate_max, (3, 1))
        # The bending plane of a (nearly) straight section turns for free: what moves the tendons
        # is the curvature-vector rate kappa * phi_dot, so allow phi_dot up to kappa_rate / kappa
        # (bounded) as well as the plain phi rate. Bending from straight then goes into the
        # asked plane at once instead of first spinning an invisible plane at 45 deg/s.
        lateral = self._rate_max[0] / np.maximum(self._cmd[:, 0], 1e-12)
        limit[:, 1] = np.clip(lateral, self._rate_max[1], _PHI_RATE_CEILING)
        clamped = np.clip(cdot, -limit, limit)
        msgs = []
        if not np.array_equal(clamped, cdot):
            msgs.append(
                "velocity clamped to the rate limits "
                f"(kappa {self._rate_max[0]:g} 1/(mm s), phi {self._rate_max[1]:.3g} rad/s, "
                f"s {self._rate_max[2]:g} mm/s)"
            )
        self._velocity = clamped
        self._goal = None
        return msgs

    def stop(self) -> None:
        """Zero the operator velocity and any goal (normal stop)."""
        self._velocity = np.zeros((3, 3))
        self._goal = None

    def set_goal(self, configuration: np.ndarray) -> None:
        """Drive kappa/phi toward ``configuration`` within the rate limits (s stays: push-pull)."""
        goal = np.asarray(configuration, dtype=float)
        if goal.shape != (3, 3) or not np.all(np.isfinite(goal)):
            raise ValueError(f"goal configuration must be a finite 3x3 array, got {goal!r}")
        self._velocity = np.zeros((3, 3))
        self._goal = goal.copy()

    def straighten(self) -> None:
        goal = self._cmd.copy()
        goal[:, 0] = 0.0
        self.set_goal(goal)

    @property
    def goal_active(self) -> bool:
        return self._goal is not None

    def hold(self) -> None:
        """After a stop: command what is measured so resuming does not jump; reset the PID."""
        self.stop()
        self._cmd = self._meas.copy()
        self.reset_pid()

    @property
    def commanded(self) -> np.ndarray:
        return self._cmd.copy()

    @property
    def measured(self) -> np.ndarray:
        return self._meas.copy()

    # ------------------------------------------------------------------ the tick
    def estimate_lengths(self, positions_mm: np.ndarray, tensions_n: np.ndarray) -> np.ndarray:
        """Geometric tendon lengths inside the manipulator from odometry, stretch removed."""
        if self._offset is None:
            raise RuntimeError("controller not calibrated: no odometry offset")
        stretch: np.ndarray = 1.0 + np.maximum(tensions_n, 0.0) / self._ea
        lengths: np.ndarray = (positions_mm + self._offset) * stretch - self._drive
        return lengths

    def measure(self, positions_mm: np.ndarray, tensions_n: np.ndarray) -> np.ndarray:
        """Update the measured configuration (decoupled forward map; the last good one while
        an estimate is infeasible, for at most a few ticks); returns the estimated lengths."""
        lengths = self.estimate_lengths(positions_mm, tensions_n)
        try:
            meas = self.model.configuration(lengths, phi_hint=self._cmd[:, 1])
            self._failed_forward = 0
        except ValueError as exc:
            self._failed_forward += 1
            if self._failed_forward > _FAILED_FORWARD_LIMIT:
                raise ValueError(
                    f"tendon lengths infeasible for {self._failed_forward} ticks: {exc}"
                ) from exc
            meas = self._meas
        self._meas = meas
        return lengths

    def step(
        self,
        dt: float,
        positions_mm: np.ndarray,
        tensions_n: np.ndarray,
        *,
        moving_section: int | None = None,
        s_dot_mm_s: float = 0.0,
    ) -> ControlOutput:
        """One control tick; ``moving_section``/``s_dot`` from the backbone actuator (push-pull)."""
        cc = self._config.control
        positions = np.asarray(positions_mm, dtype=float)
        tensions = np.asarray(tensions_n, dtype=float)
        lengths = self.measure(positions, tensions)
        raw = self._meas
        straight_k = cc.straight_kappa_per_mm

        # Commanded configuration: integrate, clamp, and read the feed-forward back from the
        # clamped step so a component at its bound stops while the others keep moving.
        old = self._cmd
        cdot_op = self._goal_velocity(dt) if self._goal is not None else self._velocity.copy()
        cdot_op[:, 2] = 0.0
        if moving_section is not None:
            cdot_op[moving_section, 2] = s_dot_mm_s
        new = self._clamp(old + cdot_op * dt)
        cdot, meas = self._curvature_rates(dt, old, new, raw, straight_k)
        jac = self.model.jacobian(meas)
        stretch = 1.0 + np.maximum(tensions, 0.0) / self._ea
        free = positions + self._offset
        v_ik = (
            (jac @ cdot.ravel()) / stretch
            + self._stretch_rate(dt, positions, tensions, stretch)
            + self._compliance.velocity(dt, old, new, jac, meas, free, stretch)
        )
        meas[:, 0] = raw[:, 0]  # evaluation point had kappa >= a tiny floor; report the estimate

        slack = tensions < cc.slack_threshold_n
        v_c = self._compensate(dt, tensions) if self._compensation else np.zeros(9)
        v = v_ik + v_c
        # Never pay out so fast that the tension would fall below the slack threshold within
        # the guard horizon (pushing a tendon does nothing and loses the length estimate):
        # paying out v for H lowers the tension by at most EA v H / free length (the path can
        # only help). Below the threshold no pay-out at all; winding in is always allowed.
        allowed = (
            np.maximum(tensions - cc.slack_threshold_n, 0.0) * free / (self._ea * _SLACK_HORIZON_S)
        )
        v = np.minimum(v, allowed)
        peak = float(np.abs(v).max())
        scale = 1.0 if peak <= self._vmax else self._vmax / peak
        step = new - old
        step[:, 1] = wrap_angle(step[:, 1])
        if scale < 1.0:
            # kappa/phi advance by the same fraction as the tendons; s is the tube travel that
            # already happened (measured ballscrew), so it is never scaled away
            v = v * scale
            step[:, :2] *= scale
            new = self._clamp(old + step)
        if self._compensation:
            self._anti_windup(scale < 1.0, v_c)
        self._cmd = new
        return ControlOutput(
            tendon_velocity_mm_s=v,
            configuration=meas,
            commanded=new.copy(),
            cdot=step / dt,
            lengths_mm=lengths,
            compensation_mm_s=v_c * scale,
            saturation=scale,
            slack=slack,
            limit_fault=self._limit_fault(meas),
        )

    # ------------------------------------------------------------------ pieces
    def _curvature_rates(
        self, dt: float, old: np.ndarray, new: np.ndarray, raw: np.ndarray, straight_k: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Configuration rates (at the evaluation point) and that point, from curvature vectors.

        The feed-forward (the commanded step) and the kappa/phi loop are formed on the
        singularity-free curvature vector u = kappa (cos phi, sin phi): L(u) is smooth at the
        straight pose, so bending from straight goes into the commanded plane and the loop never
        pushes the wrong way when the measured plane is noise. They are then expressed as
        (kappa_dot, phi_dot) at the point the Jacobian is evaluated: the measured configuration,
        with the commanded phi where the section is too straight to define one.
        """
        kc = self._config.control.config_loop_gain_per_s
        cap = _FB_RATE_FACTOR * self._rate_max[0]
        cdot = [[0.0] * 3 for _ in range(3)]
        point = raw.tolist()
        old_rows, new_rows = old.tolist(), new.tolist()
        for k in range(3):  # scalar math: 3 sections, cheaper than small numpy ops
            ko, po, so = old_rows[k]
            kn, pn, sn = new_rows[k]
            km, pm = point[k][0], point[k][1]
            cn, sn_ = math.cos(pn), math.sin(pn)
            ux_new, uy_new = kn * cn, kn * sn_
            udx = (ux_new - ko * math.cos(po)) / dt
            udy = (uy_new - ko * math.sin(po)) / dt
            if kc > 0.0:
                fx = kc * (ux_new - km * math.cos(pm))
                fy = kc * (uy_new - km * math.sin(pm))
                norm = math.hypot(fx, fy)
                if norm > cap:
                    fx, fy = fx * cap / norm, fy * cap / norm
                udx += fx
                udy += fy
            phi = pn if km < straight_k else pm  # the operator's plane where none is measured
            kappa = max(km, _KAPPA_FLOOR)
            point[k][0], point[k][1] = kappa, phi
            cp, sp = math.cos(phi), math.sin(phi)
            row = cdot[k]
            row[0] = udx * cp + udy * sp
            row[1] = (udy * cp - udx * sp) / kappa
            row[2] = (sn - so) / dt
        return np.array(cdot), np.array(point)

    def _goal_velocity(self, dt: float) -> np.ndarray:
        assert self._goal is not None
        diff = self._goal - self._cmd
        diff[:, 1] = wrap_angle(diff[:, 1])
        diff[:, 2] = 0.0
        rate = self._rate_max
        cdot = np.clip(diff / dt, -rate, rate)
        if np.all(np.abs(diff[:, :2]) < rate[:2] * dt):
            self._goal = None
        return cdot

    def _clamp(self, c: np.ndarray) -> np.ndarray:
        """Clamp to [0, kappa_max], bend angle <= capability, s in [s_min, s_max]; phi wrapped."""
        rows = c.tolist()  # plain floats: 3 rows, cheaper than small numpy ops
        s_min, s_max, k_max, b_max, n_h = self._limits
        for k, row in enumerate(rows):
            kappa, phi, s = row[0], row[1], min(max(row[2], s_min[k]), s_max[k])
            kmax = limits.curvature_limit_scalar(s, k_max[k], b_max[k], n_h[k])
            row[0] = min(max(kappa, 0.0), kmax)
            row[1] = math.pi - (math.pi - phi) % _TWO_PI  # wrap_angle
            row[2] = s
        return np.array(rows)

    def _stretch_rate(
        self, dt: float, positions: np.ndarray, tensions: np.ndarray, stretch: np.ndarray
    ) -> np.ndarray:
        """Motor velocity that absorbs the tendon's changing stretch: -free Tdot / (EA (1+T/EA)).

        From p + offset = (L + drive) / (1 + T/EA): a bend raises the pulled tendon's tension,
        and its stretch (here ~8x the geometric length change) must be wound in too, else the
        section lags its command. Tdot is the measured, low-pass filtered tension rate.
        """
        cc = self._config.control
        gain = cc.stretch_rate_gain
        if gain == 0.0:
            self._t_prev = None  # off: no filter state to carry
            return _ZERO9
        if self._t_prev is None:
            self._t_prev = tensions.copy()
        wc = 2 * math.pi * cc.derivative_filter_hz
        alpha = dt * wc / (1 + dt * wc)
        self._t_rate += alpha * ((tensions - self._t_prev) / dt - self._t_rate)
        self._t_prev = tensions.copy()
        free: np.ndarray = positions + self._offset
        return -gain * free * self._t_rate / (self._ea * stretch)

    def _compensate(self, dt: float, tensions: np.ndarray) -> np.ndarray:
        """PID on tension error -> tendon velocity (positive pays out: tension too high)."""
        cc = self._config.control
        if self._group_mode:
            t = tensions.tolist()
            lows = (min(t[0:3]), min(t[3:6]), min(t[6:9]))  # the groups of _GROUPS
            err = np.array([lows[j // 3] for j in range(9)]) - cc.tension_ref_n
        else:
            err = tensions - cc.tension_ref_n
        if self._prev_err is None:
            self._prev_err = err
        wc = 2 * math.pi * cc.derivative_filter_hz
        alpha = dt * wc / (1 + dt * wc)
        self._deriv += alpha * ((err - self._prev_err) / dt - self._deriv)
        self._prev_err = err
        self._pending_err = err
        self._pending_dt = dt
        return (
            cc.kp_mm_s_per_n * err
            + cc.ki_mm_s_per_n_s * self._integral
            + cc.kd_mm_per_n * self._deriv
        )

    def _anti_windup(self, saturated: bool, v_c: np.ndarray) -> None:
        """Conditional integration (not while saturated in the error's direction) + clamp."""
        cc = self._config.control
        err = self._pending_err
        grow = np.sign(err) == np.sign(v_c)
        integrate = ~(saturated & grow)
        self._integral = np.where(
            integrate, self._integral + err * self._pending_dt, self._integral
        )
        if cc.ki_mm_s_per_n_s > 0:
            lim = cc.integral_limit_mm_s / cc.ki_mm_s_per_n_s
            np.minimum(
                np.maximum(self._integral, -lim, out=self._integral), lim, out=self._integral
            )

    def _limit_fault(self, meas: np.ndarray) -> str | None:
        margin = 1.0 + self._config.control.limit_fault_margin
        s_min, s_max, k_max, b_max, n_h = self._limits  # plain floats: cheaper per tick
        for k, (kappa, _, s) in enumerate(meas.tolist()):
            name, bend = SECTION_NAMES[k], limits.bend_angle(kappa, s, n_h[k])
            span = (s_max[k] - s_min[k]) * (margin - 1)
            if kappa > k_max[k] * margin:
                return (
                    f"{name} curvature {kappa:.4g} 1/mm beyond kappa_max "
                    f"{k_max[k]:.4g} 1/mm (+{margin - 1:.0%})"
                )
            if bend > b_max[k] * margin:
                return (
                    f"{name} bend {math.degrees(bend):.1f} deg beyond capability "
                    f"{math.degrees(b_max[k]):.1f} deg (+{margin - 1:.0%})"
                )
            if not s_min[k] - span <= s <= s_max[k] + span:
                return f"{name} length {s:.1f} mm outside [{s_min[k]:g}, {s_max[k]:g}] mm"
        return None
