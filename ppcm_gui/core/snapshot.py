"""Immutable snapshots the control worker publishes to the console (30-60 Hz).

A snapshot carries the newest state plus every control-rate sample since the previous snapshot
(``samples``), so plots scroll at the control rate although snapshots arrive at 50 Hz.
Arrays are read-only; the GUI never mutates them.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from ppcm_gui.core.station import GripperState, LinkHealth, StationFault
from ppcm_gui.core.table_i import TubeStatus

__all__ = ["TubeStatus"]  # re-exported: Table I lives in devices/table_i.py


class SafeStopCause(enum.Enum):
    EMERGENCY_STOP = "emergency stop"
    TENSION_CEILING = "tension above ceiling"
    TENDON_BREAK = "tendon break"
    LINK_LOST = "link lost"
    STATION_FAULT = "station fault"
    LIMIT_FAULT = "limit fault"
    EXCEPTION = "exception in control tick"
    DEADLINE = "missed deadlines"
    GRIPPER_FAULT = "gripper sequence fault"
    CALIBRATION = "calibration failed"
    BUS_INTEGRITY = "bus integrity"  # a second sender on the bus (forged or replayed frames)


@dataclass(frozen=True, slots=True)
class SafeStop:
    cause: SafeStopCause
    detail: str  # human-readable: which tendon, which value, which exception
    t: float  # worker time (perf_counter) when it latched


class CalibrationState(enum.Enum):
    UNCALIBRATED = "uncalibrated"
    RUNNING = "calibrating"
    CALIBRATED = "calibrated"
    FAILED = "failed"
    CANCELLED = "cancelled"


@dataclass(frozen=True, slots=True)
class CalibrationView:
    state: CalibrationState
    progress: float  # 0..1
    message: str
    timestamp: float | None  # time.time() of the stored result


@dataclass(frozen=True, slots=True)
class GripperView:
    states: tuple[GripperState, GripperState, GripperState, GripperState]  # a, b, c, d
    d_area: int  # 1, 2, 3 (area I..III), 0 between areas
    ballscrew_mm: float
    pressure_mpa: float
    tubes: tuple[TubeStatus, TubeStatus, TubeStatus]  # tube 1..3 per Table I
    sequence: str  # push-pull sequence step in progress, "" when idle


@dataclass(frozen=True, slots=True)
class LoopStats:
    rate_hz: float  # achieved over the last second
    jitter_p50_ms: float  # |period - nominal|
    jitter_p99_ms: float
    tick_compute_us: float  # median over the last second
    overruns: int  # ticks that started after their deadline, total
    note: str = ""  # real-time measures in force, a lowered rate and why (status bar, log)


@dataclass(frozen=True, slots=True)
class Samples:
    """Control-rate samples since the previous snapshot (k rows)."""

    t: np.ndarray  # (k,) worker time, s
    tension_n: np.ndarray  # (k, 9)
    kappa: np.ndarray  # (k, 3) measured curvature per section
    kappa_cmd: np.ndarray  # (k, 3) commanded curvature per section


@dataclass(frozen=True, slots=True)
class ClearanceView:
    """The clearance guard's view (control/clearance_guard.py): nearest metal to the measured
    shape, and what the guard does about it. Points in the base (port) frame, mm."""

    gap_mm: float  # minimum gap tube surface -> metal (< 0: contact)
    point: tuple[float, float, float]  # closest backbone point
    surface_point: tuple[float, float, float]  # closest metal point
    object: str  # "R1 blade 3", "casing", "hub"
    section_gap_mm: tuple[float, float, float]  # minimum gap per section (arc colouring)
    scale: float  # speed factor on motion toward metal (1 free, 0 stopped)
    margin_mm: float
    stop_gap_mm: float
    override: bool  # the guard is suspended for a deliberate touch


@dataclass(frozen=True, slots=True)
class Snapshot:
    seq: int
    t: float
    configuration: np.ndarray  # (3, 3) measured, rows prox/mid/dist, cols kappa, phi, s
    commanded: np.ndarray  # (3, 3) commanded (the ghost shape)
    velocity_cmd: np.ndarray  # (3, 3) configuration velocity in force
    tip_pose: np.ndarray  # (4, 4) measured tip frame in the port (base) frame
    tendon_tension_n: np.ndarray  # (9,)
    tendon_position_mm: np.ndarray  # (9,)
    tendon_velocity_mm_s: np.ndarray  # (9,) last sent
    samples: Samples
    grippers: GripperView
    calibration: CalibrationView
    safe_stop: SafeStop | None  # latched safe stop awaiting acknowledgement
    station_faults: StationFault
    link: LinkHealth
    loop: LoopStats
    compensation: bool  # PID tension compensation on
    backend: str  # "simulator (virtual:ppcm)" or "socketcan:can0"
    messages: tuple[str, ...] = ()  # refusals and warnings since the last snapshot
    clearance: ClearanceView | None = None  # None: no engine model loaded (guard off)
