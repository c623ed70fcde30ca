"""On-screen teleoperation pad: section and mode selectors, press-and-hold buttons, speed."""

from __future__ import annotations

from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import (
    QButtonGroup,
    QGridLayout,
    QHBoxLayout,
    QLabel,
    QPushButton,
    QSlider,
    QVBoxLayout,
    QWidget,
)

from ppcm_gui.widgets import theme
from ppcm_gui.widgets.teleop import HeldActions

BUTTONS = (
    ("kappa+", "Bend +  (W/↑)", 0, 1),
    ("phi-", "φ −  (A/←)", 1, 0),
    ("phi+", "φ +  (D/→)", 1, 2),
    ("kappa-", "Bend −  (S/↓)", 2, 1),
    ("s+", "Push  (Q/PgUp)", 0, 3),
    ("s-", "Pull  (E/PgDn)", 2, 3),
)
#: Teleoperation modes as the pad and toolbar label them (control.teleop.MODES order).
MODE_LABELS = {
    "section": "Section",
    "camera": "Camera",
    "platform": "Platform",
    "retract": "Retract",
}
MODE_TIPS = {
    "section": "Drive the selected section: bend, bending plane, push/pull",
    "camera": "Steer the picture: up/down/left/right turn the view (like a videoscope)",
    "platform": "Move the distal base; the distal section keeps its shape",
    "retract": "Follow the recorded path back: Pull (E/PgDn) retracts",
}


class TeleopPad(QWidget):
    sectionSelected = Signal(int)
    modeSelected = Signal(str)
    speedChanged = Signal(float)
    changed = Signal()  # a button went down or up: poll now

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.input = HeldActions("on-screen pad")
        layout = QVBoxLayout(self)
        layout.setContentsMargins(6, 4, 6, 4)
        sel = QHBoxLayout()
        self.group = QButtonGroup(self)
        self.group.setExclusive(True)
        self.section_buttons: list[QPushButton] = []
        for i, name in enumerate(theme.SECTION_LABELS):
            b = QPushButton(f"{i + 1} {name}")
            b.setCheckable(True)
            b.setFocusPolicy(Qt.FocusPolicy.NoFocus)
            colour = theme.SECTION_COLOURS[i]
            b.setStyleSheet(
                f"QPushButton {{ color: {colour}; font-weight: bold; }}"
                f"QPushButton:checked {{ background: {colour}; color: #111; }}"
            )
            self.group.addButton(b, i)
            self.section_buttons.append(b)
            sel.addWidget(b)
        self.group.idClicked.connect(self.sectionSelected.emit)
        layout.addLayout(sel)
        modes = QHBoxLayout()
        self.mode_group = QButtonGroup(self)
        self.mode_group.setExclusive(True)
        self.mode_buttons: dict[str, QPushButton] = {}
        for mode, text in MODE_LABELS.items():
            b = QPushButton(text)
            b.setCheckable(True)
            b.setFocusPolicy(Qt.FocusPolicy.NoFocus)
            b.setToolTip(MODE_TIPS[mode])
            b.clicked.connect(lambda _=False, m=mode: self.modeSelected.emit(m))
            self.mode_group.addButton(b)
            self.mode_buttons[mode] = b
            modes.addWidget(b)
        layout.addLayout(modes)
        grid = QGridLayout()
        self.buttons: dict[str, QPushButton] = {}
        for action, text, row, col in BUTTONS:
            b = QPushButton(text)
            b.setFocusPolicy(Qt.FocusPolicy.NoFocus)
            b.setMinimumHeight(34)
            b.pressed.connect(lambda a=action: self._press(a))
            b.released.connect(lambda a=action: self._release(a))
            self.buttons[action] = b
            grid.addWidget(b, row, col)
        layout.addLayout(grid)
        speed = QHBoxLayout()
        speed.addWidget(QLabel("Speed"))
        self.speed = QSlider(Qt.Orientation.Horizontal)
        self.speed.setRange(5, 100)
        self.speed.setValue(50)
        self.speed.setFocusPolicy(Qt.FocusPolicy.NoFocus)
        self.speed_label = QLabel("50 %")
        self.speed.valueChanged.connect(self._speed)
        speed.addWidget(self.speed, 1)
        speed.addWidget(self.speed_label)
        layout.addLayout(speed)
        hint = QLabel("Hold to move, release to stop.  1/2/3 select,  Space/Esc: E-STOP")
        hint.setStyleSheet(f"color: {theme.TEXT_DIM};")
        hint.setWordWrap(True)
        layout.addWidget(hint)
        layout.addStretch(1)
        self.set_section(2)
        self.set_mode("section")

    def set_section(self, section: int) -> None:
        self.section_buttons[section].setChecked(True)

    def set_mode(self, mode: str) -> None:
        """Show ``mode`` as the checked mode button (no signal)."""
        if mode not in self.mode_buttons:
            raise ValueError(f"mode = {mode!r}: allowed {', '.join(self.mode_buttons)}")
        self.mode_buttons[mode].setChecked(True)

    def set_speed_percent(self, percent: int) -> None:
        self.speed.setValue(max(5, min(100, int(percent))))

    def _speed(self, value: int) -> None:
        self.speed_label.setText(f"{value} %")
        self.speedChanged.emit(value / 100.0)

    def _press(self, action: str) -> None:
        self.input.press(action)
        self.changed.emit()

    def _release(self, action: str) -> None:
        self.input.release(action)
        self.changed.emit()
