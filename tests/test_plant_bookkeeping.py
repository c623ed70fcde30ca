"""The plant's scalar bookkeeping equals its previous elementwise numpy form, bit for bit.

Motors (speed and acceleration limits, stalls, capstan direction), load-cell sampling (offset,
noise, capstan friction, stuck and dropped cells), the stuck/dropped fault test and the
grippers' jaw travel were numpy expressions on 9- and 4-element arrays; they are now plain
float loops (faster for so few elements). The numpy expressions are written out here as the
reference (as they were at 050cfea) and compared on random states: the same float operations,
so the results must be identical, not merely close.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.core.config import load_config
from ppcm_gui.core.station import StationFault
from ppcm_gui.devices.sim.plant import _MOTOR_STALL, _MOVE_EPS_MM_S, Plant
from ppcm_gui.devices.sim.plant_faults import STUCK_SAMPLES
from ppcm_gui.devices.sim.pneumatics import Grippers

CFG = load_config(use_user_file=False)
CAPSTAN = load_config(use_user_file=False, overrides={"sim": {"capstan_mu": 0.1}})
NOISELESS = load_config(use_user_file=False, overrides={"sim": {"tension_noise_std_n": 0.0}})

nine = st.lists(st.floats(-50.0, 50.0), min_size=9, max_size=9).map(np.array)
flags = st.lists(st.booleans(), min_size=9, max_size=9).map(np.array)
signs = st.lists(st.sampled_from([-1.0, 0.0, 1.0]), min_size=9, max_size=9).map(np.array)


def _motors_reference(plant: Plant, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    drive = plant.config.drive
    target = np.clip(plant._tendon_cmd, -drive.tendon_speed_max_mm_s, drive.tendon_speed_max_mm_s)
    dv = np.clip(
        target - plant._motor_vel,
        -drive.tendon_accel_max_mm_s2 * h,
        drive.tendon_accel_max_mm_s2 * h,
    )
    vel = np.where(plant._motor_stalled, 0.0, plant._motor_vel + dv)
    pos = plant._motor_pos + vel * h
    faults = 0
    if np.any(plant._motor_stalled & (np.abs(plant._tendon_cmd) > _MOVE_EPS_MM_S)):
        faults |= _MOTOR_STALL
    sign = np.where(vel != 0.0, -np.sign(vel), plant._capstan_sign)
    return vel, pos, sign, faults


@settings(max_examples=80, deadline=None)
@given(nine, nine, nine, flags, signs, st.floats(1e-4, 2e-3), st.booleans())
def test_motors_equal_the_numpy_form(cmd, vel, pos, stalled, sign, h, zero_some):
    plant = Plant(CFG)
    if zero_some:
        cmd = np.where(np.arange(9) % 3 == 0, 0.0, cmd)
        vel = np.where(np.arange(9) % 2 == 0, 0.0, vel)
    plant._tendon_cmd, plant._motor_vel, plant._motor_pos = cmd.copy(), vel.copy(), pos.copy()
    plant._motor_stalled, plant._capstan_sign = stalled.copy(), sign.copy()
    ref_vel, ref_pos, ref_sign, ref_faults = _motors_reference(plant, h)
    faults = plant._advance_motors(h)
    assert faults == ref_faults
    np.testing.assert_array_equal(plant._motor_vel, ref_vel)
    np.testing.assert_array_equal(plant._motor_pos, ref_pos)
    np.testing.assert_array_equal(plant._capstan_sign, ref_sign)


def _sensors_reference(plant: Plant, noise: np.ndarray) -> np.ndarray:
    sim = plant.config.sim
    at_sensor = plant._tensions
    if sim.capstan_mu > 0.0:
        wrap = math.radians(sim.capstan_wrap_angle_deg)
        at_sensor = at_sensor * np.exp(sim.capstan_mu * wrap * plant._capstan_sign)
    reading = at_sensor + plant._sensor_offset + noise
    reading = np.where(plant._stuck, plant._stuck_value, reading)
    return np.where(plant._dropped, 0.0, reading)


@settings(max_examples=60, deadline=None)
@given(
    st.sampled_from(["default", "capstan", "noiseless"]),
    nine.map(np.abs),
    flags,
    flags,
    nine,
    signs,
    st.integers(0, 1000),
)
def test_load_cells_equal_the_numpy_form(which, tensions, stuck, dropped, value, sign, seed):
    cfg = {"default": CFG, "capstan": CAPSTAN, "noiseless": NOISELESS}[which]
    plant = Plant(cfg, seed=seed)
    plant._tensions = tensions
    plant._stuck, plant._dropped, plant._stuck_value = stuck, dropped, value
    plant._capstan_sign = sign
    std = cfg.sim.tension_noise_std_n
    state = plant._rng.bit_generator.state
    noise = plant._rng.normal(0.0, std, 9) if std > 0.0 else np.zeros(9)
    plant._rng.bit_generator.state = state  # the plant draws the same noise
    np.testing.assert_array_equal(plant._sample_sensors(), _sensors_reference(plant, noise))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.lists(st.sampled_from([0.0, 1.0, 2.5, 3.0]), min_size=9, max_size=9),
                min_size=1, max_size=40))  # fmt: skip
def test_stuck_and_dropped_detection_equals_the_numpy_form(sequence):
    plant = Plant(CFG)
    count = np.zeros(9, dtype=int)
    prev = plant._readings.copy()
    for readings in sequence:
        r = np.array(readings)
        plant._readings = r
        count = np.where(r == prev, count + 1, 0)
        prev = r.copy()
        dropped = np.any(r == 0.0)
        stuck = np.any(count >= STUCK_SAMPLES)
        expected = int(StationFault.TENSION_SENSOR) if (dropped or stuck) else 0
        assert plant._sensor_faults() == expected
        np.testing.assert_array_equal(plant._same_count, count)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4),
    st.tuples(st.booleans(), st.booleans(), st.booleans(), st.booleans()),
    st.floats(1e-4, 0.05),
    st.booleans(),
)
def test_grippers_equal_the_numpy_form(jaw, command, dt, pressure_ok):
    g = Grippers(CFG)
    g.jaw = list(jaw)
    g.command = command
    ref = np.array(jaw)
    if pressure_ok:
        for i, closed in enumerate(command):
            target = 1.0 if closed else 0.0
            duration = g.close_time if closed else g.open_time
            if duration <= 0.0:
                ref[i] = target
            else:
                delta = dt / duration + 1e-12
                ref[i] = min(target, ref[i] + delta) if closed else max(target, ref[i] - delta)
    g.advance(dt, pressure_ok)
    np.testing.assert_array_equal(np.array(g.jaw), ref)
    assert list(g.holding(pressure_ok)) == list((ref >= 1.0) & pressure_ok)
