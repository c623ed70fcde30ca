"""The control worker's lifecycle: the transition table, and the phase through real runs."""

from __future__ import annotations

import itertools

import pytest
from test_worker import Rig, bend

from ppcm_gui.control.lifecycle import TRANSITIONS, LifecycleError, Phase, check_transition
from ppcm_gui.core import commands as cmd
from ppcm_gui.core.snapshot import CalibrationState


def test_every_phase_has_a_row_and_finalized_is_terminal():
    assert set(TRANSITIONS) == set(Phase)
    assert TRANSITIONS[Phase.FINALIZED] == frozenset()
    for phase in Phase:
        if phase is not Phase.FINALIZED:
            assert Phase.FINALIZED in TRANSITIONS[phase], phase  # stop() works from anywhere
    assert Phase.UNCONFIGURED not in set().union(*TRANSITIONS.values())  # never re-entered


@pytest.mark.parametrize(("old", "new"), list(itertools.product(Phase, Phase)))
def test_check_transition_follows_the_table(old, new):
    if new is old or new in TRANSITIONS[old]:
        assert check_transition(old, new) is new
    else:
        with pytest.raises(LifecycleError, match=f"from {old.name} to {new.name}"):
            check_transition(old, new)


def test_a_calibrated_start_is_active_after_its_first_tick():
    rig = Rig()
    assert rig.worker.phase is Phase.UNCONFIGURED
    rig.tick()
    assert rig.worker.phase is Phase.ACTIVE


def test_an_uncalibrated_start_is_inactive_then_calibrating_then_active():
    rig = Rig(calibrated=False)
    rig.tick()
    assert rig.worker.phase is Phase.INACTIVE
    rig.station.tension_per_mm = 3.7  # as in test_worker: the calibration can tension
    rig.worker.send(cmd.StartCalibration())
    rig.tick()
    assert rig.worker.phase is Phase.CALIBRATING
    for _ in range(100):
        rig.run(0.1)
        if rig.snaps[-1].calibration.state is not CalibrationState.RUNNING:
            break
    assert rig.snaps[-1].calibration.state is CalibrationState.CALIBRATED
    assert rig.worker.phase is Phase.ACTIVE


def test_a_cancelled_calibration_goes_back_to_inactive():
    rig = Rig(calibrated=False)
    rig.worker.send(cmd.StartCalibration())
    rig.tick()
    assert rig.worker.phase is Phase.CALIBRATING
    rig.worker.send(cmd.CancelCalibration())
    rig.tick(3)
    assert rig.worker.phase is Phase.INACTIVE


def test_a_safe_stop_holds_until_acknowledged_and_clear_then_active_again():
    rig = Rig()
    rig.tick()
    rig.worker.send(cmd.EmergencyStop("test"))
    rig.tick()
    assert rig.worker.phase is Phase.SAFE_HOLD and rig.worker.safe_stop is not None
    rig.worker.send(cmd.AcknowledgeSafeStop())
    rig.run(0.05)
    assert rig.worker.safe_stop is None
    assert rig.worker.phase is Phase.ACTIVE


def test_a_stop_during_calibration_cancels_it():
    rig = Rig(calibrated=False)
    rig.worker.send(cmd.StartCalibration())
    rig.tick()
    rig.worker.send(cmd.EmergencyStop("test"))
    rig.tick()
    assert rig.worker.phase is Phase.SAFE_HOLD
    rig.run(0.05)
    assert rig.snaps[-1].calibration.state is not CalibrationState.RUNNING
    rig.worker.send(cmd.AcknowledgeSafeStop())
    rig.run(0.05)
    assert rig.worker.phase is Phase.INACTIVE  # cancelled, still uncalibrated


def test_shutdown_finalizes_and_a_finalized_worker_only_holds():
    rig = Rig()
    rig.tick()
    rig.worker.send(cmd.Shutdown())
    rig.tick()
    assert rig.worker.phase is Phase.FINALIZED
    bend(rig)
    rig.worker.send(cmd.StartCalibration())
    rig.run(0.1)
    msgs = rig.messages()
    assert any("SetSectionVelocity refused: the control loop has shut down" in m for m in msgs)
    assert any("StartCalibration refused: the control loop has shut down" in m for m in msgs)
    assert rig.worker.phase is Phase.FINALIZED
    assert (rig.station.velocity == 0).all()
    assert rig.station.grippers_cmd == (True, True, True, True)
