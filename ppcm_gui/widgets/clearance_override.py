"""Robot > Allow contact: the clearance guard's explicit, logged override for a deliberate touch.

A mixin of the main window. Turning it on asks for a reason (an empty one cancels) and sends
``ClearanceOverride(True, reason)``; the worker logs it, and while it is on the guard neither
slows nor stops motion toward metal (the chip says OVERRIDE). The action follows the worker's
state from the snapshots (a reconnect starts with the guard on again) and is disabled while
there is no engine model to guard against.
"""

from __future__ import annotations

from PySide6.QtGui import QAction
from PySide6.QtWidgets import QInputDialog

from ppcm_gui.core.commands import ClearanceOverride

PROMPT = (
    "While contact is allowed the clearance guard does not slow or stop motion toward metal.\n"
    "Reason (logged):"
)


class ClearanceOverrideControl:
    act_override: QAction

    def _build_override_action(self) -> None:
        self.act_override = self._action(  # type: ignore[attr-defined]
            "Allow contact (clearance override)…",
            self._override_toggled,
            None,
            None,
            True,
            "Suspend the clearance guard for a deliberate touch (asks for a reason; logged)",
        )
        self.act_override.setEnabled(False)

    def ask_override_reason(self) -> str:
        """The operator's reason, "" when cancelled (tests replace this)."""
        text, ok = QInputDialog.getText(self, "Allow contact", PROMPT)  # type: ignore[call-overload]
        return str(text).strip() if ok else ""

    def _override_toggled(self, on: bool) -> None:
        bar = self.statusBar()  # type: ignore[attr-defined]
        if on:
            reason = self.ask_override_reason()
            sent = bool(reason) and self.bridge.send(ClearanceOverride(True, reason))  # type: ignore[attr-defined]
            if not sent:
                self._show_override_checked(False)
                bar.showMessage(
                    "contact not allowed: a reason is needed"
                    if not reason
                    else "contact not allowed: not connected",
                    8000,
                )
                return
            bar.showMessage(f"clearance guard OVERRIDDEN: {reason}", 15000)
        else:
            self.bridge.send(ClearanceOverride(False, "operator ended the override"))  # type: ignore[attr-defined]
            bar.showMessage("clearance guard on again", 8000)

    def _show_override_checked(self, on: bool) -> None:
        act = self.act_override
        if act.isChecked() != on:
            act.blockSignals(True)
            act.setChecked(on)
            act.blockSignals(False)

    def show_override(self, clearance) -> None:
        """Per tick: follow the worker's override; enabled only with an engine model."""
        active = clearance is not None
        if self.act_override.isEnabled() != active:
            self.act_override.setEnabled(active)
        self._show_override_checked(bool(active and clearance.override))
