"""The console's input hub (no Qt): keyboard/pad and joystick drive one robot, one arbiter.

Two :class:`~ppcm_gui.console.teleop.TeleopMapper` instances share the selected section, the
mode and one :class:`~ppcm_gui.console.retraction.PathRecorder`: the joystick's is fed by the
:class:`~ppcm_gui.devices.joystick.InputPoller` thread at 100 Hz, the keyboard's by the GUI
thread (on every press/release and at 25 Hz). One re-entrant lock serialises both mappers, so
mode logic and the recorder only ever run in one thread at a time (an update costs 24-600 us).

Arbitration (why: two inputs must not fight, and releasing one must not stop the other):

- the newest *active* source owns the motion: its velocity commands pass, the others' are held
  back (but remembered);
- when the owner stops, the next most recently activated source that is still held takes over
  at once with its last command, so the robot never coasts on a released input's velocity;
- ``StopMotion`` reaches the worker only when no source is held any more;
- a source that has not refreshed within ``VELOCITY_TIMEOUT_S`` no longer counts as held (the
  worker has stopped it anyway);
- every other command (emergency stop, ...) always passes.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ppcm_gui.console.mapping import AxisMapping, Mapping, load_mappings
from ppcm_gui.console.rates import steering_configuration
from ppcm_gui.console.retraction import PathRecorder
from ppcm_gui.console.teleop import MODES, TeleopMapper, TeleopOutput
from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.core.commands import (
    VELOCITY_TIMEOUT_S,
    Command,
    SetConfigurationVelocity,
    SetSectionVelocity,
    StopMotion,
)
from ppcm_gui.core.config import Config
from ppcm_gui.core.snapshot import Snapshot
from ppcm_gui.devices.joystick import InputDevice, InputPoller, InputState, open_joystick

# Re-exported: widgets see input devices only through the hub (never ppcm_gui.devices).
__all__ = ["Arbiter", "InputDevice", "InputHub", "InputState", "keyboard_state", "sdl_joystick"]

SOURCES = ("keyboard", "joystick")
KEYBOARD_DEVICE = "keyboard"
#: A snapshot older than this gives the modes no configuration (they stop): never steer on a
#: picture of the robot from before a stall.
STALE_SNAPSHOT_S = 0.3
MOTION = (SetSectionVelocity, SetConfigurationVelocity)

#: Keyboard/pad demands arrive as axes (bend, rotate, push_pull) already in [-1, 1] and scaled by
#: the speed setting: no dead zone, no expo, no dead-man (holding the key is the dead-man).
KEYBOARD_MAPPING = Mapping(
    name="keyboard",
    match=(),
    axes={
        "bend": AxisMapping(0, dead_zone=0.0),
        "rotate": AxisMapping(1, dead_zone=0.0),
        "push_pull": AxisMapping(2, dead_zone=0.0),
    },
    buttons={},
    deadman_button=None,
    source="<built-in keyboard>",
)


def keyboard_state(kappa: float, phi: float, s: float, speed: float) -> InputState:
    """The keyboard/pad demand (each in [-1, 1]) times ``speed`` in (0, 1] as an InputState."""
    if not 0.0 < speed <= 1.0:
        raise ValueError(f"teleop speed {speed}: allowed (0, 1]")
    axes = tuple(max(-1.0, min(1.0, float(v))) * speed for v in (kappa, phi, s))
    return InputState(KEYBOARD_DEVICE, True, axes, (), time.perf_counter())


@dataclass
class _SourceState:
    last: Command | None = None  # newest motion command, None when stopped
    t: float = -math.inf  # when ``last`` was sent
    since: float = -math.inf  # when the source last went from stopped to moving


class Arbiter:
    """Merges the motion commands of several sources into one stream (see module docstring).

    Thread-safe; ``send`` is the worker's (thread-safe, non-blocking) send.
    """

    def __init__(
        self,
        send: Callable[[Command], object],
        sources: tuple[str, ...] = SOURCES,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        """``clock`` decides what counts as refreshed; tests give one that only they advance."""
        self._send = send
        self.clock = clock
        self._lock = threading.RLock()
        self._state = {name: _SourceState() for name in sources}
        self._blocked: set[str] = set()
        self.forwarded = 0
        self.held_back = 0

    def sender(self, source: str) -> Callable[[Command], None]:
        if source not in self._state:
            raise ValueError(f"input source {source!r}: allowed {', '.join(self._state)}")
        return lambda command: self.submit(source, command)

    def _held(self, now: float) -> list[tuple[float, str]]:
        return sorted(
            (st.since, name)
            for name, st in self._state.items()
            if st.last is not None and now - st.t <= VELOCITY_TIMEOUT_S
        )

    def owner(self) -> str | None:
        """The source whose motion the worker is following, None when nothing is held."""
        with self._lock:
            held = self._held(self.clock())
            return held[-1][1] if held else None

    def submit(self, source: str, command: Command) -> None:
        with self._lock:
            now = self.clock()
            st = self._state[source]
            if isinstance(command, MOTION):
                if source in self._blocked:
                    self.held_back += 1
                    return
                if st.last is None or now - st.t > VELOCITY_TIMEOUT_S:
                    st.since = now
                st.last, st.t = command, now
                if self._held(now)[-1][1] == source:
                    self._forward(command)
                else:
                    self.held_back += 1
                return
            if isinstance(command, StopMotion):
                was_owner = self.owner() == source
                st.last = None
                held = self._held(now)
                if not held:
                    self._forward(command)
                elif was_owner:  # the next held source takes over at once
                    self._forward(self._state[held[-1][1]].last)
                return
            self._forward(command)

    def release(self, source: str) -> None:
        """Forget a source's motion without sending (after an emergency stop)."""
        with self._lock:
            self._state[source].last = None

    def block(self, source: str, blocked: bool = True) -> None:
        """Hold back (and forget) a source's motion until unblocked; stops are unaffected."""
        with self._lock:
            if blocked:
                self._blocked.add(source)
                self._state[source].last = None
            else:
                self._blocked.discard(source)

    def blocked(self, source: str) -> bool:
        return source in self._blocked

    def _forward(self, command: Command | None) -> None:
        if command is not None:
            self.forwarded += 1
            self._send(command)


class InputHub:
    """Keyboard and joystick mappers with shared section, mode and path recorder.

    ``on_action(source, action)`` is called for joystick button actions ("capture",
    "straighten", "select_*", "mode_next", "emergency_stop") from the poller thread: marshal it
    to the GUI thread. Feed :meth:`set_snapshot` with every new snapshot (atomic reference).
    """

    def __init__(
        self,
        config: Config,
        send: Callable[[Command], object],
        *,
        mappings: dict[str, Mapping] | None = None,
        model: ManipulatorModel | None = None,
        on_action: Callable[[str, str], None] | None = None,
        keyboard_dt: float = 0.04,
        joystick_dt: float = 0.01,
    ) -> None:
        self._lock = threading.RLock()
        self.config = config
        self.arbiter = Arbiter(send)
        self.mapping_errors: list[str] = []
        if mappings is None:
            mappings, self.mapping_errors = load_mappings()
        self._on_action = on_action
        self._snapshot: Snapshot | None = None
        self._straight = config.control.straight_kappa_per_mm
        model = model if model is not None else ManipulatorModel(config)
        self.recorder = PathRecorder()

        def mapper(
            mappings: dict[str, Mapping],
            source: str,
            dt: float,
            on_action: Callable[[str], None] | None = None,
        ) -> TeleopMapper:
            return TeleopMapper(
                mappings,
                config.control,
                self.arbiter.sender(source),
                on_action=on_action,
                configuration_provider=self.configuration,
                path_provider=self.commanded_configuration,
                model=model,
                recorder=self.recorder,
                dt=dt,
            )

        self.keyboard = mapper({"keyboard": KEYBOARD_MAPPING}, "keyboard", keyboard_dt)
        self.joystick = mapper(mappings, "joystick", joystick_dt, self._joystick_action)
        self.joystick_state = InputState.disconnected(0.0)
        self._poller: InputPoller | None = None

    # ----- shared state
    def set_snapshot(self, snapshot: Snapshot | None) -> None:
        self._snapshot = snapshot

    def commanded_configuration(self) -> np.ndarray | None:
        """Commanded configuration of the newest fresh snapshot (the follow-the-leader path)."""
        snap = self._snapshot
        if snap is None or time.perf_counter() - snap.t > STALE_SNAPSHOT_S:
            return None
        return np.asarray(snap.commanded, dtype=float)

    def configuration(self) -> np.ndarray | None:
        """Steering configuration of the newest fresh snapshot, None if none or stale."""
        snap = self._snapshot
        if snap is None or time.perf_counter() - snap.t > STALE_SNAPSHOT_S:
            return None
        return steering_configuration(snap.configuration, snap.commanded, self._straight)

    @property
    def section(self) -> int:
        return self.keyboard.section

    def set_section(self, section: int) -> None:
        if section not in (0, 1, 2):
            raise ValueError(f"section {section}: allowed 0 (proximal), 1 (middle), 2 (distal)")
        with self._lock:
            # A moving mapper re-targets on its next update (SetSectionVelocity stops the
            # other sections), exactly like a section button pressed while driving.
            self.keyboard.section = section
            self.joystick.section = section

    @property
    def mode(self) -> str:
        return self.keyboard.mode

    @property
    def modes(self) -> tuple[str, ...]:
        return MODES

    def set_mode(self, mode: str) -> None:
        """Both mappers to ``mode`` (each stops first); ValueError naming the allowed modes."""
        with self._lock:
            self.keyboard.set_mode(mode)
            self.joystick.set_mode(mode)

    @property
    def retraction_done(self) -> bool:
        return self.keyboard.retraction_done or self.joystick.retraction_done

    # ----- inputs
    def update_keyboard(self, state: InputState) -> TeleopOutput:
        with self._lock:
            return self.keyboard.update(state)

    def update_joystick(self, state: InputState) -> TeleopOutput:
        """The poller's sink. After :meth:`stop_all` the stick must pass through neutral
        before it moves the robot again, so a deflected stick never resumes by itself."""
        with self._lock:
            self.joystick_state = state
            out = self.joystick.update(state)
            if not out.moving and self.arbiter.blocked("joystick"):
                self.arbiter.block("joystick", False)
            return out

    def stop_all(self) -> None:
        """Stop now (focus loss, safe stop): latches the joystick until it is released."""
        with self._lock:
            self.arbiter.block("joystick")
            self.arbiter.release("keyboard")
            self.arbiter.submit("keyboard", StopMotion())

    def _joystick_action(self, action: str) -> None:
        # Runs inside update_joystick (lock held): keep the keyboard mapper in step.
        if action.startswith("select_"):
            self.set_section(self.joystick.section)
        elif action == "mode_next":
            self.keyboard.set_mode(self.joystick.mode)
        elif action == "emergency_stop":
            self.stop_all()
        if self._on_action is not None:
            self._on_action("joystick", action)

    # ----- joystick thread
    def start_joystick(self, factory: Callable[[], InputDevice], rate_hz: float = 100.0) -> None:
        if self._poller is not None:
            raise RuntimeError("joystick poller already running")
        self._poller = InputPoller(factory, self.update_joystick, rate_hz=rate_hz)
        self._poller.start()

    @property
    def poller_error(self) -> str | None:
        return None if self._poller is None else self._poller.error

    def stop_joystick(self, timeout: float = 1.0) -> None:
        poller, self._poller = self._poller, None
        if poller is not None:
            poller.stop(timeout)


def sdl_joystick() -> InputDevice:
    """The SDL joystick device (built inside the poller thread, as SDL requires)."""
    return open_joystick("sdl")
