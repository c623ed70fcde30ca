"""Teleoperation mapping: raw input states -> section velocity commands and button actions.

A :class:`~ppcm_gui.console.mapping.Mapping` (the TOML file) shapes the axes and names the
buttons; the mapper turns the shaped stick into the current mode's command: section velocity,
or a configuration velocity from camera steering, platform motion or retraction.

Safety: no device, no dead-man, a disconnect or all axes in their dead zones each give zero
motion, sent as one :class:`StopMotion` the moment motion ends. While moving, the command is
re-sent on every update so the worker's dead-man timeout never fires during a held stick.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ppcm_gui.console.mapping import AXIS_ROLES, Mapping, mapping_for
from ppcm_gui.console.modes import CameraSteering, PlatformMode
from ppcm_gui.console.rates import POLL_DT_S, RateLimits
from ppcm_gui.console.retraction import PathRecorder, Retraction
from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.core.commands import (
    Command,
    EmergencyStop,
    SetConfigurationVelocity,
    SetSectionVelocity,
    StopMotion,
)
from ppcm_gui.core.config import ControlConfig
from ppcm_gui.devices.joystick import InputState

SECTION_OF_ACTION = {"select_proximal": 0, "select_middle": 1, "select_distal": 2}
#: Teleoperation modes, in ``mode_next`` order (see docs/teleoperation.md).
MODES = ("section", "camera", "platform", "retract")
ConfigurationProvider = Callable[[], "np.ndarray | None"]


@dataclass(frozen=True, slots=True)
class TeleopOutput:
    """What the mapper made of one input state (for the status bar and tests)."""

    section: int
    velocity: tuple[float, float, float]  # kappa_dot [1/(mm s)], phi_dot [rad/s], s_dot [mm/s]
    moving: bool
    connected: bool
    deadman_held: bool
    actions: tuple[str, ...]  # button presses (rising edges) this update
    mode: str = "section"  # one of MODES
    cdot: tuple[tuple[float, float, float], ...] | None = None  # (3, 3) sent outside "section"


_ZERO = (0.0, 0.0, 0.0)


class TeleopMapper:
    """Turns input states into worker commands; call :meth:`update` from the poller thread.

    ``send`` must be thread-safe and non-blocking (the worker's ``send``). Section selection,
    mode changes and emergency stop are handled here; every action also goes to ``on_action``
    (the console's capture, straighten, mode display).

    Modes other than "section" need ``configuration_provider`` (the newest measured (3, 3)
    configuration, or None when there is none) and ``model``; without them only "section" is
    available. While driving in any mode but "retract", the measured configuration is recorded in
    :attr:`recorder`, which "retract" drives backwards with the push-pull axis pulled back.
    """

    def __init__(
        self,
        mappings: dict[str, Mapping],
        control: ControlConfig,
        send: Callable[[Command], None],
        *,
        on_action: Callable[[str], None] | None = None,
        configuration_provider: ConfigurationProvider | None = None,
        path_provider: ConfigurationProvider | None = None,
        model: ManipulatorModel | None = None,
        camera_sections: tuple[int, ...] = (2,),
        recorder: PathRecorder | None = None,
        dt: float = POLL_DT_S,
    ) -> None:
        self._mappings = mappings
        self._send = send
        self._on_action = on_action
        self._control = control
        limits = RateLimits.from_control(control)
        self._limits = (limits.kappa, limits.phi, limits.s)
        self.section = 2
        self._mapping: Mapping | None = None
        self._device = ""
        self._pressed: tuple[bool, ...] = ()
        self._moving = False
        self._provider = configuration_provider
        # Follow-the-leader records and retraces the *commanded* path when given one: it is what
        # the operator drove and it is free of load-cell noise (the measured curvature jitters
        # by more than a waypoint spacing, so a measured path can never be retraced exactly).
        self._path_provider = path_provider or configuration_provider
        self._mode = "section"
        self._recorder = recorder if recorder is not None else PathRecorder()
        self._camera: CameraSteering | None = None
        self._platform: PlatformMode | None = None
        self._retraction: Retraction | None = None
        self._dt = dt
        if model is not None and configuration_provider is not None:
            self._camera = CameraSteering(model, control, camera_sections, dt=dt)
            self._platform = PlatformMode(model, control, dt=dt)
        self.error: str | None = None  # last reason a mode gave no motion (provider, model)
        self.last = TeleopOutput(self.section, _ZERO, False, False, False, ())

    @property
    def mapping(self) -> Mapping | None:
        return self._mapping

    @property
    def mappings(self) -> dict[str, Mapping]:
        return dict(self._mappings)

    def set_mappings(self, mappings: dict[str, Mapping]) -> None:
        """Use new mappings (e.g. after the mapping editor saved one); stops motion first."""
        self._stop_if_moving()
        self._mappings = dict(mappings)
        self._mapping, self._device, self._pressed = None, "", ()

    # ------------------------------------------------------------------ modes
    @property
    def mode(self) -> str:
        return self._mode

    @property
    def available_modes(self) -> tuple[str, ...]:
        return MODES if self._camera is not None else ("section",)

    def set_mode(self, mode: str) -> None:
        """Switch mode (the console's toolbar); stops any motion first. ValueError if unknown."""
        if mode not in self.available_modes:
            allowed = ", ".join(repr(m) for m in self.available_modes)
            hint = "" if self._camera is not None else " (the others need a configuration provider)"
            raise ValueError(f"mode = {mode!r}: allowed {allowed}{hint}")
        if mode == self._mode:
            return
        self._stop_if_moving()
        self._mode = mode
        self._retraction = (
            Retraction(self._recorder, self._control, dt=self._dt) if mode == "retract" else None
        )

    def next_mode(self) -> str:
        modes = self.available_modes
        self.set_mode(modes[(modes.index(self._mode) + 1) % len(modes)])
        return self._mode

    @property
    def camera_sections(self) -> tuple[int, ...]:
        return self._camera.sections if self._camera is not None else ()

    @camera_sections.setter
    def camera_sections(self, sections: tuple[int, ...]) -> None:
        if self._camera is None:
            raise ValueError("camera mode needs a configuration provider and a model")
        self._camera.sections = sections

    @property
    def recorder(self) -> PathRecorder:
        return self._recorder

    @property
    def retraction_done(self) -> bool:
        """In "retract": the recorded path is used up (the robot is back at its start)."""
        return self._retraction is not None and self._retraction.done

    # ------------------------------------------------------------------ input
    def update(self, state: InputState) -> TeleopOutput:
        if not state.connected:
            self._mapping, self._device, self._pressed = None, "", ()
            self._stop_if_moving()
            self.last = TeleopOutput(self.section, _ZERO, False, False, False, (), self._mode, None)
            return self.last
        if state.device != self._device or self._mapping is None:
            self._device = state.device
            self._mapping = mapping_for(state.device, self._mappings)
            self._pressed = ()
        mapping = self._mapping
        actions = self._edges(mapping, state.buttons)
        for action in actions:
            self._act(action)
        deadman = True
        if mapping.deadman_button is not None and mapping.deadman_button < len(state.buttons):
            deadman = state.buttons[mapping.deadman_button]
        stick = [0.0, 0.0, 0.0]
        if deadman and "emergency_stop" not in actions:
            for i, role in enumerate(AXIS_ROLES):
                ax = mapping.axes.get(role)
                if ax is not None and ax.axis < len(state.axes):
                    stick[i] = ax.shape(state.axes[ax.axis])
        if self._mode == "section":
            self.last = self._section_update(stick, deadman, actions)
        else:
            self.last = self._mode_update(stick, deadman, actions)
        return self.last

    def _section_update(
        self, stick: list[float], deadman: bool, actions: tuple[str, ...]
    ) -> TeleopOutput:
        (b, r, p), (kl, pl, sl) = stick, self._limits
        velocity = (b * kl, r * pl, p * sl)
        moving = any(v != 0.0 for v in velocity)
        if moving:
            kd, pd, sd = velocity
            self._send(SetSectionVelocity(self.section, kappa_dot=kd, phi_dot=pd, s_dot=sd))
            self._moving = True
            if self._provider is not None:
                self._record(self._configuration(self._path_provider))
        else:
            self._stop_if_moving()
        return TeleopOutput(self.section, velocity, moving, True, deadman, actions, "section")

    def _mode_update(
        self, stick: list[float], deadman: bool, actions: tuple[str, ...]
    ) -> TeleopOutput:
        bend, rotate, push_pull = stick
        asked = push_pull < 0.0 if self._mode == "retract" else any(stick)
        cdot = None
        if asked:
            retract = self._mode == "retract"
            C = self._configuration(self._path_provider if retract else self._provider)
            if C is not None:
                cdot = self._mode_velocity(C, bend, rotate, push_pull)
            if cdot is not None and np.any(cdot):
                self._send(SetConfigurationVelocity(_as_tuple(cdot)))
                self._moving = True
                if not retract:
                    self._record(self._configuration(self._path_provider))
            else:
                cdot = None
        if cdot is None:
            self._stop_if_moving()
        return TeleopOutput(
            self.section,
            _ZERO,
            cdot is not None,
            True,
            deadman,
            actions,
            self._mode,
            _as_tuple(cdot) if cdot is not None else None,
        )

    def _mode_velocity(
        self, C: np.ndarray, bend: float, rotate: float, push_pull: float
    ) -> np.ndarray | None:
        """The mode's (3, 3) velocity; None (no motion, ``error`` set) if the model refuses C."""
        try:
            if self._mode == "camera":
                assert self._camera is not None
                return self._camera.velocity(C, up=bend, right=rotate)
            if self._mode == "platform":
                assert self._platform is not None
                return self._platform.velocity(C, right=rotate, up=bend, forward=push_pull)
            assert self._retraction is not None
            return self._retraction.velocity(C, speed=-push_pull)
        except ValueError as exc:
            self.error = f"{self._mode} mode: {exc}"
            return None

    def _configuration(self, provider: ConfigurationProvider | None = None) -> np.ndarray | None:
        """The provider's configuration, or None (with ``error``) if it has none or fails."""
        provider = provider or self._provider
        assert provider is not None
        try:
            C = provider()
        except Exception as exc:  # the console's provider must never kill the input thread
            self.error = f"configuration provider failed: {exc}"
            return None
        if C is None:
            self.error = "no measured configuration"
            return None
        return np.asarray(C, dtype=float)

    def _record(self, C: np.ndarray | None) -> None:
        if C is None:
            return
        try:
            self._recorder.add(C)
        except ValueError as exc:
            self.error = f"path recorder: {exc}"

    # ------------------------------------------------------------------ buttons
    def _edges(self, mapping: Mapping, buttons: tuple[bool, ...]) -> tuple[str, ...]:
        prev = self._pressed
        self._pressed = buttons
        out = []
        for action, index in mapping.buttons.items():
            now = index < len(buttons) and buttons[index]
            before = index < len(prev) and prev[index]
            if now and not before:
                out.append(action)
        return tuple(out)

    def _act(self, action: str) -> None:
        if action == "emergency_stop":
            self._send(EmergencyStop("joystick emergency stop"))
            self._moving = False
        elif action in SECTION_OF_ACTION and SECTION_OF_ACTION[action] != self.section:
            self._stop_if_moving()
            self.section = SECTION_OF_ACTION[action]
        elif action == "mode_next":
            self.next_mode()
        if self._on_action is not None:
            self._on_action(action)

    def _stop_if_moving(self) -> None:
        if self._moving:
            self._send(StopMotion())
            self._moving = False


def _as_tuple(cdot: np.ndarray) -> tuple[tuple[float, float, float], ...]:
    return tuple((float(r[0]), float(r[1]), float(r[2])) for r in cdot)
