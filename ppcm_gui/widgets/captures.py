"""Thumbnail strip of this session's captures (newest first); double-click or the context
menu's "Annotate…" asks the window to open the observation editor on a capture; "Go to this
view" asks it to drive the robot back to the configuration the capture was taken in."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from PySide6.QtCore import QSize, Qt, Signal
from PySide6.QtGui import QIcon, QImage, QPixmap
from PySide6.QtWidgets import QListView, QListWidget, QListWidgetItem, QMenu

THUMB_W = 160


def thumbnail(image: np.ndarray, width: int = THUMB_W) -> QPixmap:
    """A small RGB pixmap of a full-resolution frame (the frame itself is untouched)."""
    h, w = image.shape[:2]
    height = max(1, round(h * width / w))
    small = cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)
    if small.ndim == 2:
        small = cv2.cvtColor(small, cv2.COLOR_GRAY2RGB)
    small = np.ascontiguousarray(small)
    qimg = QImage(small.data, width, height, 3 * width, QImage.Format.Format_RGB888)
    return QPixmap.fromImage(qimg.copy())


class CaptureStrip(QListWidget):
    annotateRequested = Signal(str)  # path of the capture's PNG
    gotoRequested = Signal(str)  # path of the capture's PNG: drive back to its view

    def __init__(self, parent=None) -> None:
        super().__init__(parent)
        self.setViewMode(QListView.ViewMode.IconMode)
        self.setFlow(QListView.Flow.LeftToRight)
        self.setWrapping(False)
        self.setIconSize(QSize(THUMB_W, THUMB_W * 9 // 16))
        self.setMovement(QListView.Movement.Static)
        self.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAsNeeded)
        self.setFocusPolicy(Qt.FocusPolicy.NoFocus)
        self.setFixedHeight(THUMB_W * 9 // 16 + 44)
        self.setContextMenuPolicy(Qt.ContextMenuPolicy.CustomContextMenu)
        self.customContextMenuRequested.connect(self._menu)
        self.itemDoubleClicked.connect(self._annotate)

    def _annotate(self, item: QListWidgetItem) -> None:
        self.annotateRequested.emit(str(item.data(Qt.ItemDataRole.UserRole)))

    def _menu(self, pos) -> None:
        item = self.itemAt(pos)
        if item is None:
            return
        menu = QMenu(self)
        menu.addAction("Annotate…", lambda: self._annotate(item))
        path = str(item.data(Qt.ItemDataRole.UserRole))
        menu.addAction("Go to this view", lambda: self.gotoRequested.emit(path))
        menu.exec(self.mapToGlobal(pos))

    def add_capture(self, image: np.ndarray, path: Path) -> None:
        item = QListWidgetItem(QIcon(thumbnail(image)), Path(path).name)
        item.setToolTip(str(path))
        item.setData(Qt.ItemDataRole.UserRole, str(path))
        self.insertItem(0, item)
