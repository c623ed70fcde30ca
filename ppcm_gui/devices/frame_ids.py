"""Frame identifiers and signal names of ``resources/ppcm.dbc`` (checked against it on load)."""

from __future__ import annotations

import enum

from ppcm_gui.core.station import N_TENDONS


class FrameId(enum.IntEnum):
    """11-bit identifiers; lower is higher priority on the bus."""

    EMERGENCY_STOP = 0x010
    STATION_HEARTBEAT = 0x020
    CONSOLE_HEARTBEAT = 0x030
    TENDON_VELOCITY_123 = 0x100
    TENDON_VELOCITY_456 = 0x101
    TENDON_VELOCITY_789 = 0x102
    DRIVE_COMMAND = 0x110
    CLEAR_FAULTS = 0x130
    FEEDBACK_POSITION_123 = 0x200
    FEEDBACK_POSITION_456 = 0x201
    FEEDBACK_P7_T123 = 0x202
    FEEDBACK_P8_T456 = 0x203
    FEEDBACK_P9_T789 = 0x204
    FEEDBACK_DRIVE = 0x205


CONSOLE_TO_STATION = frozenset(
    {
        FrameId.EMERGENCY_STOP,
        FrameId.CONSOLE_HEARTBEAT,
        FrameId.TENDON_VELOCITY_123,
        FrameId.TENDON_VELOCITY_456,
        FrameId.TENDON_VELOCITY_789,
        FrameId.DRIVE_COMMAND,
        FrameId.CLEAR_FAULTS,
    }
)
VELOCITY_IDS = (
    FrameId.TENDON_VELOCITY_123,
    FrameId.TENDON_VELOCITY_456,
    FrameId.TENDON_VELOCITY_789,
)
FEEDBACK_IDS = (
    FrameId.FEEDBACK_POSITION_123,
    FrameId.FEEDBACK_POSITION_456,
    FrameId.FEEDBACK_P7_T123,
    FrameId.FEEDBACK_P8_T456,
    FrameId.FEEDBACK_P9_T789,
    FrameId.FEEDBACK_DRIVE,
)
STATION_TO_CONSOLE = frozenset({FrameId.STATION_HEARTBEAT, *FEEDBACK_IDS})

VELOCITY_SIGNALS = tuple(f"Velocity{i}" for i in range(1, N_TENDONS + 1))
POSITION_SIGNALS = tuple(f"Position{i}" for i in range(1, N_TENDONS + 1))
TENSION_SIGNALS = tuple(f"Tension{i}" for i in range(1, N_TENDONS + 1))
GRIPPER_CMD_SIGNALS = ("GripperACmd", "GripperBCmd", "GripperCCmd", "GripperDCmd")
GRIPPER_STATE_SIGNALS = ("GripperAState", "GripperBState", "GripperCState", "GripperDState")
