"""The main window's inputs: keys, modes, joystick actions and mapping, focus safety.

A mixin of the main window. Every input leaves through the input hub (``window.hub``) or the
teleop driver; losing focus or the application going inactive stops all motion.
"""

from __future__ import annotations

from pathlib import Path

from PySide6.QtCore import QEvent, QObject, Qt
from PySide6.QtWidgets import QWidget

from ppcm_gui.console.mapping import load_mappings, mapping_for
from ppcm_gui.widgets.mapping_dialog import MappingDialog
from ppcm_gui.widgets.teleop import KEY_ACTIONS, KEY_SECTIONS


class WindowInputs:
    def edit_joystick_mapping(self) -> MappingDialog:
        """Open the mapping editor on the joystick's mapping (or the generic one)."""
        mapper = self.hub.joystick
        state = self.hub.joystick_state
        mapping = mapper.mapping or mapping_for(state.device, mapper.mappings)
        dialog = MappingDialog(
            self, mapping, lambda: self.hub.joystick_state, file_stem=Path(mapping.source).stem
        )
        dialog.saved.connect(self._mapping_saved)
        dialog.open()
        return dialog

    def _mapping_saved(self, path: str) -> None:
        mappings, errors = load_mappings()
        self.hub.joystick.set_mappings(mappings)
        self.statusBar().showMessage(f"joystick mapping saved: {path}", 5000)
        for error in errors:
            self.statusBar().showMessage(error, 10000)

    def set_mode(self, mode: str) -> None:
        """Teleoperation mode for keyboard, pad and joystick alike (each stops first)."""
        try:
            self.hub.set_mode(mode)
        except ValueError as exc:
            self.statusBar().showMessage(str(exc), 8000)
        self._show_mode()

    def _show_mode(self) -> None:
        mode = self.hub.mode
        self.pad.set_mode(mode)
        self.mode_actions[mode].setChecked(True)
        self.video.show_state(self.teleop.section, None, None, mode=mode)
        if mode == "retract":
            n = len(self.hub.recorder)
            self.statusBar().showMessage(
                f"retract: {n} recorded points; pull back (E/PgDn or the stick) to follow them",
                8000,
            )

    def _from_poller(self, source: str, action: str) -> None:
        self.joystickAction.emit(source, action)  # never touch widgets from the poller thread

    def _joystick_action(self, source: str, action: str) -> None:
        if action.startswith("select_"):
            self.teleop.set_section(self.hub.section)
        elif action == "mode_next":
            self._show_mode()
        elif action == "capture":
            self.capture()
        elif action == "straighten":
            self.straighten()
        elif action == "emergency_stop":
            self.teleop.stop_all()
            self.statusBar().showMessage(f"EMERGENCY STOP sent ({source})", 5000)

    def _section_changed(self, section: int) -> None:
        self.pad.set_section(section)
        self.sections.select(section)

    def _app_state(self, state) -> None:
        if state != Qt.ApplicationState.ApplicationActive:
            self.teleop.stop_all()

    def _mine(self, obj: QObject) -> bool:
        return isinstance(obj, QWidget) and obj.window() is self

    def eventFilter(self, obj: QObject, event: QEvent) -> bool:
        et = event.type()
        if et in (QEvent.Type.KeyPress, QEvent.Type.KeyRelease) and self._mine(obj):
            key = event.key()
            mods = event.modifiers() & ~Qt.KeyboardModifier.KeypadModifier
            if key in KEY_ACTIONS and mods in (
                Qt.KeyboardModifier.NoModifier,
                Qt.KeyboardModifier.ShiftModifier,
            ):
                if not event.isAutoRepeat():
                    if et == QEvent.Type.KeyPress:
                        self.keys.press(KEY_ACTIONS[key])
                    else:
                        self.keys.release(KEY_ACTIONS[key])
                    self.teleop.update()
                return True
            if key in KEY_SECTIONS and et == QEvent.Type.KeyPress and not mods:
                self.teleop.set_section(KEY_SECTIONS[key])
                return True
        elif et == QEvent.Type.WindowDeactivate and obj is self:
            self.teleop.stop_all()
        return super().eventFilter(obj, event)

    def focusOutEvent(self, event) -> None:
        self.teleop.stop_all()
        super().focusOutEvent(event)
