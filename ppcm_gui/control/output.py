"""What the worker sends to the station each tick: one writer, so "held" means one thing.

Every room that commands the station (the tick body, the calibration, the safety supervisor,
the ride-through pause) goes through :class:`StationOutput`, which also remembers what it sent
last (the snapshot's tendon velocities, the grippers a pause keeps as they are).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ppcm_gui.control.gripper_states import ALL_CLOSED
from ppcm_gui.core.station import DriveStation

NO_MOTION = np.zeros(9)  # shared, never written: what "stopped" sends

Grippers = tuple[bool, bool, bool, bool]


class StationOutput:
    """Tendon velocities + gripper/ballscrew command to the station, and the last ones sent."""

    __slots__ = ("_say", "_station", "last_grippers", "sent")

    def __init__(self, station: DriveStation, say: Callable[[str], None]) -> None:
        self._station = station
        self._say = say
        self.sent: np.ndarray = NO_MOTION
        self.last_grippers: Grippers = ALL_CLOSED

    def send(self, velocity: np.ndarray, grippers: Grippers, ballscrew: float) -> None:
        self.sent = velocity
        self.last_grippers = grippers
        self._station.send_tendon_velocities(velocity)
        self._station.command_drive(grippers, ballscrew)

    def hold(self) -> None:
        """Tendons stopped, all grippers closed, ballscrew stopped."""
        self.sent = NO_MOTION
        self.last_grippers = ALL_CLOSED
        try:
            self._station.send_tendon_velocities(NO_MOTION)
            self._station.command_drive(ALL_CLOSED, 0.0)
        except Exception as exc:  # pragma: no cover - a driver that raises on send
            self._say(f"stop command failed: {exc}")

    def pause(self) -> None:
        """Tendons stopped, grippers as they are, ballscrew stopped (ride-through, no latch)."""
        self.sent = NO_MOTION
        self._station.send_tendon_velocities(NO_MOTION)
        self._station.command_drive(self.last_grippers, 0.0)
