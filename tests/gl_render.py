"""Render the 3-D view on a real GL context (run under Xvfb by tests/test_view3d_gl.py).

Usage: python tests/gl_render.py OUT_DIR [SCENE]. Writes frame.png, hidden.png (manipulator
hidden, same camera) and probe.json (projected pixels of the backbone and disk centres, the GL
renderer string, timings), so the test can check colours at the projections.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np


def main() -> int:
    out = Path(sys.argv[1])
    scene = sys.argv[2] if len(sys.argv) > 2 else "turbine"
    from OpenGL import GL
    from PySide6.QtWidgets import QApplication

    from ppcm_gui.control.kinematics import ManipulatorModel
    from ppcm_gui.planning.engine_model import ConsoleEngine
    from ppcm_gui.widgets import theme
    from ppcm_gui.widgets.view3d import View3D

    app = QApplication([])
    theme.configure_pyqtgraph()
    model = ManipulatorModel()
    view = View3D(model)
    if not view.available:
        print(json.dumps({"unavailable": view.reason}))
        return 3
    view.resize(640, 480)
    view.show()
    engine = ConsoleEngine.load(scene) if scene != "none" else None
    view.set_engine(engine)
    C = np.array(
        [[0.0, 0.0, 90.0], [0.0, 0.0, 70.0], [0.0, 0.0, 110.0]]
    )  # x14: into the hub (new port)
    view.show_state(C, C * [1.1, 1.0, 1.0], model.tip_pose(C))
    tip = model.tip_pose(C)[:3, 3]
    view.look_at(model.backbone_points(C)[1, -1], 240.0)
    for _ in range(5):
        app.processEvents()
    view.view.makeCurrent()
    renderer = GL.glGetString(GL.GL_RENDERER).decode()
    frame = view.view.grabFramebuffer()
    frame.save(str(out / "frame.png"))
    times = []
    for k in range(20):  # update + render, as a snapshot does
        C2 = C.copy()
        C2[2, 0] = 0.004 + 0.0002 * k
        t0 = time.perf_counter()
        view.show_state(C2, C, model.tip_pose(C2))
        view.view.grabFramebuffer()
        times.append(time.perf_counter() - t0)
    view.show_state(C, C * [1.1, 1.0, 1.0], model.tip_pose(C))
    grab = view.view.grabFramebuffer()
    grab.save(str(out / "frame.png"))
    disks = np.concatenate(model.disk_frames(C))[:, :3, 3]
    probe = {
        "renderer": renderer,
        "size": [view.view.width(), view.view.height()],
        "disk_px": view.project(disks).tolist(),
        "tip_px": view.project(tip[None])[0].tolist(),
        "disk_gaps": (
            engine.point_clearance(disks, view.radius_mm).tolist() if engine is not None else None
        ),
        "margin_mm": view.margin_mm,
        "frame_ms_median": 1e3 * float(np.median(times)),
        "update_ms": view.last_update_ms,
    }
    for item in (view._backbone, view._disks, view._ghost, view._frame, view._frustum):
        item.setVisible(False)
    app.processEvents()
    view.view.grabFramebuffer().save(str(out / "hidden.png"))
    (out / "probe.json").write_text(json.dumps(probe))
    print(json.dumps(probe))
    return 0


if __name__ == "__main__":
    sys.exit(main())
