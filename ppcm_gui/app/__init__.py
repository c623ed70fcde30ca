"""The operator console application (the only package besides ``widgets`` that imports Qt).

One job a module: :mod:`.options` (command line), :mod:`.session` (station and control worker,
the simulator's fault menu), :mod:`.console` (wiring: bridge, camera service, window, event
log), :mod:`.run` (``main``: the Qt application and its lifetime). Qt is imported lazily, so
``--headless`` and ``--help`` never load it.
"""

from ppcm_gui.app.console import Console, _settings
from ppcm_gui.app.options import ConsoleOptions, build_parser
from ppcm_gui.app.run import camera_problem, main
from ppcm_gui.app.session import Session, connect_failure_text, fault_actions

__all__ = [
    "Console",
    "ConsoleOptions",
    "Session",
    "_settings",
    "build_parser",
    "camera_problem",
    "connect_failure_text",
    "fault_actions",
    "main",
]
