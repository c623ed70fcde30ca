"""Colours and the dark inspection theme: calm greys, high contrast, red only for danger.

Section colours follow the paper's figures: proximal red, middle green, distal blue. Because red
is a section colour, danger is signalled by a saturated red *with* a bold frame/banner and text,
never by colour alone.
"""

from __future__ import annotations

from PySide6.QtGui import QColor, QPalette
from PySide6.QtWidgets import QApplication

SECTION_COLOURS = ("#e0605a", "#5cc46c", "#5a9ae6")  # proximal, middle, distal
SECTION_LABELS = ("Proximal", "Middle", "Distal")
BACKGROUND = "#1e2024"
PANEL = "#26292e"
PANEL_RAISED = "#2e3238"
GRID = "#3a3f46"
TEXT = "#e6e8eb"
TEXT_DIM = "#9aa1aa"
ACCENT = "#e8c15a"  # selection, camera direction
WARNING = "#f0a030"  # slack, near limits
DANGER = "#ff3b30"  # overload, safe stop, emergency stop
OK = "#5cc46c"

# Tendons 1-3 bend the distal section, 4-6 the middle, 7-9 the proximal.
TENDON_SECTION = (2, 2, 2, 1, 1, 1, 0, 0, 0)


def tendon_colour(tendon: int) -> str:
    """Colour of tendon ``tendon`` (0-based): its section's hue, a shade per tendon."""
    base = QColor(SECTION_COLOURS[TENDON_SECTION[tendon]])
    factor = (125, 100, 75)[tendon % 3]
    return base.lighter(factor).name() if factor > 100 else base.darker(int(10000 / factor)).name()


STYLESHEET = f"""
QWidget {{ background: {BACKGROUND}; color: {TEXT}; font-size: 10pt; }}
QDockWidget::title {{ background: {PANEL_RAISED}; padding: 4px; font-weight: bold; }}
QToolBar {{ background: {PANEL}; border: none; spacing: 6px; padding: 3px; }}
QToolButton {{ padding: 4px 8px; border-radius: 4px; }}
QToolButton:hover {{ background: {PANEL_RAISED}; }}
QToolButton:checked {{ background: #3d4450; }}
QPushButton {{ background: {PANEL_RAISED}; border: 1px solid {GRID}; border-radius: 4px;
               padding: 4px 10px; }}
QPushButton:pressed, QPushButton:checked {{ background: #445063; }}
QPushButton#estop {{ background: #c0121b; color: white; font-weight: bold; font-size: 13pt;
                     border: 2px solid #ff6a60; border-radius: 6px; padding: 6px 18px; }}
QPushButton#estop:pressed {{ background: #ff2a2a; }}
QFrame#banner {{ background: #4a0d0d; border: 2px solid {DANGER}; border-radius: 4px; }}
QLabel#bannerText {{ background: transparent; color: white; font-size: 12pt; font-weight: bold; }}
QStatusBar {{ background: {PANEL}; }}
QStatusBar QLabel {{ background: transparent; padding: 0 8px; }}
QFrame#card {{ background: {PANEL}; border: 1px solid {GRID}; border-radius: 6px; }}
QSlider::groove:horizontal {{ height: 4px; background: {GRID}; }}
QSlider::handle:horizontal {{ background: {TEXT_DIM}; width: 12px; margin: -5px 0;
                               border-radius: 6px; }}
QMenu::item:selected, QMenuBar::item:selected {{ background: #3d4450; }}
QToolTip {{ background: {PANEL_RAISED}; color: {TEXT}; border: 1px solid {GRID}; }}
"""


def apply_theme(app: QApplication) -> None:
    """Dark Fusion palette plus the stylesheet, and pyqtgraph defaults to match."""

    app.setStyle("Fusion")
    pal = QPalette()
    for role, colour in (
        (QPalette.ColorRole.Window, BACKGROUND),
        (QPalette.ColorRole.WindowText, TEXT),
        (QPalette.ColorRole.Base, PANEL),
        (QPalette.ColorRole.AlternateBase, PANEL_RAISED),
        (QPalette.ColorRole.Text, TEXT),
        (QPalette.ColorRole.Button, PANEL_RAISED),
        (QPalette.ColorRole.ButtonText, TEXT),
        (QPalette.ColorRole.Highlight, "#3d6fb0"),
        (QPalette.ColorRole.HighlightedText, "#ffffff"),
        (QPalette.ColorRole.ToolTipBase, PANEL_RAISED),
        (QPalette.ColorRole.ToolTipText, TEXT),
    ):
        pal.setColor(role, QColor(colour))
    app.setPalette(pal)
    app.setStyleSheet(STYLESHEET)
    configure_pyqtgraph()


def configure_pyqtgraph() -> None:
    import pyqtgraph as pg

    pg.setConfigOptions(
        background=BACKGROUND, foreground=TEXT_DIM, antialias=False, imageAxisOrder="row-major"
    )
