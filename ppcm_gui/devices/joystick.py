"""Input devices: their registry, the poller thread and a scriptable fake.

A device only reports raw state (axes in [-1, 1], buttons, connection); turning that into robot
motion is :mod:`ppcm_gui.console.teleop`'s job, so every mapping works with every device (the
keyboard and the on-screen pad produce the same :class:`InputState`).

The kinds are named in :data:`JOYSTICKS` and imported only when chosen: SDL2 game controllers
and joysticks (``joystick_sdl.py``, pygame-ce) and the fake. A device is polled from the
:class:`InputPoller` thread at 100 Hz or more, never from the GUI thread. A disconnect is reported
at once as a disconnected, all-zero state, so the mapper commands zero motion (no runaway).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, cast

from ppcm_gui.core.registry import LazyRegistry


@dataclass(frozen=True, slots=True)
class InputState:
    """One reading of an input device."""

    device: str  # human name, "" when nothing is connected
    connected: bool
    axes: tuple[float, ...] = ()  # each in [-1, 1]
    buttons: tuple[bool, ...] = ()
    t: float = 0.0  # time.perf_counter() of the reading

    @staticmethod
    def disconnected(t: float, device: str = "") -> InputState:
        return InputState(device=device, connected=False, t=t)


class InputDevice(Protocol):
    """Anything that can be polled for an :class:`InputState` without blocking."""

    def poll(self) -> InputState: ...

    def close(self) -> None: ...


class FakeInputDevice:
    """A device whose state tests (or the on-screen pad) set directly; thread-safe."""

    def __init__(self, name: str = "fake joystick", n_axes: int = 4, n_buttons: int = 12) -> None:
        self._lock = threading.Lock()
        self._name = name
        self._axes = [0.0] * n_axes
        self._buttons = [False] * n_buttons
        self._connected = True
        self.polls = 0

    def set_axis(self, index: int, value: float) -> None:
        with self._lock:
            self._axes[index] = max(-1.0, min(1.0, float(value)))

    def set_button(self, index: int, pressed: bool) -> None:
        with self._lock:
            self._buttons[index] = bool(pressed)

    def set_connected(self, connected: bool) -> None:
        with self._lock:
            self._connected = connected

    def poll(self) -> InputState:
        now = time.perf_counter()
        with self._lock:
            self.polls += 1
            if not self._connected:
                return InputState.disconnected(now, self._name)
            return InputState(self._name, True, tuple(self._axes), tuple(self._buttons), now)

    def close(self) -> None:
        self.set_connected(False)


#: Joystick kind -> its device class, imported when first chosen (pygame only for "sdl").
JOYSTICKS = LazyRegistry(
    "joystick kind",
    {
        "sdl": "ppcm_gui.devices.joystick_sdl:SdlJoystickDevice",
        "fake": "ppcm_gui.devices.joystick:FakeInputDevice",
    },
)


def open_joystick(kind: str = "sdl") -> InputDevice:
    """A new device of ``kind``; an unknown kind is a ValueError naming the allowed ones.

    Call it in the thread that will poll the device (SDL's event queue is per thread).
    """
    try:
        device_class = JOYSTICKS.load(kind)
    except KeyError:
        allowed = ", ".join(JOYSTICKS.names())
        raise ValueError(f"joystick kind {kind!r}: unknown, allowed: {allowed}") from None
    return cast(InputDevice, device_class())


class InputPoller:
    """Polls one device at a fixed rate in its own thread and hands each state to ``sink``.

    ``factory`` builds the device inside the thread (SDL wants that); if it fails (no SDL, no
    device support), the poller reports disconnected states, so the console shows it and never
    moves. The sink must be quick and thread-safe (e.g. a mapper that queues worker commands).
    """

    def __init__(
        self,
        factory: Callable[[], InputDevice],
        sink: Callable[[InputState], object],
        *,
        rate_hz: float = 100.0,
    ) -> None:
        if not 1.0 <= rate_hz <= 2000.0:
            raise ValueError(f"rate_hz = {rate_hz}: out of range, allowed [1, 2000]")
        self._factory = factory
        self._sink = sink
        self._period = 1.0 / rate_hz
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="input-poller", daemon=True)
        self.error: str | None = None

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 1.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)

    def is_alive(self) -> bool:
        return self._thread.is_alive()

    def _run(self) -> None:
        try:
            device = self._factory()
        except Exception as exc:  # no SDL or no joystick support: report, never move
            self.error = f"input device unavailable: {exc}"
            device = None
        deadline = time.perf_counter()
        try:
            while not self._stop.is_set():
                if device is None:
                    state = InputState.disconnected(time.perf_counter())
                else:
                    try:
                        state = device.poll()
                    except Exception as exc:  # a driver hiccup is a disconnect, not a crash
                        self.error = f"input device error: {exc}"
                        state = InputState.disconnected(time.perf_counter())
                self._sink(state)
                deadline += self._period
                delay = deadline - time.perf_counter()
                if delay > 0:
                    self._stop.wait(delay)
                else:
                    deadline = time.perf_counter()
        finally:
            self._sink(InputState.disconnected(time.perf_counter()))
            if device is not None:
                device.close()
