"""Grippers panel: jaws a-d, gripper d's area and ballscrew position, pressure, Table I status."""

from __future__ import annotations

from PySide6.QtGui import QColor
from PySide6.QtWidgets import QGridLayout, QLabel, QVBoxLayout, QWidget

from ppcm_gui.core.station import GripperState
from ppcm_gui.widgets import theme
from ppcm_gui.widgets.sections import RangeBar

_GRIPPER_STYLE = {
    GripperState.OPEN: (f"color: {theme.TEXT};", "OPEN"),
    GripperState.CLOSED: (f"color: {theme.BACKGROUND}; background: {theme.TEXT_DIM};", "CLOSED"),
    GripperState.MOVING: (f"color: {theme.BACKGROUND}; background: {theme.ACCENT};", "MOVING"),
    GripperState.FAULT: (f"color: white; background: {theme.DANGER};", "FAULT"),
}
_TUBE_STYLE = {
    "Controllable": f"color: {theme.ACCENT}; font-weight: bold;",
    "Movable": f"color: {theme.TEXT};",
    "Fixed": f"color: {theme.TEXT_DIM};",
}
AREAS = {0: "between areas", 1: "area I", 2: "area II", 3: "area III"}


class GrippersPanel(QWidget):
    def __init__(self, config, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        drive = config.drive
        self.min_hold_mpa = drive.min_hold_pressure_mpa
        grid = QGridLayout()
        grid.setHorizontalSpacing(8)
        self.jaws: list[QLabel] = []
        holds = ("tube 1 (proximal)", "tube 2 (middle)", "tube 3 (distal)", "ballscrew carriage")
        for i, name in enumerate("abcd"):
            grid.addWidget(QLabel(f"Gripper {name}"), i, 0)
            jaw = QLabel("—")
            jaw.setMinimumWidth(84)
            jaw.setToolTip(f"gripper {name}: {holds[i]}")
            self.jaws.append(jaw)
            grid.addWidget(jaw, i, 1)
            grid.addWidget(QLabel(holds[i]), i, 2)
        row = 4
        self.area = QLabel("—")
        grid.addWidget(QLabel("d position"), row, 0)
        grid.addWidget(self.area, row, 1, 1, 2)
        self.ballscrew = RangeBar(0.0, drive.ballscrew_travel_mm, theme.TEXT_DIM)
        grid.addWidget(self.ballscrew, row + 1, 0, 1, 3)
        self.pressure = QLabel("—")
        grid.addWidget(QLabel("Pressure"), row + 2, 0)
        grid.addWidget(self.pressure, row + 2, 1, 1, 2)
        self.pressure_bar = RangeBar(0.0, drive.supply_pressure_mpa * 1.2, theme.OK)
        grid.addWidget(self.pressure_bar, row + 3, 0, 1, 3)
        self.tubes: list[QLabel] = []
        for i in range(3):
            grid.addWidget(QLabel(f"Tube {i + 1}"), row + 4 + i, 0)
            label = QLabel("—")
            self.tubes.append(label)
            grid.addWidget(label, row + 4 + i, 1, 1, 2)
        self.sequence = QLabel("idle")
        self.sequence.setWordWrap(True)
        grid.addWidget(QLabel("Push-pull"), row + 7, 0)
        grid.addWidget(self.sequence, row + 7, 1, 1, 2)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(8, 4, 8, 4)
        layout.addLayout(grid)
        layout.addStretch(1)
        self._last = None

    def show_grippers(self, view) -> None:
        if view == self._last:
            return
        self._last = view
        for jaw, state in zip(self.jaws, view.states, strict=True):
            style, text = _GRIPPER_STYLE.get(
                GripperState(state), _GRIPPER_STYLE[GripperState.FAULT]
            )
            jaw.setText(text)
            jaw.setStyleSheet(style + " padding: 1px 6px; border-radius: 3px; font-weight: bold;")
        self.area.setText(f"{AREAS.get(view.d_area, '?')}, ballscrew {view.ballscrew_mm:.1f} mm")
        self.ballscrew.set_values(view.ballscrew_mm)
        low = view.pressure_mpa < self.min_hold_mpa
        self.pressure.setText(
            f"{view.pressure_mpa:.2f} MPa" + ("  LOW: grippers may slip" if low else "")
        )
        self.pressure.setStyleSheet(f"color: {theme.DANGER}; font-weight: bold;" if low else "")
        self.pressure_bar.colour = QColor(theme.DANGER if low else theme.OK)
        self.pressure_bar.set_values(view.pressure_mpa, self.min_hold_mpa)
        for label, status in zip(self.tubes, view.tubes, strict=True):
            text = getattr(status, "value", str(status))
            label.setText(text)
            label.setStyleSheet(_TUBE_STYLE.get(text, ""))
        self.sequence.setText(view.sequence or "idle")
        self.sequence.setStyleSheet(f"color: {theme.ACCENT};" if view.sequence else "")
