"""Status bar fields and the safe-stop banner.

The banner stays until the operator acknowledges it (which sends ``AcknowledgeSafeStop``); it
names the cause and the detail the worker reported, so the operator never has to guess why the
robot stopped.
"""

from __future__ import annotations

import math

from PySide6.QtCore import Signal
from PySide6.QtWidgets import QFrame, QHBoxLayout, QLabel, QPushButton, QStatusBar, QWidget

from ppcm_gui.core.snapshot import CalibrationState
from ppcm_gui.core.station import StationFault
from ppcm_gui.widgets import theme


def fault_names(faults: StationFault) -> list[str]:
    return [f.name.lower().replace("_", " ") for f in StationFault if f.value and f in faults]


class SafeStopBanner(QFrame):
    acknowledged = Signal()

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setObjectName("banner")
        layout = QHBoxLayout(self)
        layout.setContentsMargins(10, 6, 10, 6)
        self.text = QLabel("")
        self.text.setObjectName("bannerText")
        self.text.setWordWrap(True)
        self.button = QPushButton("Acknowledge")
        self.button.setToolTip("Clears the latch if the cause is gone (Ctrl+Enter)")
        self.button.clicked.connect(self.acknowledged.emit)
        layout.addWidget(self.text, 1)
        layout.addWidget(self.button)
        self.current = None
        self.hide()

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


class StatusFields:
    """Labels in the window's status bar, updated from the newest snapshot."""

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

    def show_snapshot(self, snap, nominal_rate_hz: float) -> None:
        self.set_field(self.backend, f"backend: {snap.backend}")
        link = snap.link
        if link.bus_off:
            self.set_field(self.link, "link: BUS OFF", theme.DANGER)
        elif not link.connected:
            self.set_field(self.link, f"link: LOST ({link.heartbeat_age_s:.2f} s)", theme.DANGER)
        else:
            drops = sum(link.dropped.values()) if link.dropped else 0
            extra = f", {drops} dropped" if drops else ""
            extra += f", {link.bus_errors} errors" if link.bus_errors else ""
            self.set_field(
                self.link,
                f"link: ok (hb {link.heartbeat_age_s * 1000:.0f} ms{extra})",
                theme.WARNING if link.bus_errors else None,
            )
        lp = snap.loop
        slow = lp.rate_hz < 0.95 * nominal_rate_hz or lp.jitter_p99_ms > 1.0
        lowered = lp.note.startswith("host too slow")
        self.set_field(
            self.loop,
            f"loop: {lp.rate_hz:.0f} Hz, jitter p99 {lp.jitter_p99_ms:.2f} ms"
            + (", RT" if "SCHED_FIFO" in lp.note else ", no RT")
            + (" (lowered rate)" if lowered else ""),
            theme.WARNING if slow or lowered else None,
        )
        self.loop.setToolTip(lp.note or "control loop")
        self.set_field(
            self.bus,
            f"bus load: {link.bus_load_percent:.0f} %",
            theme.WARNING if link.bus_load_percent > 70 else None,
        )
        cal = snap.calibration
        colour = None
        if cal.state in (
            CalibrationState.UNCALIBRATED,
            CalibrationState.FAILED,
            CalibrationState.CANCELLED,
        ):
            colour = theme.WARNING
        text = f"calibration: {cal.state.value}"
        if cal.state == CalibrationState.RUNNING:
            text += f" {cal.progress * 100:.0f} %"
        self.set_field(self.calibration, text, colour)
        names = fault_names(snap.station_faults)
        if snap.safe_stop is not None:
            names.insert(0, f"SAFE STOP ({snap.safe_stop.cause.value})")
        self.set_field(
            self.faults,
            "faults: " + (", ".join(names) if names else "none"),
            theme.DANGER if names else None,
        )

    def show_camera(self, description: str, fps: float, age_s: float, error: str) -> None:
        if error:
            self.set_field(self.camera, f"camera: {error}", theme.WARNING)
        elif not math.isfinite(age_s) or age_s > 0.5:
            self.set_field(self.camera, f"camera: no frames ({description})", theme.WARNING)
        else:
            self.set_field(self.camera, f"camera: {fps:.0f} fps")

    def show_joystick(self, name: str, connected: bool, error: str | None = None) -> None:
        """Joystick presence (not a fault: the keyboard and pad always work)."""
        if connected:
            self.set_field(self.joystick, f"joystick: {name or 'connected'}")
        elif error:
            self.set_field(self.joystick, "joystick: unavailable", theme.TEXT_DIM)
            self.joystick.setToolTip(error)
        else:
            self.set_field(self.joystick, "joystick: none", theme.TEXT_DIM)

    def show_disconnected(self, reason: str) -> None:
        self.set_field(self.backend, "backend: disconnected", theme.WARNING)
        self.set_field(self.link, f"link: {reason}" if reason else "link: —")
        # nothing below is live any more: never leave the last values looking current
        self.set_field(self.loop, "loop: —")
        self.set_field(self.bus, "bus: —")
        self.set_field(self.faults, "faults: unknown (disconnected)", theme.WARNING)
