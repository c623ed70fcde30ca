"""The worker's command dispatcher: one handler per command type, in a registry.

``ControlWorker._apply`` looks the handler up by ``type(command)`` (no isinstance chain; an
unregistered type is refused as unknown) and, for the motion commands in :data:`MOTION`,
first checks that motion is allowed (no latched safe stop, no calibration, calibrated). Each
handler runs on the loop thread at the start of a tick; a ``ValueError``/``TypeError`` it
raises becomes the snapshot message ``"<Command> refused: why"``.

The handlers are methods of :class:`CommandHandlers`, a mixin of ``ControlWorker``: they act
on the worker's controller, actuator and calibration, and on its rooms (the goal planner, the
safety supervisor) and lifecycle phase.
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
MOTION: frozenset[type] = frozenset(
    {cmd.SetSectionVelocity, cmd.SetConfigurationVelocity, cmd.Straighten, cmd.GoToConfiguration}
)


class CommandHandlers:
    """One method per command type; :data:`HANDLERS` maps the types to them."""

    def _on_section_velocity(self: ControlWorker, c: cmd.SetSectionVelocity, now: float) -> None:
        if isinstance(c.section, bool) or c.section not in (0, 1, 2):
            raise ValueError(f"section = {c.section!r}: allowed 0, 1, 2")
        cdot = np.zeros((3, 3))
        cdot[c.section] = (c.kappa_dot, c.phi_dot, 0.0)
        self.planner.set_velocity(cdot, c.section, c.s_dot, now)

    def _on_configuration_velocity(
        self: ControlWorker, c: cmd.SetConfigurationVelocity, now: float
    ) -> None:
        cdot = np.asarray(c.cdot, dtype=float)
        if cdot.shape != (3, 3):
            raise ValueError(f"cdot must be 3x3, got shape {cdot.shape}")
        pushing = np.flatnonzero(cdot[:, 2])
        if pushing.size > 1:
            raise ValueError(
                f"s_dot on sections {list(pushing)}: one section pushes/pulls at a time"
            )
        k = int(pushing[0]) if pushing.size else None
        self.planner.set_velocity(cdot, k, float(cdot[k, 2]) if k is not None else 0.0, now)

    def _on_stop_motion(self: ControlWorker, c: cmd.StopMotion, now: float) -> None:
        self.controller.stop()
        self.actuator.request(None, 0.0)
        self.planner.cancel()

    def _on_emergency_stop(self: ControlWorker, c: cmd.EmergencyStop, now: float) -> None:
        self._latch(SafeStopCause.EMERGENCY_STOP, c.reason, now)

    def _on_acknowledge(self: ControlWorker, c: cmd.AcknowledgeSafeStop, now: float) -> None:
        self.supervisor.acknowledge(now)

    def _on_start_calibration(self: ControlWorker, c: cmd.StartCalibration, now: float) -> None:
        if self.supervisor.safe_stop is not None:
            raise ValueError("safe stop latched; acknowledge first")
        if self.phase is Phase.FINALIZED:
            raise ValueError("the control loop has shut down")
        self.controller.stop()
        self.actuator.request(None, 0.0)
        self._calibration.start(now, c.section_lengths_mm)
        self._enter(Phase.CALIBRATING)
        self.supervisor.moved = True  # grippers open, tendons moving: a link loss latches at once

    def _on_cancel_calibration(self: ControlWorker, c: cmd.CancelCalibration, now: float) -> None:
        if self.phase is Phase.CALIBRATING:
            self._calibration.cancel()

    def _on_straighten(self: ControlWorker, c: cmd.Straighten, now: float) -> None:
        self.actuator.request(None, 0.0)
        self.controller.straighten()

    def _on_go_to(self: ControlWorker, c: cmd.GoToConfiguration, now: float) -> None:
        self.actuator.request(None, 0.0)
        goal = np.asarray(c.configuration, dtype=float)
        self.controller.set_goal(goal)
        m = self.model
        self.planner.go_to(np.clip(goal[:, 2], m.s_min, m.s_max))

    def _on_set_grippers(self: ControlWorker, c: cmd.SetGrippers, now: float) -> None:
        self.planner.set_grippers(c.closed, self._motion_refusal(), self._last_fb)

    def _on_update_params(self: ControlWorker, c: cmd.UpdateControlParams, now: float) -> None:
        try:
            self.controller.update_params(c.changes)
        except ConfigError as exc:
            raise ValueError(str(exc)) from exc
        self._configure_rates()
        self._message(f"control parameters updated: {dict(c.changes)}")

    def _on_set_compensation(self: ControlWorker, c: cmd.SetCompensation, now: float) -> None:
        self.controller.set_compensation(c.enabled)

    def _on_clearance_override(
        self: ControlWorker, c: cmd.ClearanceOverride, now: float
    ) -> None:  # metal14: a deliberate touch, always logged
        self.guard.set_override(c.enabled)
        self._message(f"clearance guard override {'ON' if c.enabled else 'off'}: {c.reason}")

    def _on_shutdown(self: ControlWorker, c: cmd.Shutdown, now: float) -> None:
        self.controller.stop()
        self.actuator.request(None, 0.0)
        self.output.hold()
        self._finalize()


Handler = Callable[[Any, Any, float], None]

#: Command type -> handler; ``tests/test_worker.py`` checks every command type is registered.
HANDLERS: dict[type, Handler] = {
    cmd.SetSectionVelocity: CommandHandlers._on_section_velocity,
    cmd.SetConfigurationVelocity: CommandHandlers._on_configuration_velocity,
    cmd.StopMotion: CommandHandlers._on_stop_motion,
    cmd.EmergencyStop: CommandHandlers._on_emergency_stop,
    cmd.AcknowledgeSafeStop: CommandHandlers._on_acknowledge,
    cmd.StartCalibration: CommandHandlers._on_start_calibration,
    cmd.CancelCalibration: CommandHandlers._on_cancel_calibration,
    cmd.Straighten: CommandHandlers._on_straighten,
    cmd.GoToConfiguration: CommandHandlers._on_go_to,
    cmd.SetGrippers: CommandHandlers._on_set_grippers,
    cmd.UpdateControlParams: CommandHandlers._on_update_params,
    cmd.SetCompensation: CommandHandlers._on_set_compensation,
    cmd.ClearanceOverride: CommandHandlers._on_clearance_override,
    cmd.Shutdown: CommandHandlers._on_shutdown,
}
