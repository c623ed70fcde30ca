"""Screenshot of measure mode on the simulator (docs/measure_mode.png): the real console, the
embedded simulator and its endoscope; the robot bends towards a first-stage blade, measure mode
marks two points on it, takes view B and shows the length in mm.

    QT_QPA_PLATFORM=offscreen .venv/bin/python benchmarks/measure_mode_screenshot.py [out.png]
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")


def main() -> int:
    from PySide6.QtCore import QTimer
    from PySide6.QtWidgets import QApplication

    from ppcm_gui.app.console import Console
    from ppcm_gui.app.options import ConsoleOptions
    from ppcm_gui.core import commands as cmd
    from ppcm_gui.core.config import load_config
    from ppcm_gui.measurement.acquisition import reached
    from ppcm_gui.widgets.theme import apply_theme

    out = Path(sys.argv[1] if len(sys.argv) > 1 else "docs/measure_mode.png")
    app = QApplication.instance() or QApplication([sys.argv[0]])
    apply_theme(app)
    config = load_config(use_user_file=False)
    tmp = Path(tempfile.mkdtemp(prefix="ppcm_measure_shot_"))
    console = Console(
        config,
        ConsoleOptions(
            camera="sim:compressor",
            settings_path=tmp / "settings.ini",
            capture_dir=tmp / "captures",
            in_process=True,
        ),
    )
    w = console.window
    w.resize(1600, 1000)
    w.show()
    s = [sec.s_min_mm for sec in config.sections]
    goal = np.array([[0.002, np.pi / 2, s[0]], [0.003, np.pi / 2, s[1]], [0.006, np.pi / 2, s[2]]])
    state = {"step": "connect", "t": time.perf_counter(), "rc": 1}

    def step() -> None:
        snap = w.bridge.latest
        now = time.perf_counter()
        if now - state["t"] > 90:
            print("timed out in", state["step"], file=sys.stderr)
            app.quit()
            return
        if state["step"] == "connect" and snap is not None and w.camera.latest() is not None:
            w.bridge.send(cmd.GoToConfiguration(tuple(map(tuple, goal))))
            state["step"] = "bend"
        elif state["step"] == "bend" and snap is not None and reached(snap.commanded, goal):
            state["step"], state["t_reached"] = "wait", now
        elif state["step"] == "wait" and now - state["t_reached"] > 2.0:
            w.measure.enter()
            w.measure.panel.kind.setCurrentText("length")
            w.measure.panel.baseline.setValue(float(os.environ.get("BASELINE_MM", "4.0")))
            for uv in ((200.0, 300.0), (290.0, 400.0)):
                w.measure._clicked(*uv)
            if not w.measure.take_view_b():
                print("take view B refused:", w.measure.panel.status.text(), file=sys.stderr)
                app.quit()
                return
            state["step"] = "measuring"
        elif state["step"] == "measuring" and not w.measure.acquisition.busy:
            state["step"], state["t_done"] = "shoot", now
        elif state["step"] == "shoot" and now - state["t_done"] > 0.5:
            w.measure.dock.raise_()
            ok = w.grab().save(str(out))
            print("result:", w.measure.panel.result.text())
            print("status:", w.measure.panel.status.text())
            print("saved" if ok else "NOT saved", out)
            state["rc"] = 0 if ok else 1
            app.quit()

    timer = QTimer()
    timer.timeout.connect(step)
    timer.start(50)
    app.exec()
    console.shutdown()
    return int(state["rc"])


if __name__ == "__main__":
    sys.exit(main())
