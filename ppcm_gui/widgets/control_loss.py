"""Loss of the control process: a banner with a restart, and the live panels greyed.

When the control process dies (a crash, ``kill -9``) the panels would otherwise keep showing
the last values as if live. :class:`ControlLoss` shows the loss at once: a banner naming what
happened and that the station holds the robot on its watchdog, every live panel disabled
(greyed) and the status fields marked stale. Its button asks for a restart; once a new control
process is attached the panels come back, and the new loop finds the station holding (a safe
stop the operator acknowledges: ``ControlWorker`` never clears a hold on its own).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable

from PySide6.QtCore import Signal
from PySide6.QtWidgets import QWidget

from ppcm_gui.widgets.status import Banner

log = logging.getLogger(__name__)


class ControlLossBanner(Banner):
    """Red banner: control process lost, with "Restart control process"."""

    restartRequested = Signal()

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(  # the safe-stop banner's style: the operator knows it
            "Restart control process",
            "Starts the control process again and re-synchronises with the station, "
            "which holds the robot meanwhile",
            parent,
        )
        self.button.clicked.connect(self.restartRequested.emit)


class ControlLoss:
    """Shows and clears the loss; ``panels`` are greyed while it lasts."""

    def __init__(self, banner: ControlLossBanner, panels: Iterable[QWidget]) -> None:
        self.banner = banner
        self.panels = list(panels)
        self.lost = False
        self.reason = ""

    def show_loss(self, reason: str) -> None:
        """Banner, greyed panels; logged once per loss (not once per refused command)."""
        if self.lost:
            return
        self.lost, self.reason = True, reason
        log.error("control process lost: %s; the station holds the robot", reason)
        self.banner.text.setText(
            f"CONTROL PROCESS LOST: {reason}. The station holds the robot (watchdog); "
            "the values shown are the last ones received, not live."
        )
        self.banner.button.setEnabled(True)
        self.banner.show()
        for w in self.panels:
            w.setEnabled(False)

    def restarting(self) -> None:
        self.banner.button.setEnabled(False)
        self.banner.text.setText("Restarting the control process ...")

    def restart_failed(self, reason: str) -> None:
        self.banner.button.setEnabled(True)
        self.banner.text.setText(f"CONTROL PROCESS LOST: restart failed: {reason}")

    def restored(self) -> None:
        """A new control process is attached: live again."""
        if not self.lost:
            return
        self.lost = False
        log.info("control process restarted")
        self.banner.hide()
        for w in self.panels:
            w.setEnabled(True)
