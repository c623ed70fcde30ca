"""Test doubles for the control layer: a kinematic DriveStation and a lock-step plant adapter.

``FakeStation`` is a purely kinematic station: tendon lengths inside the manipulator follow the
motor odometry through the same elastic relation the controller inverts, tensions are whatever the
test sets (F_ref by default), so controller and worker tests run fast and deterministically.
``PlantStation`` wraps the simulator's ``Plant`` as a DriveStation that advances only when the test
calls ``advance(dt)``: controller + physics in lock-step, faster than real time.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.core.config import Config, load_config
from ppcm_gui.core.station import (
    GRIPPERS,
    GripperState,
    LinkHealth,
    StationFault,
    StationFeedback,
    StationState,
)


def default_config(**control: object) -> Config:
    return load_config(use_user_file=False, overrides={"control": control} if control else None)


def kinematic_config(**control: object) -> Config:
    """``default_config`` for the kinematic ``FakeStation``: its tensions do not follow a bend
    (no statics), so the compliance feed-forward, which winds in the stretch a real robot's
    tendons take, would only be a disturbance there; off unless a test sets it."""
    control.setdefault("compliance_feedforward_gain", 0.0)
    return default_config(**control)


def model_for(config: Config) -> ManipulatorModel:
    return ManipulatorModel(config)


def straight(config: Config, lengths: np.ndarray | None = None) -> np.ndarray:
    c = np.zeros((3, 3))
    c[:, 2] = [s.s_min_mm for s in config.sections] if lengths is None else lengths
    return c


class FakeStation:
    """Kinematic DriveStation: geometry from odometry, tensions set by the test.

    Positions integrate the commanded velocity on every ``latest()`` (wall clock, thread-safe)
    or on ``advance(dt)`` when ``auto=False``.
    """

    def __init__(self, config: Config, *, auto: bool = True, clock=time.perf_counter) -> None:
        self.config = config
        self.model = model_for(config)
        self._clock = clock
        self._auto = auto
        self._lock = threading.Lock()
        ea = config.tendon.axial_stiffness_n
        f_ref = config.control.tension_ref_n
        drive = config.tendon.drive_path_length_mm
        self.free0 = (self.model.tendon_lengths(straight(config)) + drive) / (1 + f_ref / ea)
        self.positions = np.zeros(9)
        self.tensions = np.full(9, f_ref)
        self.velocity = np.zeros(9)
        self.grippers_cmd = (True, True, True, True)
        self.ballscrew = 50.0
        self.ballscrew_velocity = 0.0
        self.pressure = 0.6
        self.state = StationState.READY
        self.faults = StationFault.NONE
        self.connected = True
        self.heartbeats = 0
        self.estops = 0
        self.clears = 0
        self.sent: list[np.ndarray] = []
        self.sample = 0
        self.closed = False
        self.gripper_override: tuple[GripperState, ...] | None = None  # e.g. a stuck jaw
        self.latency_s = 0.0  # latest() takes this long (a slow driver)
        self.feedback_age_s = 0.0  # the newest sample arrived this long ago (a late link)
        self.sample_frozen = False  # no new sample: latest() repeats the last one
        self.tension_per_mm = 0.0  # > 0: tension = F_ref - k * position (winding in tightens)
        self._t_last = clock()

    # ----- DriveStation
    def send_tendon_velocities(self, velocity_mm_s: np.ndarray) -> None:
        with self._lock:
            self.velocity = np.array(velocity_mm_s, dtype=float)
            if len(self.sent) < 100000:
                self.sent.append(self.velocity.copy())

    def command_drive(self, closed: tuple[bool, bool, bool, bool], ballscrew: float) -> None:
        self.grippers_cmd = tuple(closed)
        self.ballscrew_velocity = float(ballscrew)

    def send_heartbeat(self) -> None:
        self.heartbeats += 1

    def emergency_stop(self) -> None:
        self.estops += 1
        self.state = StationState.SAFE_HOLD
        self.faults |= StationFault.EMERGENCY_STOP
        self.velocity = np.zeros(9)

    def clear_faults(self) -> None:
        self.clears += 1
        self.faults = StationFault.NONE
        self.state = StationState.READY

    def latest(self) -> StationFeedback | None:
        with self._lock:
            if self._auto:
                now = self._clock()
                self._integrate(now - self._t_last)
                self._t_last = now
            if not self.sample_frozen:
                self.sample += 1
            states = self.gripper_override or tuple(
                GripperState.CLOSED if c else GripperState.OPEN for c in self.grippers_cmd
            )
            if self.latency_s:
                time.sleep(self.latency_s)
            return StationFeedback(
                t=self._clock() - self.feedback_age_s,
                sample=self.sample,
                tendon_position_mm=self.positions.copy(),
                tendon_tension_n=self.tensions.copy(),
                grippers=states,
                ballscrew_position_mm=self.ballscrew,
                pressure_mpa=self.pressure,
                state=self.state,
                faults=self.faults,
            )

    def health(self) -> LinkHealth:
        return LinkHealth(
            connected=self.connected,
            heartbeat_age_s=0.0 if self.connected else math.inf,
            rx_frames=self.sample,
            tx_frames=self.heartbeats,
            description="fake",
        )

    def close(self) -> None:
        self.closed = True

    # ----- test helpers
    def advance(self, dt: float) -> None:
        with self._lock:
            self._integrate(dt)

    def _integrate(self, dt: float) -> None:
        if self.state == StationState.READY:
            self.positions = self.positions + self.velocity * dt
            self.ballscrew += self.ballscrew_velocity * dt
        if self.tension_per_mm:
            f_ref = self.config.control.tension_ref_n
            self.tensions = np.maximum(0.0, f_ref - self.tension_per_mm * self.positions)

    def geometric_lengths(self) -> np.ndarray:
        ea = self.config.tendon.axial_stiffness_n
        drive = self.config.tendon.drive_path_length_mm
        return (self.positions + self.free0) * (1 + self.tensions / ea) - drive

    def true_configuration(self) -> np.ndarray:
        return self.model.configuration(self.geometric_lengths())

    def set_configuration(self, c: np.ndarray) -> None:
        """Put the fake robot at ``c`` by setting the odometry that produces it."""
        ea = self.config.tendon.axial_stiffness_n
        drive = self.config.tendon.drive_path_length_mm
        length = self.model.tendon_lengths(np.asarray(c, dtype=float))
        with self._lock:
            self.positions = (length + drive) / (1 + self.tensions / ea) - self.free0


class PlantStation:
    """The simulator's Plant as a DriveStation that moves only on ``advance(dt)`` (lock-step)."""

    def __init__(self, plant, clock) -> None:
        self.plant = plant
        self._clock = clock
        self.velocity = np.zeros(9)
        self.grippers_cmd = (True, True, True, True)
        self.ballscrew_velocity = 0.0
        self.state = StationState.READY
        self.extra_faults = StationFault.NONE
        self.sample = 0
        self.estops = 0

    def send_tendon_velocities(self, velocity_mm_s: np.ndarray) -> None:
        self.velocity = np.array(velocity_mm_s, dtype=float)

    def command_drive(self, closed: tuple[bool, bool, bool, bool], ballscrew: float) -> None:
        self.grippers_cmd = tuple(bool(c) for c in closed)
        self.ballscrew_velocity = float(ballscrew)

    def send_heartbeat(self) -> None:
        pass

    def emergency_stop(self) -> None:
        self.estops += 1
        self.state = StationState.SAFE_HOLD
        self.extra_faults |= StationFault.EMERGENCY_STOP
        self.plant.hold()

    def clear_faults(self) -> None:
        self.state = StationState.READY
        self.extra_faults = StationFault.NONE
        self.plant.release_hold()

    def latest(self) -> StationFeedback:
        self.sample += 1
        return StationFeedback(
            t=self._clock(),
            sample=self.sample,
            tendon_position_mm=np.array(self.plant.read_tendon_positions(), dtype=float),
            tendon_tension_n=np.array(self.plant.read_tensions(), dtype=float),
            grippers=tuple(self.plant.read_grippers()),
            ballscrew_position_mm=float(self.plant.read_ballscrew_position()),
            pressure_mpa=float(self.plant.read_pressure()),
            state=self.state,
            faults=self.plant.faults() | self.extra_faults,
        )

    def health(self) -> LinkHealth:
        return LinkHealth(True, 0.0, self.sample, self.sample, description="lock-step plant")

    def close(self) -> None:
        pass

    def advance(self, dt: float) -> None:
        held = self.state != StationState.READY
        velocity = np.zeros(9) if held else self.velocity
        ballscrew = 0.0 if held else self.ballscrew_velocity
        grippers = (True, True, True, True) if held else self.grippers_cmd
        self.plant.step(dt, velocity, ballscrew, grippers)


__all__ = ["GRIPPERS", "FakeStation", "PlantStation", "default_config", "straight"]


def kill_when_ready(code: str, *args: str) -> None:
    """Run ``code`` in a fresh interpreter and SIGKILL it once it prints "ready".

    For crash-safety tests: the child stops mid-write (e.g. inside fsync) and is killed there,
    as a crash or power loss would, so the test can check what is left on disk.
    """
    import os
    import signal
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    with subprocess.Popen(
        [sys.executable, "-c", code, *args],
        stdout=subprocess.PIPE,
        env=dict(os.environ, PYTHONPATH=str(root)),
        text=True,
    ) as proc:
        assert proc.stdout.readline().strip() == "ready"
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        proc.stdout.close()
