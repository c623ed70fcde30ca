"""The 3-D view in the main window: its dock, the engine model it shows, the snapshot feed.

Kept out of ``main_window.py`` (two hook lines there): the window says which simulated scene the
camera shows and hands over snapshots; this picks the console-side engine model of that name
(``planning.engine_model.ConsoleEngine``) and draws. On hardware an engine-model file would be
given the same way (``set_engine_name``). When the worker's clearance guard reports (the
snapshot's ``clearance``), its margin sets the colours and its closest point is marked; the
per-point colours are still computed here (the snapshot carries per-section minima only).
"""

from __future__ import annotations

from PySide6.QtCore import Qt
from PySide6.QtWidgets import QDockWidget, QMainWindow

from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.planning.engine_model import ConsoleEngine
from ppcm_gui.widgets.view3d import View3D


class View3DDock(QDockWidget):
    def __init__(self, window: QMainWindow, config) -> None:
        super().__init__("3-D view", window)
        self.setObjectName("dock_view3d")
        self.model = ManipulatorModel(config)
        self.view = View3D(self.model, disk_radius_mm=0.5 * config.geometry.disk_outer_diameter_mm)
        self.setWidget(self.view)
        self._engine_name: str | None = None
        self.error = ""
        window.addDockWidget(Qt.DockWidgetArea.RightDockWidgetArea, self)

    def set_engine_name(self, name: str | None) -> None:
        """Show the engine model ``name`` (a built-in scene or a file), None for none."""
        if name == self._engine_name:
            return
        self._engine_name = name
        engine = None
        if name is not None:
            try:
                engine = ConsoleEngine.load(name)
                self.error = ""
            except Exception as exc:  # a bad engine file costs the engine, never the view
                self.error = f"engine model {name!r}: {exc}"
        self.view.set_engine(engine)

    def show_snapshot(self, snapshot, engine_name: str | None) -> None:
        if not self.isVisible():
            return
        self.set_engine_name(engine_name)
        guard = getattr(snapshot, "clearance", None)  # the worker's clearance guard (metal14)
        if guard is not None:
            self.view.margin_mm = guard.margin_mm  # colours on the guard's configured margin
            self.view.show_nearest(guard.point, guard.surface_point)
        else:
            self.view.show_nearest(None, None)
        self.view.show_state(snapshot.configuration, snapshot.commanded, snapshot.tip_pose)
