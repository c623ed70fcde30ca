"""The 3-D view in the main window: its dock, the engine model, assisted insertion controls.

Kept out of ``main_window.py`` (two hook lines there): the window says which simulated scene the
camera shows and hands over snapshots; this picks the console-side engine model of that name
(``planning.engine_model.ConsoleEngine``) and draws. On hardware an engine-model file would be
given the same way (``set_engine_name``). When the worker's clearance guard reports (the
snapshot's ``clearance``), its margin sets the colours and its closest point is marked; the
per-point colours are still computed here (the snapshot carries per-section minima only).

Assisted insertion: choose a view (stage, blade, side), *Plan* shows the planned tip path and
the goal shape as the ghost for approval, *Drive* hands the plan to the executor (worker
commands only: GoToConfiguration per waypoint), *Pause*, *Take over* (stop, the operator has the
robot) and *Retract* (back along the same waypoints) at any time. Planning runs in a background
job (``planning/job.py``): the dock shows "planning..." and collects the outcome from its own
timer, so the console never blocks; a new *Plan* supersedes (cancels and drops) a pending one.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtWidgets import (
    QComboBox,
    QDockWidget,
    QHBoxLayout,
    QLabel,
    QMainWindow,
    QPushButton,
    QSpinBox,
    QVBoxLayout,
    QWidget,
)

from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.planning.engine_model import ConsoleEngine
from ppcm_gui.planning.executor import PlanExecutor, State
from ppcm_gui.planning.job import PlannerLike, PlanningSlot, PlanOutcome
from ppcm_gui.planning.planner import Planner
from ppcm_gui.planning.views import SIDES, ViewTarget
from ppcm_gui.widgets.view3d import View3D

PLAN_MARGIN_MM = 0.5  # per side of the disks: the shipped rows' passage gaps allow ~0.7 mm


POLL_MS = 50  # how often the dock looks for a finished planning job
# The planner's search ends by itself (fixed rounds) in < 2 s on a quiet machine; its budget only
# cuts it short. Off the GUI thread a cut buys nothing, and at load ~8 the 1.8 s default refused
# views the full search plans (docs/performance.md, p14), so the console allows more.
PLAN_BUDGET_S = 6.0


class View3DDock(QDockWidget):
    planned = Signal(object)  # PlanOutcome of the current request (never a superseded one)

    def __init__(
        self, window: QMainWindow, config, send: Callable[[object], None] | None = None
    ) -> None:
        super().__init__("3-D view", window)
        self.setObjectName("dock_view3d")
        self.model = ManipulatorModel(config)
        self.disk_mm = config.geometry.disk_outer_diameter_mm
        self.view = View3D(self.model, disk_radius_mm=0.5 * self.disk_mm)
        self.send = send
        self.plan = None
        self.executor: PlanExecutor | None = None
        self._latest = None
        self._engine_name: str | None = None
        self.error = ""
        self.planner_factory: Callable[..., PlannerLike] = Planner  # tests put a slow planner here
        self.planning = PlanningSlot()
        self._poll = QTimer(self)
        self._poll.setInterval(POLL_MS)
        self._poll.timeout.connect(self._collect)
        body = QWidget()
        col = QVBoxLayout(body)
        col.setContentsMargins(0, 0, 0, 0)
        col.addWidget(self.view, 1)
        row = QHBoxLayout()
        self.stage, self.blade = QSpinBox(), QSpinBox()
        self.stage.setPrefix("stage ")
        self.blade.setPrefix("blade ")
        self.blade.setMaximum(499)
        self.side = QComboBox()
        self.side.addItems(SIDES)
        row.addWidget(self.stage)
        row.addWidget(self.blade)
        row.addWidget(self.side)
        self.buttons = {}
        for name, slot in (
            ("Plan", self.plan_view),
            ("Drive", self.drive),
            ("Pause", self.pause),
            ("Take over", self.take_over),
            ("Retract", self.retract),
        ):
            b = QPushButton(name)
            b.clicked.connect(slot)
            row.addWidget(b)
            self.buttons[name] = b
        col.addLayout(row)
        self.status = QLabel("choose a view, then Plan")
        self.status.setWordWrap(True)
        col.addWidget(self.status)
        self.setWidget(body)
        window.addDockWidget(Qt.DockWidgetArea.RightDockWidgetArea, self)

    # ------------------------------------------------------------------ engine and snapshots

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
        if engine is not None:
            self.stage.setMaximum(len(engine.stages) - 1)

    def show_snapshot(self, snapshot, engine_name: str | None) -> None:
        self._latest = snapshot
        if self.executor is not None and self.send is not None:
            for c in self.executor.update(snapshot):  # runs whether or not the dock is shown
                self.send(c)
            if self.executor.state in (State.DONE, State.RETRACTED, State.FAILED):
                self.status.setText(f"{self.executor.state.value} {self.executor.failure}")
        self.set_engine_name(engine_name)
        if not self.isVisible():
            return
        guard = getattr(snapshot, "clearance", None)  # the worker's clearance guard (metal14)
        if guard is not None:
            self.view.margin_mm = guard.margin_mm  # colours on the guard's configured margin
            self.view.show_nearest(guard.point, guard.surface_point)
        else:
            self.view.show_nearest(None, None)
        ghost = snapshot.commanded if self.plan is None else self.plan.goal
        self.view.show_state(snapshot.configuration, ghost, snapshot.tip_pose)

    # ------------------------------------------------------------------ assisted insertion

    def plan_view(self) -> None:
        """Start planning the chosen view in the background (supersedes a pending request)."""
        engine = self.view.engine
        if engine is None or self._latest is None:
            self.status.setText("no engine model or no snapshot yet: nothing to plan in")
            return
        target = ViewTarget(self.stage.value(), self.blade.value(), self.side.currentText())
        planner = self.planner_factory(
            engine, self.model, margin_mm=PLAN_MARGIN_MM, disk_mm=self.disk_mm
        )
        self.plan = None
        self.executor = None
        self.view.show_plan(None)
        self.planning.submit(
            planner, target, np.asarray(self._latest.commanded), budget_s=PLAN_BUDGET_S
        )
        self._poll.start()
        self.status.setText(f"planning... stage {target.stage} blade {target.blade} {target.side}")

    def _collect(self) -> None:
        outcome = self.planning.poll()
        if outcome is None:
            return
        self._poll.stop()
        self._show_outcome(outcome)
        self.planned.emit(outcome)

    def _show_outcome(self, outcome: PlanOutcome) -> None:
        if outcome.plan is None:
            self.plan = None
            self.view.show_plan(None)
            self.status.setText(outcome.refusal)
            return
        self.plan = outcome.plan
        self.view.show_plan(self.plan.tip_path)
        self.status.setText(
            f"{self.plan.view}: {len(self.plan.waypoints)} waypoints, min clearance "
            f"{self.plan.min_clearance_mm:.2f} mm, planned in {self.plan.plan_time_s:.2f} s; "
            "Drive to approve"
        )

    def drive(self) -> None:
        if self.planning.busy:
            self.status.setText("still planning: wait for the plan, then Drive")
            return
        if self.plan is None:
            self.status.setText("plan a view first")
            return
        if self.executor is None or self.executor.state is State.MANUAL:
            self.executor = PlanExecutor(self.plan)
        try:
            if self.executor.state is State.PAUSED:
                self.executor.resume()
            else:
                self.executor.start()
        except ValueError as exc:
            self.status.setText(str(exc))
            return
        self.status.setText(f"driving: {self.plan.view}")

    def _stop_with(self, action: str) -> None:
        if self.executor is None:
            return
        cmds = self.executor.pause() if action == "pause" else self.executor.take_over()
        for c in cmds:
            if self.send is not None:
                self.send(c)
        self.status.setText(f"{self.executor.state.value} at waypoint {self.executor.index}")

    def pause(self) -> None:
        self._stop_with("pause")

    def take_over(self) -> None:
        self._stop_with("take over")

    def retract(self) -> None:
        if self.executor is None:
            return
        try:
            self.executor.retract()
        except ValueError as exc:
            self.status.setText(str(exc))
            return
        self.status.setText("retracting along the plan")
