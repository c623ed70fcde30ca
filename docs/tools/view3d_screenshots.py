"""Screenshots of the 3-D view for docs/ (needs a GL display: run under xvfb-run).

    for n in view3d-turbine.png view3d-plan.png; do QT_QPA_PLATFORM=xcb xvfb-run -a \
        -s "-screen 0 1280x1024x24" .venv/bin/python docs/tools/view3d_screenshots.py docs $n; done

Writes view3d-turbine.png (the shipped turbine, robot at the port with the planned crossing)
and view3d-plan.png (the planner's test engine: a planned path shown for approval).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests"))


def main() -> int:
    out = Path(sys.argv[1])
    from planning_engines import open_engine
    from PySide6.QtWidgets import QApplication

    from ppcm_gui.control.kinematics import ManipulatorModel
    from ppcm_gui.planning.engine_model import ConsoleEngine
    from ppcm_gui.planning.planner import Planner
    from ppcm_gui.planning.views import ViewTarget
    from ppcm_gui.widgets import theme
    from ppcm_gui.widgets.view3d import View3D

    app = QApplication([])
    theme.configure_pyqtgraph()
    model = ManipulatorModel()
    start = np.array([[0.0, 0.0, 38.0], [0.0, 0.0, 44.0], [0.0, 0.0, 78.0]])
    shots = [
        ("view3d-turbine.png", ConsoleEngine.load("turbine"), ViewTarget(2, 26, "aft", 0.8), 0.5),
        ("view3d-plan.png", open_engine(), ViewTarget(0, 22, "aft", 0.3), 1.0),
    ]
    pick = (
        sys.argv[2] if len(sys.argv) > 2 else None
    )  # one per process: GL programs are per context
    for name, engine, target, margin in shots:
        if pick is not None and pick != name:
            continue
        view = View3D(model, margin_mm=margin)
        view.resize(900, 640)
        view.show()
        view.set_engine(engine)
        plan = Planner(engine, model, margin_mm=margin).plan(target, start, budget_s=30)
        view.show_state(start, plan.goal, model.tip_pose(start))
        view.show_plan(plan.tip_path)
        view.look_at(model.tip_pose(start)[:3, 3], 260.0)
        view.view.setCameraPosition(elevation=22, azimuth=-70)
        for _ in range(5):
            app.processEvents()
        view.view.grabFramebuffer().save(str(out / name))
        print(name, plan.phases, round(plan.min_clearance_mm, 2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
