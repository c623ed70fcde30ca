"""The main window's geometry and saved settings: first-start layout, fit to screen, restore.

A mixin of the main window (it reads and writes the window's QSettings and its docks).
"""

from __future__ import annotations

from PySide6.QtCore import QRect, QSize, Qt, QTimer
from PySide6.QtWidgets import QApplication

from ppcm_gui.widgets.tensions import WINDOWS_S

SETTINGS_VERSION = 1
#: First-start size when the screen has room; otherwise the available screen area is used.
PREFERRED_SIZE = QSize(1600, 1000)


class WindowSettings:
    def _restore_settings(self) -> None:
        s = self.settings
        if s.value("version", 0, int) == SETTINGS_VERSION:
            geom = s.value("window/geometry")
            if geom is not None:
                self.restoreGeometry(geom)
            state = s.value("window/state")
            if state is not None:
                self.restoreState(state, SETTINGS_VERSION)
            self.fit_to_screen(only_if_too_big=True)  # the screen may be smaller than last time
        else:
            self.fit_to_screen()
            self._first_layout_pending = True  # dock split once the window has its real size
            self._first_start_layout()
        self.teleop.set_section(int(s.value("teleop/section", 2)))
        self._section_changed(self.teleop.section)
        self.pad.set_speed_percent(int(s.value("teleop/speed_percent", 50)))
        self.teleop.set_speed(self.pad.speed.value() / 100.0)
        window = int(s.value("plots/window_s", 20))
        self.tensions.set_window(window if window in WINDOWS_S else 20)
        rot = int(s.value("video/rotation", 0))
        self.video.set_rotation(rot if rot in (0, 90, 180, 270) else 0)

    def _first_start_layout(self) -> None:
        """Dock split of a first start, in proportion to the window (1366x768 upwards)."""
        h = max(self.height(), 600)
        tensions = max(190, min(320, int(h * 0.25)))
        pad = max(150, min(220, int(h * 0.22)))
        self.resizeDocks(
            [self.docks["sections"], self.docks["arcs"]], [320, 425], Qt.Orientation.Horizontal
        )
        self.resizeDocks([self.docks["tensions"]], [tensions], Qt.Orientation.Vertical)
        self.resizeDocks(
            [self.docks["arcs"], self.docks["pad"]],
            [h - tensions - pad, pad],
            Qt.Orientation.Vertical,
        )

    def showEvent(self, event) -> None:
        super().showEvent(event)
        if getattr(self, "_first_layout_pending", False):
            self._first_layout_pending = False
            QTimer.singleShot(0, self._first_start_layout)  # now the layout has real sizes

    def fit_to_screen(self, *, only_if_too_big: bool = False) -> QRect:
        """Size the window to the available screen area (task bars excluded), centred.

        ``PREFERRED_SIZE`` where it fits; on smaller screens (1366x768 upwards) the docks share
        what is left, as their contents scroll or shrink rather than push the status bar off.
        """
        screen = self.screen() or QApplication.primaryScreen()
        if screen is None:
            self.resize(PREFERRED_SIZE)
            return self.geometry()
        avail = screen.availableGeometry()
        frame = self.frameGeometry().size() - self.geometry().size()
        room = QSize(avail.width() - frame.width(), avail.height() - frame.height())
        current = self.size()
        if (
            only_if_too_big
            and current.width() <= room.width()
            and current.height() <= room.height()
        ):
            return self.geometry()
        size = PREFERRED_SIZE.boundedTo(room)
        self.resize(size)
        x = avail.x() + max(0, (avail.width() - size.width() - frame.width()) // 2)
        y = avail.y() + max(0, (avail.height() - size.height() - frame.height()) // 2)
        self.move(x, y)
        return self.geometry()

    def save_settings(self) -> None:
        s = self.settings
        s.setValue("version", SETTINGS_VERSION)
        s.setValue("window/geometry", self.saveGeometry())
        s.setValue("window/state", self.saveState(SETTINGS_VERSION))
        s.setValue("teleop/section", self.teleop.section)
        s.setValue("teleop/speed_percent", self.pad.speed.value())
        s.setValue("plots/window_s", self.tensions.window_s)
        s.setValue("video/rotation", self.video.rotation)
        s.sync()

    def toggle_full_screen(self) -> None:
        if self.isFullScreen():
            self.showNormal()
            if self._pre_fullscreen_state is not None:
                self.restoreState(self._pre_fullscreen_state, SETTINGS_VERSION)
        else:
            self._pre_fullscreen_state = self.saveState(SETTINGS_VERSION)
            for key, dock in self.docks.items():
                if key != "pad":
                    dock.hide()
            self.showFullScreen()
