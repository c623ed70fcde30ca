"""Joystick mapping editor: capture an axis or button by moving it, tune shaping, save.

The dialog polls the newest :class:`InputState` (from the input hub, read on a GUI timer; it
never touches the device), edits a copy of the active mapping, validates the result through the
same parser that loads mapping files, and writes it atomically into the user mapping folder,
where it overrides the built-in file of the same name.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

from PySide6.QtCore import QTimer, Signal
from PySide6.QtWidgets import (
    QCheckBox,
    QDialog,
    QDialogButtonBox,
    QDoubleSpinBox,
    QGridLayout,
    QLabel,
    QPushButton,
    QVBoxLayout,
    QWidget,
)

from ppcm_gui.console.input_capture import InputCapture
from ppcm_gui.console.input_hub import InputState
from ppcm_gui.console.mapping import (
    AXIS_ROLES,
    BUTTON_ACTIONS,
    AxisMapping,
    Mapping,
    MappingError,
    mapping_to_toml,
    parse_mapping,
    user_mapping_dir,
)
from ppcm_gui.core.atomic import write_atomic

CAPTURE_TIMEOUT_S = 6.0
POLL_MS = 20


class MappingDialog(QDialog):
    """Edit ``mapping``; ``state_fn`` returns the newest joystick state (thread-safe read)."""

    saved = Signal(str)  # path of the written mapping file

    def __init__(
        self,
        parent: QWidget | None,
        mapping: Mapping,
        state_fn: Callable[[], InputState],
        *,
        file_stem: str = "joystick",
        save_dir: Path | None = None,
    ) -> None:
        super().__init__(parent)
        self.setWindowTitle(f"Joystick mapping: {mapping.name}")
        self._state_fn = state_fn
        self._mapping = mapping
        self._stem = file_stem
        self._dir = save_dir if save_dir is not None else user_mapping_dir()
        self._capture: tuple[str, InputCapture, int] | None = None  # (target, detector, ticks)
        self.status = QLabel("Press Capture, then move the axis or press the button.")
        self._labels: dict[str, QLabel] = {}
        self._capture_buttons: dict[str, QPushButton] = {}
        self._invert: dict[str, QCheckBox] = {}
        self._spins: dict[tuple[str, str], QDoubleSpinBox] = {}

        grid = QGridLayout()
        for col, title in enumerate(("", "input", "", "invert", "dead zone", "expo", "scale")):
            grid.addWidget(QLabel(f"<b>{title}</b>"), 0, col)
        row = 1
        for role in AXIS_ROLES:
            self._add_row(grid, row, role, axis=True)
            row += 1
        self._add_row(grid, row, "deadman", axis=False)
        row += 1
        for action in BUTTON_ACTIONS:
            self._add_row(grid, row, action, axis=False)
            row += 1

        buttons = QDialogButtonBox(QDialogButtonBox.Save | QDialogButtonBox.Cancel)
        buttons.accepted.connect(self.save)
        buttons.rejected.connect(self.reject)
        layout = QVBoxLayout(self)
        layout.addLayout(grid)
        layout.addWidget(self.status)
        layout.addWidget(buttons)
        self._timer = QTimer(self)
        self._timer.setInterval(POLL_MS)
        self._timer.timeout.connect(self._poll)
        self._refresh()

    # ----- layout
    def _add_row(self, grid: QGridLayout, row: int, target: str, *, axis: bool) -> None:
        grid.addWidget(QLabel(target.replace("_", " ")), row, 0)
        label = QLabel()
        self._labels[target] = label
        grid.addWidget(label, row, 1)
        capture = QPushButton("Capture")
        capture.clicked.connect(lambda _=False, t=target: self.start_capture(t))
        self._capture_buttons[target] = capture
        grid.addWidget(capture, row, 2)
        if not axis:
            return
        ax = self._mapping.axes.get(target, AxisMapping(axis=0))
        invert = QCheckBox()
        invert.setChecked(ax.invert)
        invert.toggled.connect(lambda on, t=target: self._set_axis(t, invert=on))
        self._invert[target] = invert
        grid.addWidget(invert, row, 3)
        for col, (key, lo, hi) in enumerate(
            (("dead_zone", 0.0, 0.9), ("expo", 0.0, 1.0), ("scale", -1.0, 1.0)), start=4
        ):
            spin = QDoubleSpinBox()
            spin.setRange(lo, hi)
            spin.setSingleStep(0.05)
            spin.setDecimals(2)
            spin.setValue(getattr(ax, key))
            spin.valueChanged.connect(lambda v, t=target, k=key: self._set_axis(t, **{k: v}))
            self._spins[(target, key)] = spin
            grid.addWidget(spin, row, col)

    def _refresh(self) -> None:
        m = self._mapping
        for role in AXIS_ROLES:
            ax = m.axes.get(role)
            self._labels[role].setText("—" if ax is None else f"axis {ax.axis}")
        dm = m.deadman_button
        self._labels["deadman"].setText("none" if dm is None else f"button {dm}")
        for action in BUTTON_ACTIONS:
            b = m.buttons.get(action)
            self._labels[action].setText("—" if b is None else f"button {b}")

    # ----- editing
    @property
    def mapping(self) -> Mapping:
        return self._mapping

    def _set_axis(self, role: str, **changes) -> None:
        ax = self._mapping.axes.get(role)
        if ax is None:
            return
        axes = dict(self._mapping.axes)
        axes[role] = dataclasses.replace(ax, **changes)
        self._mapping = dataclasses.replace(self._mapping, axes=axes)

    def start_capture(self, target: str) -> None:
        try:
            detector = InputCapture(self._state_fn())
        except ValueError as exc:
            self.status.setText(str(exc))
            return
        self._capture = (target, detector, 0)
        self.status.setText(f"Capturing {target.replace('_', ' ')}: move it now…")
        self._timer.start()

    def _poll(self) -> None:
        if self._capture is None:
            self._timer.stop()
            return
        target, detector, ticks = self._capture
        found = detector.detect(self._state_fn())
        if found is None:
            if (ticks + 1) * POLL_MS / 1000.0 > CAPTURE_TIMEOUT_S:
                self._capture = None
                self._timer.stop()
                self.status.setText(f"Nothing moved: {target.replace('_', ' ')} unchanged.")
            else:
                self._capture = (target, detector, ticks + 1)
            return
        self._capture = None
        self._timer.stop()
        kind, index, inverted = found
        self._assign(target, kind, index, inverted)

    def _assign(self, target: str, kind: str, index: int, inverted: bool) -> None:
        m = self._mapping
        if target in AXIS_ROLES:
            if kind != "axis":
                self.status.setText(f"{target}: expected an axis, got button {index}")
                return
            axes = {r: a for r, a in m.axes.items() if a.axis != index}  # one role per axis
            old = m.axes.get(target, AxisMapping(axis=index))
            # "Moving it" is the positive direction: a stick pushed up (negative) inverts.
            axes[target] = dataclasses.replace(old, axis=index, invert=inverted)
            self._mapping = dataclasses.replace(m, axes=axes)
            self._invert[target].setChecked(inverted)
        else:
            if kind != "button":
                self.status.setText(f"{target}: expected a button, got axis {index}")
                return
            buttons = {a: b for a, b in m.buttons.items() if b != index}
            deadman = None if m.deadman_button == index else m.deadman_button
            if target == "deadman":
                deadman = index
            else:
                buttons[target] = index
            self._mapping = dataclasses.replace(m, buttons=buttons, deadman_button=deadman)
        self.status.setText(f"{target.replace('_', ' ')} = {kind} {index}")
        self._refresh()

    def save(self) -> Path | None:
        """Validate through the file parser, then write atomically; None (and why) if invalid."""
        text = mapping_to_toml(self._mapping)
        path = self._dir / f"{self._stem}.toml"
        try:
            parse_mapping(text, str(path))
            self._dir.mkdir(parents=True, exist_ok=True)
            write_atomic(path, text.encode("utf-8"))
        except (MappingError, OSError) as exc:
            self.status.setText(f"Not saved: {exc}")
            return None
        self.saved.emit(str(path))
        self.accept()
        return path
