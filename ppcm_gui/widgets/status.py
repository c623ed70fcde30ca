"""Status bar fields and the safe-stop banner (they paint; the presenter decides the text).

The banner stays until the operator acknowledges it (which sends ``AcknowledgeSafeStop``); it
names the cause and the detail the worker reported, so the operator never has to guess why the
robot stopped.
"""

from __future__ import annotations

from PySide6.QtCore import Signal
from PySide6.QtWidgets import QFrame, QHBoxLayout, QLabel, QPushButton, QStatusBar, QWidget

from ppcm_gui.console import presenter
from ppcm_gui.console.presenter import Field, StatusView
from ppcm_gui.widgets import theme


class Banner(QFrame):
    """The red banner above the video: a wrapped text and one button (hidden until shown).

    One style for every stop the operator must act on, so it is recognised at a glance.
    """

    def __init__(self, button: str, tip: str, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setObjectName("banner")
        layout = QHBoxLayout(self)
        layout.setContentsMargins(10, 6, 10, 6)
        self.text = QLabel("")
        self.text.setObjectName("bannerText")
        self.text.setWordWrap(True)
        self.button = QPushButton(button)
        self.button.setToolTip(tip)
        layout.addWidget(self.text, 1)
        layout.addWidget(self.button)
        self.hide()


class SafeStopBanner(Banner):
    acknowledged = Signal()

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(
            "Acknowledge", "Clears the latch if the cause is gone (Ctrl+Enter)", parent
        )
        self.button.clicked.connect(self.acknowledged.emit)
        self.current = None

    def show_safe_stop(self, safe_stop) -> None:
        """Show (or hide when None) the latched safe stop."""
        if safe_stop == self.current:
            return
        self.current = safe_stop
        if safe_stop is None:
            self.hide()
            return
        cause = getattr(safe_stop.cause, "value", str(safe_stop.cause))
        self.text.setText(f"SAFE STOP: {cause}. {safe_stop.detail}")
        self.show()


LEVEL_COLOURS = {
    presenter.OK: None,
    presenter.WARNING: theme.WARNING,
    presenter.DANGER: theme.DANGER,
    presenter.DIM: theme.TEXT_DIM,
}


class StatusFields:
    """Labels in the window's status bar; they paint the presenter's fields."""

    def __init__(self, bar: QStatusBar) -> None:
        self.backend = QLabel("backend: —")
        self.link = QLabel("link: —")
        self.loop = QLabel("loop: —")
        self.bus = QLabel("bus: —")
        self.calibration = QLabel("calibration: —")
        self.camera = QLabel("camera: —")
        self.joystick = QLabel("joystick: —")
        self.faults = QLabel("faults: none")
        # All permanent: transient messages (showMessage) must never hide the robot's state.
        for w in (
            self.backend,
            self.link,
            self.loop,
            self.bus,
            self.calibration,
            self.camera,
            self.joystick,
            self.faults,
        ):
            bar.addPermanentWidget(w)
        self._style: dict[QLabel, str] = {}

    def set_field(self, label: QLabel, text: str, colour: str | None = None) -> None:
        if label.text() != text:
            label.setText(text)
        style = f"color: {colour}; font-weight: bold;" if colour else ""
        if self._style.get(label) != style:
            self._style[label] = style
            label.setStyleSheet(style)

    def paint(self, label: QLabel, field: Field | None) -> None:
        """Show one presenter field (None: leave the label as it is)."""
        if field is None:
            return
        self.set_field(label, field.text, LEVEL_COLOURS[field.level])
        if field.tip is not None:
            label.setToolTip(field.tip)

    def show_status(self, view: StatusView) -> None:
        for name in ("backend", "link", "loop", "bus", "calibration", "faults"):
            self.paint(getattr(self, name), getattr(view, name))

    def show_disconnected(self, reason: str) -> None:
        self.show_status(presenter.disconnected_view(reason))
