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

import math
from typing import Any

import numpy as np

from ppcm_gui.core.config import Config, ConfigError
from ppcm_gui.core.station import GripperState, StationFault
from ppcm_gui.devices.sim.contact import ExternalLoads, SimContact
from ppcm_gui.devices.sim.elastic import ElasticModel
from ppcm_gui.devices.sim.geometry import N_SECTIONS, N_TENDONS, PlantGeometry
from ppcm_gui.devices.sim.plant_faults import STUCK_SAMPLES, FaultInjection, PlantFault, _finite
from ppcm_gui.devices.sim.pneumatics import (
    VALID_COMBINATIONS,
    Grippers,
    four,
    is_valid_combination,
)
from ppcm_gui.engine.clearance import Nearest

__all__ = [
    "STUCK_SAMPLES",
    "VALID_COMBINATIONS",
    "ElasticModel",
    "Plant",
    "PlantFault",
    "is_valid_combination",
]

MAX_SUBSTEP_S = 0.002  # longer steps are split so slip and motor integration stay accurate
MAX_STEP_S = 1.0
# [assumption] axial push of the ballscrew's stepper before it stalls; with the contact
# stiffness (200 N/mm) a head-on push stops ~0.1 mm into the metal and latches MOTOR_STALL.
BALLSCREW_PUSH_LIMIT_N = 20.0
_MOVE_EPS_MM_S = 1e-6  # a velocity command above this counts as "commanded to move"
# station fault bits as plain ints inside the step (IntFlag arithmetic is slow)
_INVALID = int(StationFault.INVALID_GRIPPER_COMBINATION)
_PRESSURE_LOW = int(StationFault.PRESSURE_LOW)
_MOTOR_STALL = int(StationFault.MOTOR_STALL)
_BALLSCREW_LIMIT = int(StationFault.BALLSCREW_LIMIT)


class Plant(FaultInjection):
    """The emulated robot and drive station, advanced by the station node at its tick rate."""

    def __init__(
        self, config: Config, *, seed: int = 0, calibrated: bool = True, scene: Any = None
    ) -> None:
        """``scene``: a ``sim.scene.Scene`` to touch (contact penalty, tube radius from the
        guide-disk diameter) and whose gravity (``[sim]`` table, along the engine's down) to
        feel; None: ``config.sim.scene`` ("none": free space, gravity from
        ``config.sim.gravity_m_s2`` along the port -y)."""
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
        if scene is None and config.sim.scene != "none":  # the configured scene ([sim] scene)
            from ppcm_gui.devices.sim.scene import Scene

            scene = Scene.load(config.sim.scene)
        self.scene = scene
        if scene is not None:
            self.model.external = ExternalLoads(
                self.geom,
                self.model.disk_mass_kg,
                -scene.gravity_m_s2 * scene.up,
                scene,
                radius_mm=0.5 * config.geometry.disk_outer_diameter_mm,
                stiffness_n_per_mm=scene.contact_stiffness_n_per_mm,
            )
        self._rng = np.random.default_rng(seed)
        drive, sim = config.drive, config.sim
        self._area_bounds = tuple(float(x) for x in drive.area_bounds_mm)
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
        self._grippers = Grippers(config)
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
        self._same_count = [0] * N_TENDONS
        self._faults = StationFault.NONE
        self._settled = False
        self._sync_model()
        self._u, _ = self.model.solve(self._u, 100)
        self._tensions = self.model.tensions(self._u)
        self._readings = self._sample_sensors()
        self._prev_readings = self._readings.tolist()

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
        if vel.shape != (N_TENDONS,) or not all(map(math.isfinite, vel.tolist())):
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
            grip = four(bool(x) for x in gripper_cmd)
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
        self._faults = StationFault(faults) if faults else StationFault.NONE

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
        lengths: np.ndarray = self._offset + self._motor_pos
        return lengths

    def sim_energy(self) -> float:
        """Elastic (+ gravity + contact) energy of the current state [N mm]."""
        energy: float = self.model.energy(self._u)
        return energy

    def sim_backbone_points(self) -> np.ndarray:
        """(N, 3) the true backbone samples (base frame) the contact model uses."""
        points: np.ndarray = self.model.external.points(self._u, self._s)
        return points

    def sim_contacts(self) -> list[SimContact]:
        """Every contact of the true shape with the scene: where, object, depth, force."""
        contacts: list[SimContact] = self.model.external.contacts(self._u, self._s)
        return contacts

    def sim_clearance(self) -> Nearest | None:
        """True minimum clearance of the tube to the scene, closest point and object."""
        nearest: Nearest | None = self.model.external.clearance(self._u, self._s)
        return nearest

    def sim_clearance_bound(self) -> float:
        """A cheap lower bound of :meth:`sim_clearance`'s gap (the contact broad phase's)."""
        bound: float = self.model.external.clearance_lower_bound(self._u, self._s)
        return bound

    # -- internals --------------------------------------------------------------------------
    def _pressure_ok(self) -> bool:
        return bool(self._pressure >= self.config.drive.min_hold_pressure_mpa)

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
        """Velocity with acceleration and speed limits; a stalled motor stays put (scalar
        math over the 9 motors: the same operations as the elementwise numpy form)."""
        drive = self.config.drive
        faults = 0
        vmax = drive.tendon_speed_max_mm_s
        amax = drive.tendon_accel_max_mm_s2 * h
        vel, pos, sign = [], [], []
        for cmd, v, x, stalled, sg in zip(
            self._tendon_cmd.tolist(),
            self._motor_vel.tolist(),
            self._motor_pos.tolist(),
            self._motor_stalled.tolist(),
            self._capstan_sign.tolist(),
            strict=True,
        ):
            target = min(max(cmd, -vmax), vmax)
            dv = min(max(target - v, -amax), amax)
            v = 0.0 if stalled else v + dv
            vel.append(v)
            pos.append(x + v * h)
            if stalled and abs(cmd) > _MOVE_EPS_MM_S:
                faults |= _MOTOR_STALL
            sign.append((-1.0 if v > 0.0 else 1.0) if v != 0.0 else sg)
        self._motor_vel = np.array(vel)
        self._motor_pos = np.array(pos)
        self._capstan_sign = np.array(sign)
        return faults

    def _advance_ballscrew(self, h: float, holding: tuple[bool, ...]) -> int:
        drive = self.config.drive
        faults = 0
        vmax = drive.ballscrew_speed_max_mm_s
        target = float(min(max(self._ballscrew_cmd, -vmax), vmax))
        if self._ballscrew_stalled:
            self._ballscrew_vel = 0.0
            if abs(self._ballscrew_cmd) > _MOVE_EPS_MM_S:
                faults |= _MOTOR_STALL
            return faults
        amax = drive.ballscrew_accel_max_mm_s2 * h
        dv = float(min(max(target - self._ballscrew_vel, -amax), amax))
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
                sj = float(self._s[j])
                lo_s = float(self.geom.s_min_mm[j]) - sj
                hi_s = float(self.geom.s_max_mm[j]) - sj
                ds = float(min(max(new - self._ballscrew, lo_s), hi_s))
                if ds > 0.0 and self._pushing_metal(j):  # the stepper stalls against metal
                    ds = 0.0
                    faults |= _MOTOR_STALL
                new = self._ballscrew + ds
                self._s[j] += ds
        if new != self._ballscrew + dx:  # stopped by an end of travel or a mechanical stop
            self._ballscrew_vel = 0.0
            if abs(target) > _MOVE_EPS_MM_S:
                faults |= _BALLSCREW_LIMIT
        self._ballscrew = new
        return faults

    def _pushing_metal(self, j: int) -> bool:
        """The metal pushes back on section j's extension harder than the drive can push."""
        ext = self.model.external
        if ext.scene is None:
            return False
        return bool(ext.contact_axial_forces(self._u, self._s)[j] > BALLSCREW_PUSH_LIMIT_N)

    def _slip(self, h: float, holding: tuple[bool, ...]) -> None:
        """Tubes no gripper holds or drives slide relative to their outer tube (or the port).

        A free tube carries the free tubes inside it along (Table I "Movable"); it moves when
        the axial load of the tendons exceeds the static friction, at a viscous rate beyond it.
        """
        sim = self.config.sim
        driven = self.d_area() - 1 if holding[3] else -1  # the tube gripper d drives
        constrained = [holding[j] or j == driven for j in range(3)]
        if all(constrained):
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
