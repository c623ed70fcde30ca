"""Input devices: SDL2 game controllers and joysticks (pygame-ce), and a scriptable fake.

A device only reports raw state (axes in [-1, 1], buttons, connection); turning that into robot
motion is :mod:`ppcm_gui.console.teleop`'s job, so every mapping works with every device (the
keyboard and the on-screen pad produce the same :class:`InputState`).

SDL runs with ``SDL_VIDEODRIVER=dummy`` (no window) and is polled from the
:class:`InputPoller` thread at 100 Hz or more, never from the GUI thread. A disconnect is reported
at once as a disconnected, all-zero state, so the mapper commands zero motion (no runaway).
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol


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


class SdlJoystickDevice:
    """The first SDL2 joystick/game controller, with hot-plug.

    Must be created and polled from one thread (SDL's event queue is per thread); the
    :class:`InputPoller` does both.
    """

    def __init__(self) -> None:
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        import pygame  # imported here: optional at run time, heavy at import

        self._pg = pygame
        pygame.display.init()  # the event queue needs the (dummy) video subsystem
        pygame.joystick.init()
        self._joystick = None
        self._open_first()

    def _open_first(self) -> None:
        pg = self._pg
        self._joystick = pg.joystick.Joystick(0) if pg.joystick.get_count() > 0 else None

    def poll(self) -> InputState:
        pg = self._pg
        now = time.perf_counter()
        for event in pg.event.get((pg.JOYDEVICEADDED, pg.JOYDEVICEREMOVED)):
            if event.type == pg.JOYDEVICEREMOVED:
                if (
                    self._joystick is not None
                    and event.instance_id == self._joystick.get_instance_id()
                ):
                    self._joystick = None
            elif self._joystick is None:
                self._open_first()
        pg.event.pump()
        js = self._joystick
        if js is None or not js.get_init():
            return InputState.disconnected(now)
        axes = tuple(max(-1.0, min(1.0, js.get_axis(i))) for i in range(js.get_numaxes()))
        buttons = tuple(bool(js.get_button(i)) for i in range(js.get_numbuttons()))
        return InputState(js.get_name(), True, axes, buttons, now)

    def close(self) -> None:
        self._pg.joystick.quit()


class InputPoller:
    """Polls one device at a fixed rate in its own thread and hands each state to ``sink``.

    ``factory`` builds the device inside the thread (SDL wants that); if it fails (no SDL, no
    device support), the poller reports disconnected states, so the console shows it and never
    moves. The sink must be quick and thread-safe (e.g. a mapper that queues worker commands).
    """

    def __init__(
        self,
        factory: Callable[[], InputDevice],
        sink: Callable[[InputState], None],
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
