"""The worker's command dispatcher: one handler per command type, in a registry.

``ControlWorker._apply`` looks the handler up by ``type(command)`` (no isinstance chain; an
unregistered type is refused as unknown) and, for the motion commands in :data:`MOTION`,
first checks that motion is allowed (no latched safe stop, no calibration, calibrated). Each
handler runs on the loop thread at the start of a tick; a ``ValueError``/``TypeError`` it
raises becomes the snapshot message ``"<Command> refused: why"``.

Each handler is a function of the worker ``w`` and the command: it acts on the worker's
controller, actuator and calibration, and on its rooms (the goal planner, the safety
supervisor) and lifecycle phase.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from ppcm_gui.control.lifecycle import Phase
from ppcm_gui.core import commands as cmd
from ppcm_gui.core.config import ConfigError
from ppcm_gui.core.snapshot import SafeStopCause

if TYPE_CHECKING:
    from ppcm_gui.control.worker import ControlWorker

#: Commands that move the robot: refused unless motion is allowed, and they end a go-to.
MOTION: frozenset[type[cmd.Command]] = frozenset(
    {cmd.SetSectionVelocity, cmd.SetConfigurationVelocity, cmd.Straighten, cmd.GoToConfiguration}
)


def _on_section_velocity(w: ControlWorker, c: cmd.SetSectionVelocity, now: float) -> None:
    if isinstance(c.section, bool) or c.section not in (0, 1, 2):
        raise ValueError(f"section = {c.section!r}: allowed 0, 1, 2")
    cdot = np.zeros((3, 3))
    cdot[c.section] = (c.kappa_dot, c.phi_dot, 0.0)
    w.planner.set_velocity(cdot, c.section, c.s_dot, now)


def _on_configuration_velocity(
    w: ControlWorker, c: cmd.SetConfigurationVelocity, now: float
) -> None:
    cdot = np.asarray(c.cdot, dtype=float)
    if cdot.shape != (3, 3):
        raise ValueError(f"cdot must be 3x3, got shape {cdot.shape}")
    pushing = np.flatnonzero(cdot[:, 2])
    if pushing.size > 1:
        raise ValueError(f"s_dot on sections {list(pushing)}: one section pushes/pulls at a time")
    k = int(pushing[0]) if pushing.size else None
    w.planner.set_velocity(cdot, k, float(cdot[k, 2]) if k is not None else 0.0, now)


def _on_stop_motion(w: ControlWorker, c: cmd.StopMotion, now: float) -> None:
    w.controller.stop()
    w.actuator.request(None, 0.0)
    w.planner.cancel()


def _on_emergency_stop(w: ControlWorker, c: cmd.EmergencyStop, now: float) -> None:
    w._latch(SafeStopCause.EMERGENCY_STOP, c.reason, now)


def _on_acknowledge(w: ControlWorker, c: cmd.AcknowledgeSafeStop, now: float) -> None:
    w.supervisor.acknowledge(now)


def _on_start_calibration(w: ControlWorker, c: cmd.StartCalibration, now: float) -> None:
    if w.supervisor.safe_stop is not None:
        raise ValueError("safe stop latched; acknowledge first")
    if w.phase is Phase.FINALIZED:
        raise ValueError("the control loop has shut down")
    w.controller.stop()
    w.actuator.request(None, 0.0)
    w._calibration.start(now, c.section_lengths_mm)
    w._enter(Phase.CALIBRATING)
    w.supervisor.moved = True  # grippers open, tendons moving: a link loss latches at once


def _on_cancel_calibration(w: ControlWorker, c: cmd.CancelCalibration, now: float) -> None:
    if w.phase is Phase.CALIBRATING:
        w._calibration.cancel()


def _on_straighten(w: ControlWorker, c: cmd.Straighten, now: float) -> None:
    w.actuator.request(None, 0.0)
    w.controller.straighten()


def _on_go_to(w: ControlWorker, c: cmd.GoToConfiguration, now: float) -> None:
    w.actuator.request(None, 0.0)
    goal = np.asarray(c.configuration, dtype=float)
    w.controller.set_goal(goal)
    m = w.model
    w.planner.go_to(np.clip(goal[:, 2], m.s_min, m.s_max))


def _on_set_grippers(w: ControlWorker, c: cmd.SetGrippers, now: float) -> None:
    w.planner.set_grippers(c.closed, w._motion_refusal(), w._last_fb)


def _on_update_params(w: ControlWorker, c: cmd.UpdateControlParams, now: float) -> None:
    try:
        w.controller.update_params(c.changes)
    except ConfigError as exc:
        raise ValueError(str(exc)) from exc
    w._configure_rates()
    w._message(f"control parameters updated: {dict(c.changes)}")


def _on_set_compensation(w: ControlWorker, c: cmd.SetCompensation, now: float) -> None:
    w.controller.set_compensation(c.enabled)


def _on_clearance_override(
    w: ControlWorker, c: cmd.ClearanceOverride, now: float
) -> None:  # metal14: a deliberate touch, always logged
    w.guard.set_override(c.enabled)
    w._message(f"clearance guard override {'ON' if c.enabled else 'off'}: {c.reason}")


def _on_shutdown(w: ControlWorker, c: cmd.Shutdown, now: float) -> None:
    w.controller.stop()
    w.actuator.request(None, 0.0)
    w.output.hold()
    w._finalize()


# the command argument is Any: each handler takes its own command type, the registry all
Handler = Callable[["ControlWorker", Any, float], None]

#: Command type -> handler; ``tests/test_worker.py`` checks every command type is registered.
HANDLERS: dict[type[cmd.Command], Handler] = {
    cmd.SetSectionVelocity: _on_section_velocity,
    cmd.SetConfigurationVelocity: _on_configuration_velocity,
    cmd.StopMotion: _on_stop_motion,
    cmd.EmergencyStop: _on_emergency_stop,
    cmd.AcknowledgeSafeStop: _on_acknowledge,
    cmd.StartCalibration: _on_start_calibration,
    cmd.CancelCalibration: _on_cancel_calibration,
    cmd.Straighten: _on_straighten,
    cmd.GoToConfiguration: _on_go_to,
    cmd.SetGrippers: _on_set_grippers,
    cmd.UpdateControlParams: _on_update_params,
    cmd.SetCompensation: _on_set_compensation,
    cmd.ClearanceOverride: _on_clearance_override,
    cmd.Shutdown: _on_shutdown,
}
