"""A full retraction ends at s_min, not in ``station fault: BALLSCREW_LIMIT`` (issue 13).

Lock step (real worker, driver, firmware, plant): push the tube past the ballscrew stroke (the
issue's 80/72/70 mm: the sequencer re-grips on the way, and the pull back then ends with d at
its stroke end exactly when the tube reaches s_min), then hold pull until the sequencer reports
s_min, and a little longer. The station holds (SAFE_HOLD) on BALLSCREW_LIMIT, so the console
must never command into an end: the braking curve keeps a margin (the end zone) for the one-tick-old
section length and the ramp, also when the pull reverses a push that is still braking.

The distal tube (shortest range) runs in CI; all three with ``PPCM_FULL_CAMPAIGN=1`` (several
minutes of lock-step each on a loaded 2-core box).
"""

from __future__ import annotations

import os

import pytest

from faults.campaign import Rig, campaign_config
from ppcm_gui.core import commands as cmd
from ppcm_gui.core.station import StationFault, StationState

CFG = campaign_config()
SPEED = CFG.drive.ballscrew_speed_max_mm_s
FULL = os.environ.get("PPCM_FULL_CAMPAIGN") == "1"
TUBES = [0, 1, 2] if FULL else [2]
PUSH_MM = (80.0, 72.0, 70.0)  # past the 60 mm stroke (issue 13)


@pytest.mark.parametrize("k", TUBES)
def test_push_past_the_stroke_then_pull_to_s_min_ends_at_the_limit_without_a_stop(k) -> None:
    sec = CFG.sections[k]
    with Rig(CFG, ballscrew_mm=CFG.drive.area_bounds_mm[k] + 20.0) as rig:
        rig.past_startup_grace()
        seen: list[str] = []
        say = rig.worker._message

        def spy(text: str) -> None:
            seen.append(text)
            say(text)

        rig.worker._message = spy  # type: ignore[method-assign]

        def length() -> float:
            return float(rig.node.sim_section_lengths()[k])

        def hold(s_dot: float, done, timeout: float) -> None:
            end = rig.now + timeout
            while rig.now < end and not done() and rig.worker.safe_stop is None:
                rig.worker.send(cmd.SetSectionVelocity(k, s_dot=s_dot))  # dead-man repeat
                rig.run(0.05)

        def reached(limit: str):
            return lambda: any(f"reached {limit}" in m for m in seen)

        start = length()
        assert start == pytest.approx(sec.s_min_mm, abs=0.01)
        hold(SPEED, lambda: length() >= start + PUSH_MM[k], 60.0)
        assert rig.worker.safe_stop is None, rig.worker.safe_stop
        assert length() >= start + PUSH_MM[k]
        hold(-SPEED, reached("s_min"), 60.0)
        hold(-SPEED, lambda: False, 0.5)  # the operator keeps pulling at the end
        assert rig.worker.safe_stop is None, rig.worker.safe_stop
        state, faults = rig.node.sim_state()
        assert state == StationState.READY and StationFault.BALLSCREW_LIMIT not in faults
        assert 0.0 <= length() - sec.s_min_mm <= 0.2  # at the limit
