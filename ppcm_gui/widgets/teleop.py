"""Teleoperation: input devices produce a demand, the driver turns it into velocity commands.

A :class:`DemandSource` reports a normalised demand (kappa, phi, s in [-1, 1]); keyboard, the
on-screen pad and a mapped joystick are all demand sources (a raw joystick, the thing polled for
an ``InputState``, is ``devices.joystick.InputDevice``). Rate limits are the console's
:class:`~ppcm_gui.console.rates.RateLimits`. :class:`TeleopDriver` polls them at
25 Hz, scales by the configured rate limits and the speed setting, and sends
``SetSectionVelocity`` while a demand is held (the worker's dead-man needs a refresh within
0.25 s) and ``StopMotion`` the moment it ends.

With an :class:`~ppcm_gui.console.input_hub.InputHub` the demand goes through the hub's keyboard
mapper instead, so the keys drive the current mode (section, camera, platform, retract) and share
the section, the path recorder and the arbitration with the joystick.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from PySide6.QtCore import QObject, Qt, QTimer, Signal

from ppcm_gui.console.input_hub import InputHub, keyboard_state
from ppcm_gui.console.rates import RateLimits
from ppcm_gui.core.commands import Command, SetSectionVelocity, StopMotion

REFRESH_HZ = 25.0
ACTIONS = ("kappa+", "kappa-", "phi+", "phi-", "s+", "s-")
K = Qt.Key
KEY_ACTIONS = {
    K.Key_W: "kappa+",
    K.Key_Up: "kappa+",
    K.Key_S: "kappa-",
    K.Key_Down: "kappa-",
    K.Key_D: "phi+",
    K.Key_Right: "phi+",
    K.Key_A: "phi-",
    K.Key_Left: "phi-",
    K.Key_Q: "s+",
    K.Key_PageUp: "s+",
    K.Key_E: "s-",
    K.Key_PageDown: "s-",
}
KEY_SECTIONS = {K.Key_1: 0, K.Key_2: 1, K.Key_3: 2}


@dataclass(frozen=True, slots=True)
class Demand:
    """Normalised operator demand, each axis in [-1, 1]."""

    kappa: float = 0.0
    phi: float = 0.0
    s: float = 0.0

    def is_zero(self) -> bool:
        return self.kappa == 0.0 and self.phi == 0.0 and self.s == 0.0


@runtime_checkable
class DemandSource(Protocol):
    """What the driver polls: a normalised demand, and a way to let go of it."""

    name: str

    def demand(self) -> Demand:
        """Current demand; polled at the refresh rate."""

    def release_all(self) -> None:
        """Forget every held input (focus loss, safe stop)."""


class HeldActions:
    """Press-and-hold input (keys, pad buttons): opposite actions cancel."""

    def __init__(self, name: str) -> None:
        self.name = name
        self._held: set[str] = set()

    def press(self, action: str) -> None:
        if action not in ACTIONS:
            raise ValueError(f"teleop action {action!r}: allowed {', '.join(ACTIONS)}")
        self._held.add(action)

    def release(self, action: str) -> None:
        self._held.discard(action)

    def release_all(self) -> None:
        self._held.clear()

    @property
    def held(self) -> frozenset[str]:
        return frozenset(self._held)

    def demand(self) -> Demand:
        h = self._held

        def axis(name: str) -> float:
            return float((f"{name}+" in h) - (f"{name}-" in h))

        return Demand(axis("kappa"), axis("phi"), axis("s"))


class MappedJoystickInput:
    """A joystick as a :class:`DemandSource`: its newest ``InputState`` (polled off the GUI
    thread by ``devices.joystick.InputPoller``) shaped by a ``control.teleop.Mapping``.

    After :meth:`release_all` (focus loss, safe stop) the stick must pass through neutral before
    it moves the robot again, so a deflected stick never resumes motion by itself.
    """

    def __init__(self, latest_state: Callable[[], object | None], mapping, name: str = "joystick"):
        self.name = name
        self.mapping = mapping
        self._latest = latest_state
        self._latched = False

    def _raw(self) -> Demand:
        from ppcm_gui.console.mapping import AXIS_ROLES

        state = self._latest()
        if state is None or not state.connected:
            return Demand()
        m = self.mapping
        if m.deadman_button is not None and not (
            m.deadman_button < len(state.buttons) and state.buttons[m.deadman_button]
        ):
            return Demand()
        values = []
        for role in AXIS_ROLES:
            ax = m.axes.get(role)
            ok = ax is not None and ax.axis < len(state.axes)
            values.append(ax.shape(state.axes[ax.axis]) if ok else 0.0)
        return Demand(*values)

    def demand(self) -> Demand:
        raw = self._raw()
        if self._latched:
            if not raw.is_zero():
                return Demand()
            self._latched = False
        return raw

    def release_all(self) -> None:
        self._latched = True


def velocity_command(section: int, demand: Demand, limits: RateLimits, speed: float):
    """The SetSectionVelocity for a demand (axes clipped to [-1, 1], speed in (0, 1])."""
    if section not in (0, 1, 2):
        raise ValueError(f"section {section}: allowed 0 (proximal), 1 (middle), 2 (distal)")
    if not 0.0 < speed <= 1.0:
        raise ValueError(f"teleop speed {speed}: allowed (0, 1]")

    def clip(v: float) -> float:
        return max(-1.0, min(1.0, v))

    return SetSectionVelocity(
        section=section,
        kappa_dot=clip(demand.kappa) * limits.kappa * speed,
        phi_dot=clip(demand.phi) * limits.phi * speed,
        s_dot=clip(demand.s) * limits.s * speed,
    )


def combine(demands: list[Demand]) -> Demand:
    """Sum of the devices' demands, clipped: two inputs never exceed the limit."""

    def total(values: list[float]) -> float:
        return max(-1.0, min(1.0, sum(values)))

    return Demand(
        total([d.kappa for d in demands]),
        total([d.phi for d in demands]),
        total([d.s for d in demands]),
    )


class TeleopDriver(QObject):
    """Polls input devices and sends velocity / stop commands through ``send``."""

    motionChanged = Signal(bool)  # True while a demand is being sent
    sectionChanged = Signal(int)

    def __init__(
        self,
        send: Callable[[Command], object],
        limits: RateLimits,
        parent: QObject | None = None,
        *,
        hub: InputHub | None = None,
    ) -> None:
        super().__init__(parent)
        self._send = send
        self.hub = hub  # None: section mode only, direct sends (no joystick)
        self.limits = limits
        self.devices: list[DemandSource] = []
        self._section = 2
        self._speed = 0.5
        self._moving = False
        self._last: SetSectionVelocity | None = None
        self._timer = QTimer(self)
        self._timer.setInterval(int(1000 / REFRESH_HZ))
        self._timer.timeout.connect(self.update)
        self._timer.start()

    def add_device(self, device: DemandSource) -> None:
        self.devices.append(device)

    @property
    def section(self) -> int:
        return self._section

    def set_section(self, section: int) -> None:
        if section not in (0, 1, 2):
            raise ValueError(f"section {section}: allowed 0 (proximal), 1 (middle), 2 (distal)")
        if self.hub is not None:
            self.hub.set_section(section)
        if section != self._section:
            self._section = section
            self.sectionChanged.emit(section)
            self.update()

    @property
    def speed(self) -> float:
        return self._speed

    def set_speed(self, speed: float) -> None:
        if not 0.0 < speed <= 1.0:
            raise ValueError(f"teleop speed {speed}: allowed (0, 1]")
        self._speed = float(speed)

    @property
    def moving(self) -> bool:
        return self._moving

    def update(self) -> None:
        """Poll now: called by the timer and on every press/release for zero latency."""
        demand = combine([d.demand() for d in self.devices])
        if self.hub is not None:
            self._update_hub(demand)
            return
        if demand.is_zero():
            if self._moving:
                self._moving = False
                self._last = None
                self._send(StopMotion())
                self.motionChanged.emit(False)
            return
        cmd = velocity_command(self._section, demand, self.limits, self._speed)
        self._send(cmd)
        self._last = cmd
        if not self._moving:
            self._moving = True
            self.motionChanged.emit(True)

    def _update_hub(self, demand: Demand) -> None:
        out = self.hub.update_keyboard(
            keyboard_state(demand.kappa, demand.phi, demand.s, self._speed)
        )
        if out.moving != self._moving:
            self._moving = out.moving
            self.motionChanged.emit(out.moving)

    def stop_all(self) -> None:
        """Release every device and stop now (focus loss, emergency stop, close); a held
        joystick must return to neutral before it moves the robot again."""
        for d in self.devices:
            d.release_all()
        if self.hub is not None:
            self.hub.stop_all()
        self.update()

    def shutdown(self) -> None:
        self._timer.stop()
        self.stop_all()
