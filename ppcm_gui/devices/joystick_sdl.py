"""The first SDL2 game controller or joystick, through pygame-ce (imported only when chosen).

SDL runs with ``SDL_VIDEODRIVER=dummy`` (no window); both variables are set before pygame is
imported, which is what the prompt one needs.
"""

from __future__ import annotations

import os
import time

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import pygame

from ppcm_gui.devices.joystick import InputState


class SdlJoystickDevice:
    """The first SDL2 joystick/game controller, with hot-plug.

    Must be created and polled from one thread (SDL's event queue is per thread); the
    :class:`InputPoller` does both.
    """

    def __init__(self) -> None:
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
