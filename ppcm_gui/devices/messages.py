"""Typed frames shared by the console driver and the station node: what one tick sends."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ppcm_gui.core.station import N_TENDONS, GripperState, StationFault, StationState
from ppcm_gui.devices import secoc
from ppcm_gui.devices.e2e import AliveCounters
from ppcm_gui.devices.frame_ids import (
    GRIPPER_CMD_SIGNALS,
    GRIPPER_STATE_SIGNALS,
    POSITION_SIGNALS,
    TENSION_SIGNALS,
    VELOCITY_IDS,
    VELOCITY_SIGNALS,
    FrameId,
)

if TYPE_CHECKING:
    from ppcm_gui.devices.protocol import Protocol


def encode_tendon_velocities(
    protocol: Protocol, counters: AliveCounters, velocity_mm_s: Iterable[float]
) -> list[tuple[int, bytes]]:
    """The three velocity frames of one control tick."""
    v = velocity_mm_s.tolist() if isinstance(velocity_mm_s, np.ndarray) else list(velocity_mm_s)
    v = [float(x) for x in v]
    frames = []
    for g, fid in enumerate(VELOCITY_IDS):
        values = {VELOCITY_SIGNALS[3 * g + k]: v[3 * g + k] for k in range(3)}
        frames.append((int(fid), protocol.encode(fid, counters.next(fid), values)))
    return frames


def drive_command_values(
    closed: tuple[bool, bool, bool, bool], ballscrew_velocity_mm_s: float
) -> dict[str, float]:
    values = {name: float(bool(c)) for name, c in zip(GRIPPER_CMD_SIGNALS, closed, strict=True)}
    values["BallscrewVelocity"] = ballscrew_velocity_mm_s
    return values


@dataclass(frozen=True, slots=True)
class FeedbackSample:
    """One station sample as it travels in the six feedback frames."""

    tendon_position_mm: np.ndarray
    tendon_tension_n: np.ndarray
    grippers: tuple[GripperState, GripperState, GripperState, GripperState]
    ballscrew_position_mm: float
    pressure_mpa: float


_FEEDBACK_LAYOUT: tuple[tuple[FrameId, tuple[str, ...]], ...] = (
    (FrameId.FEEDBACK_POSITION_123, POSITION_SIGNALS[0:3]),
    (FrameId.FEEDBACK_POSITION_456, POSITION_SIGNALS[3:6]),
    (FrameId.FEEDBACK_P7_T123, (POSITION_SIGNALS[6], *TENSION_SIGNALS[0:3])),
    (FrameId.FEEDBACK_P8_T456, (POSITION_SIGNALS[7], *TENSION_SIGNALS[3:6])),
    (FrameId.FEEDBACK_P9_T789, (POSITION_SIGNALS[8], *TENSION_SIGNALS[6:9])),
)


def encode_feedback(
    protocol: Protocol, sample_counter: int, fb: FeedbackSample
) -> list[tuple[int, bytes]]:
    """The six frames of one feedback sample, all with the same counter.

    Values are saturated to the encodable range first: a sensor reading beyond it is a station
    fault reported through fault bits, never a reason to send nothing.
    """
    values: dict[str, float] = {}
    for i in range(N_TENDONS):
        values[POSITION_SIGNALS[i]] = _clip(fb.tendon_position_mm[i], -655.36, 655.35)
        values[TENSION_SIGNALS[i]] = _clip(fb.tendon_tension_n[i], 0.0, 102.35)
    for name, g in zip(GRIPPER_STATE_SIGNALS, fb.grippers, strict=True):
        values[name] = int(g)
    values["BallscrewPosition"] = _clip(fb.ballscrew_position_mm, 0.0, 327.675)
    values["Pressure"] = _clip(fb.pressure_mpa, 0.0, 1.023)
    frames = [
        (int(fid), protocol.encode(fid, sample_counter, {n: values[n] for n in names}))
        for fid, names in _FEEDBACK_LAYOUT
    ]
    drive = {n: values[n] for n in (*GRIPPER_STATE_SIGNALS, "BallscrewPosition", "Pressure")}
    frames.append(
        (
            int(FrameId.FEEDBACK_DRIVE),
            protocol.encode(FrameId.FEEDBACK_DRIVE, sample_counter, drive),
        )
    )
    return frames


def gripper_states(
    values: Mapping[str, float],
) -> tuple[GripperState, GripperState, GripperState, GripperState]:
    """The four grippers' confirmed states (a, b, c, d) from the physical feedback values."""
    a, b, c, d = (GripperState(int(values[n])) for n in GRIPPER_STATE_SIGNALS)
    return a, b, c, d


def decode_feedback(values: Mapping[str, float]) -> FeedbackSample:
    """Build a sample from the merged physical values of its six frames."""
    return FeedbackSample(
        tendon_position_mm=np.array([values[n] for n in POSITION_SIGNALS]),
        tendon_tension_n=np.array([values[n] for n in TENSION_SIGNALS]),
        grippers=gripper_states(values),
        ballscrew_position_mm=values["BallscrewPosition"],
        pressure_mpa=values["Pressure"],
    )


def heartbeat_values(
    state: StationState, faults: StationFault, freshness: int = 1
) -> dict[str, float]:
    """Heartbeat signals; ``freshness`` is the station's SecOC challenge (``secoc.py``)."""
    return {"State": int(state), "Faults": int(faults), "Freshness": int(freshness)}


def encode_clear_faults(proto: Protocol, counter: int, key: bytes, freshness: int) -> bytes:
    """An authenticated ClearFaults answering the station's ``freshness`` (docs/protocol.md)."""
    fid = FrameId.CLEAR_FAULTS
    low = int(freshness) % (1 << secoc.FRESHNESS_TX_BITS)
    unsigned = proto.encode(fid, counter, {"FreshnessLow": low, "Mac": 0})
    mac = secoc.clear_mac(key, fid, clear_auth_payload(unsigned), freshness)
    return proto.encode(fid, counter, {"FreshnessLow": low, "Mac": mac})


def clear_auth_payload(data: bytes | bytearray) -> bytes:
    """The bytes of a ClearFaults frame its MAC covers: counter byte and freshness (1..3)."""
    return bytes(data[1:4])


def _clip(x: float, lo: float, hi: float) -> float:
    x = float(x)
    return lo if math.isnan(x) else min(max(x, lo), hi)
