"""A dock's content in a scroll area, so a small screen scrolls it instead of overflowing."""

from __future__ import annotations

from PySide6.QtWidgets import QFrame, QScrollArea, QWidget


def scrolling(widget: QWidget, key: str) -> QScrollArea:
    """``widget`` in a scroll area: a dock whose content scrolls when the screen is too small
    for its natural size, instead of pushing the status bar off the screen."""
    scroll = QScrollArea()
    scroll.setObjectName(f"scroll_{key}")
    scroll.setWidgetResizable(True)
    scroll.setFrameShape(QFrame.Shape.NoFrame)
    scroll.setWidget(widget)
    scroll.setMinimumSize(120, 80)
    return scroll
