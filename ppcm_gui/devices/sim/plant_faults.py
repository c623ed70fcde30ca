"""Injected plant faults and the load-cell model they act on (stuck, dropped, noisy sensors).

``FaultInjection`` is a mixin of :class:`~ppcm_gui.devices.sim.plant.Plant`: it owns fault
injection and the sensor sampling, and works on the plant's fault and sensor arrays.
"""

from __future__ import annotations

import enum
import math
from typing import Any

import numpy as np

from ppcm_gui.core.station import StationFault
from ppcm_gui.devices.sim.geometry import N_TENDONS

STUCK_SAMPLES = 20  # identical noisy readings in a row (40 ms) that reveal a frozen load cell
_TENSION_SENSOR = int(StationFault.TENSION_SENSOR)


class PlantFault(enum.Enum):
    """Faults the simulator can inject (tests, the GUI's simulator menu)."""

    TENDON_BREAK = "tendon break"  # per tendon: carries no tension any more
    SENSOR_STUCK = "sensor stuck"  # per tendon: load cell reading frozen
    SENSOR_DROPPED = "sensor dropped"  # per tendon: load cell reads 0
    PRESSURE_LOSS = "pressure loss"  # supply pressure decays to 0
    MOTOR_STALL = "motor stall"  # per tendon motor, or tendon=None for the ballscrew motor


_PER_TENDON = {PlantFault.TENDON_BREAK, PlantFault.SENSOR_STUCK, PlantFault.SENSOR_DROPPED}


class FaultInjection:
    """Fault injection and sensor sampling of the plant (see the module docstring)."""

    _broken: np.ndarray
    _stuck: np.ndarray
    _stuck_value: np.ndarray
    _dropped: np.ndarray
    _motor_stalled: np.ndarray
    _same_count: list[int]
    _readings: np.ndarray
    _prev_readings: list[float]
    _tensions: np.ndarray
    _sensor_offset: np.ndarray
    _capstan_sign: np.ndarray
    _pressure_loss: bool
    _ballscrew_stalled: bool
    _rng: np.random.Generator
    config: Any
    model: Any
    _u: np.ndarray

    def _sync_model(self) -> None:  # provided by the plant
        raise NotImplementedError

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

    def _sample_sensors(self) -> np.ndarray:
        """True tension at the load cell (capstan friction) + offset + noise, then the
        injected stuck and dropped cells (scalar over the 9 cells, numpy's operations)."""
        sim = self.config.sim
        at_sensor = self._tensions
        if sim.capstan_mu > 0.0:
            wrap = math.radians(sim.capstan_wrap_angle_deg)
            at_sensor = at_sensor * np.exp(sim.capstan_mu * wrap * self._capstan_sign)
        with_offset = [
            t + o for t, o in zip(at_sensor.tolist(), self._sensor_offset.tolist(), strict=True)
        ]
        if sim.tension_noise_std_n > 0.0:
            noise = self._rng.normal(0.0, sim.tension_noise_std_n, N_TENDONS).tolist()
            reading = [x + n for x, n in zip(with_offset, noise, strict=True)]
        else:
            reading = [x + 0.0 for x in with_offset]
        if self._stuck.any() or self._dropped.any():
            stuck_value = self._stuck_value.tolist()
            reading = [
                0.0 if dropped else (stuck_value[i] if stuck else x)
                for i, (x, stuck, dropped) in enumerate(
                    zip(reading, self._stuck.tolist(), self._dropped.tolist(), strict=True)
                )
            ]
        return np.array(reading)

    def _sensor_faults(self) -> int:
        readings = self._readings.tolist()
        self._same_count = [
            c + 1 if r == p else 0
            for r, p, c in zip(readings, self._prev_readings, self._same_count, strict=True)
        ]
        self._prev_readings = readings
        dropped = 0.0 in readings
        stuck = self.config.sim.tension_noise_std_n > 0.0 and max(self._same_count) >= STUCK_SAMPLES
        return _TENSION_SENSOR if (dropped or stuck) else 0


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
