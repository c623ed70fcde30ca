"""Is the probe still? The robot's own state says so exactly: nothing commanded moves.

Counting blades from the video assumes the picture moves only because the spool turns. The
measured tip pose is noisy, the commands are not: a probe is still when no section velocity is
commanded, no tendon velocity was sent, no gripper sequence and no calibration runs.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ppcm_gui.core.snapshot import CalibrationState

if TYPE_CHECKING:
    from ppcm_gui.core.snapshot import Snapshot


def probe_still(snapshot: Snapshot | None) -> tuple[bool, str]:
    """(still, why not) from a control :class:`~ppcm_gui.core.snapshot.Snapshot`."""
    if snapshot is None:
        return False, "no robot state"
    if np.any(np.asarray(snapshot.velocity_cmd) != 0.0):
        return False, "section velocity commanded"
    if np.any(np.asarray(snapshot.tendon_velocity_mm_s) != 0.0):
        return False, "tendons moving"
    if snapshot.grippers.sequence:
        return False, f"gripper sequence {snapshot.grippers.sequence}"
    if snapshot.calibration.state is CalibrationState.RUNNING:
        return False, "calibrating"
    return True, ""
