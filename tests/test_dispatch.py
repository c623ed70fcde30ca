"""The worker's command registry covers every command type, and only those."""

from __future__ import annotations

import typing

from ppcm_gui.control.dispatch import HANDLERS, MOTION
from ppcm_gui.core import commands as cmd


def test_every_command_type_has_exactly_one_handler():
    assert set(HANDLERS) == set(typing.get_args(cmd.Command))


def test_the_motion_commands_are_registered_commands():
    assert set(HANDLERS) >= MOTION
    assert cmd.StopMotion not in MOTION and cmd.EmergencyStop not in MOTION
