"""Render the pictures of ``docs/operator.md`` from the real window on a 1366x768 screen.

Run under Xvfb so the window is a real X11 window that fits a real screen size:

    QT_QPA_PLATFORM=xcb xvfb-run -a -s '-screen 0 1366x768x24' \\
        .venv/bin/python docs/tools/operator_shots.py docs

The console runs on the embedded simulator (turbine scene) and is driven through the same
bridge the keyboard uses: a bend of the distal section, then an emergency stop for
the banner. Pictures are PNGs (the whole window at 64 levels per channel), each < 300 KB. A loaded
machine can miss the 0.1 s station heartbeat (a real LINK_LOST safe stop), so the link timeout
is raised to 0.5 s for these pictures only, and ``PPCM_SHOT_NICE=-10`` (as root) raises the
control process's priority over the other work on the machine.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

PLAN = [(2, 0.004, 0.0)] * 10
SETTLE_TICKS = 25


def save(widget_or_pixmap, path: Path, rect=None) -> None:
    pix = widget_or_pixmap.grab(rect) if rect is not None else widget_or_pixmap.grab()
    import cv2
    import numpy as np

    from ppcm_gui.widgets.main_window import qimage_to_rgb

    rgb = qimage_to_rgb(pix.toImage())
    if rgb.shape[0] * rgb.shape[1] > 400_000:  # the whole window: 64 levels keep it < 300 KB
        rgb = (rgb & np.uint8(0xFC)) | np.uint8(0x02)
    if not cv2.imwrite(str(path), rgb[:, :, ::-1], [cv2.IMWRITE_PNG_COMPRESSION, 9]):
        raise OSError(f"cannot write {path}")
    print(f"{path}: {rgb.shape[1]}x{rgb.shape[0]}, {path.stat().st_size // 1024} KB")


def main(out_dir: str = "docs") -> int:
    from PySide6.QtCore import QRect, QTimer
    from PySide6.QtWidgets import QApplication

    from ppcm_gui.app import Console, ConsoleOptions
    from ppcm_gui.core import commands as cmd
    from ppcm_gui.core.config import load_config
    from ppcm_gui.widgets.theme import apply_theme

    out = Path(out_dir)
    app = QApplication([sys.argv[0]])
    apply_theme(app)
    tmp = Path(tempfile.mkdtemp(prefix="ppcm-operator-shots-"))
    config = load_config(use_user_file=False, overrides={"control": {"link_timeout_s": 0.5}})
    opts = ConsoleOptions(
        settings_path=tmp / "s.ini",
        capture_dir=tmp,
        camera="sim:turbine",
        child_nice=int(os.environ.get("PPCM_SHOT_NICE", "0")),
    )
    console = Console(config, opts)
    w = console.window
    w.show()
    state = {"i": 0, "rc": 0}

    def shots_moving() -> None:
        save(w, out / "operator-window.png")
        save(
            w,
            out / "operator-toolbar.png",
            QRect(0, 0, w.width(), w.mode_toolbar.geometry().bottom() + 2),
        )
        status = w.statusBar().geometry()
        save(w, out / "operator-status.png", status)
        for key, name in (("sections", "sections"), ("grippers", "grippers"), ("pad", "pad")):
            dock = w.docks[key]
            save(dock, out / f"operator-{name}.png")
        tens = w.docks["tensions"]
        save(tens, out / "operator-tensions.png")

    def step() -> None:
        i = state["i"]
        state["i"] += 1
        if i < len(PLAN):
            section, kappa_dot, phi_dot = PLAN[i]
            w.bridge.send(cmd.SetSectionVelocity(section, kappa_dot=kappa_dot, phi_dot=phi_dot))
        elif i == len(PLAN):
            w.bridge.send(cmd.StopMotion())
        elif i == len(PLAN) + SETTLE_TICKS:
            latched = w.bridge.latest.safe_stop if w.bridge.latest is not None else None
            if latched is not None:  # never document an unintended fault: run it again
                print(f"unintended safe stop, no pictures: {latched.detail}", file=sys.stderr)
                state["rc"] = 1
                timer.stop()
                w.close()
                app.quit()
                return
            shots_moving()
            w.emergency_stop()
        elif i == len(PLAN) + SETTLE_TICKS + 8:
            central = w.centralWidget()
            save(central, out / "operator-safe-stop.png")
            w.docks["inspection"].raise_()
        elif i == len(PLAN) + SETTLE_TICKS + 12:
            save(w.docks["inspection"], out / "operator-inspection.png")
            timer.stop()
            w.close()
            app.quit()

    timer = QTimer()
    timer.timeout.connect(step)
    QTimer.singleShot(3000, lambda: timer.start(100))
    app.exec()
    console.shutdown()
    return state["rc"]


if __name__ == "__main__":
    os.environ.setdefault("QT_QPA_PLATFORM", "xcb")
    sys.exit(main(*sys.argv[1:]))
