"""Render the README screenshot: the console on the simulator after a short scripted bend.

Run: ``.venv/bin/python docs/tools/screenshot.py docs/screenshot.png [sim:turbine]``
(offscreen; the console's own ``--screenshot`` renders without motion).
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

# (section, kappa_dot [1/(mm s)], phi_dot [rad/s]) every 0.1 s
PLAN = [(1, 0.004, 0.0)] * 20 + [(2, 0.006, 0.0)] * 25 + [(2, 0.0, 0.5)] * 10
SETTLE_TICKS = 40


def main(out: str, camera: str = "sim:turbine") -> None:
    from PySide6.QtCore import QTimer
    from PySide6.QtWidgets import QApplication

    from ppcm_gui.app import Console, ConsoleOptions
    from ppcm_gui.core import commands as cmd
    from ppcm_gui.core.config import load_config
    from ppcm_gui.widgets.theme import apply_theme

    app = QApplication([])
    apply_theme(app)
    tmp = Path(tempfile.mkdtemp(prefix="ppcm-shot-"))
    opts = ConsoleOptions(settings_path=tmp / "s.ini", capture_dir=tmp, camera=camera)
    console = Console(load_config(use_user_file=False), opts)
    window = console.window
    window.resize(1600, 1200)
    window.show()
    tick = {"i": 0}

    def step() -> None:
        i = tick["i"]
        tick["i"] += 1
        if i < len(PLAN):
            section, kappa_dot, phi_dot = PLAN[i]
            window.bridge.send(
                cmd.SetSectionVelocity(section, kappa_dot=kappa_dot, phi_dot=phi_dot)
            )
        elif i == len(PLAN):
            window.bridge.send(cmd.StopMotion())
        elif i > len(PLAN) + SETTLE_TICKS:
            window.grab().save(out)
            timer.stop()
            window.close()
            app.quit()

    timer = QTimer()
    timer.timeout.connect(step)
    QTimer.singleShot(2500, lambda: timer.start(100))
    app.exec()
    console.shutdown()


if __name__ == "__main__":
    main(*sys.argv[1:])
