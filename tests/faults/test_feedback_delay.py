"""Gripper d settles on its target without oscillation when feedback lags (issue 13).

Lock step (real worker, driver, firmware, plant) with a transport delay injected between the
station and the console driver: every station frame reaches the driver ``delay`` late, stamped
on arrival (so its age does not show the delay, as on a real congested link). The push-pull
request moves d from area I to area II (its target, the stroke start), at every delay up to the
ride-through bound ``FEEDBACK_STALE_S``. Gripper d must arrive and close without the ballscrew
command changing sign more than once (the approach, no hunting) and without a sequencer fault.
"""

from __future__ import annotations

import collections
import itertools

import pytest

from faults.campaign import Rig, campaign_config
from ppcm_gui.control.grippers import ActuatorState
from ppcm_gui.control.worker import FEEDBACK_STALE_S
from ppcm_gui.core import commands as cmd

CFG = campaign_config()


def _delay_feedback(rig: Rig, delay_s: float) -> None:
    station = rig.station
    pending: collections.deque = collections.deque()

    def receive() -> None:
        while (msg := station._bus.recv(0.0)) is not None:
            pending.append((rig.now, msg))
        while pending and rig.now - pending[0][0] >= delay_s - 1e-9:
            station._listener.on_message_received(pending.popleft()[1])

    rig.sim.receive = receive  # type: ignore[method-assign]


@pytest.mark.parametrize("delay_ms", [0, 10, 20, round(FEEDBACK_STALE_S * 1000)])
def test_gripper_d_settles_on_its_target_at_any_feedback_delay(delay_ms) -> None:
    with Rig(CFG, ballscrew_mm=30.0) as rig:  # d in area I, the middle tube's area is II
        rig.past_startup_grace()
        _delay_feedback(rig, delay_ms / 1000.0)
        rig.run(0.1)
        act = rig.worker.actuator
        velocities: list[float] = []
        real_drive = rig.station.command_drive

        def spy(closed, ballscrew):
            if act.state is ActuatorState.MOVING_D:
                velocities.append(float(ballscrew))
            real_drive(closed, ballscrew)

        rig.station.command_drive = spy  # type: ignore[method-assign]
        moved = False

        def arrived() -> bool:
            nonlocal moved
            moved |= act.state is ActuatorState.MOVING_D
            return moved and act.state is not ActuatorState.MOVING_D

        end = rig.now + 20.0
        while rig.now < end and not arrived() and rig.worker.safe_stop is None:
            rig.worker.send(cmd.SetSectionVelocity(1, s_dot=2.0))  # dead-man repeat
            rig.run(0.05)
        assert rig.worker.safe_stop is None, rig.worker.safe_stop
        assert moved and act.state is not ActuatorState.FAULT
        signs = [v > 0 for v in velocities if abs(v) > 0.05]
        reversals = sum(a != b for a, b in itertools.pairwise(signs))
        assert reversals == 0, f"{reversals} reversals: {velocities[-40:]}"
        target = act._target_mm  # the middle tube's stroke start in area II
        assert CFG.drive.area_bounds_mm[1] < target < CFG.drive.area_bounds_mm[2]
        assert abs(rig.sim.plant.read_ballscrew_position() - target) <= 0.15
