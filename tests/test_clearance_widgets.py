"""metal14: the clearance chip on the endoscope overlay and the arc colouring by proximity."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pytestqt")

from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.core.config import load_config
from ppcm_gui.core.snapshot import ClearanceView
from ppcm_gui.widgets import theme
from ppcm_gui.widgets.arcs import ArcViews
from ppcm_gui.widgets.endoscope import EndoscopeView

CFG = load_config(use_user_file=False)


def view(gap: float, section_gaps=(20.0, 2.0, 0.3), override=False) -> ClearanceView:
    return ClearanceView(
        gap_mm=gap,
        point=(1.0, 2.0, 150.0),
        surface_point=(1.0, 2.5, 150.0),
        object="R1 blade 3",
        section_gap_mm=section_gaps,
        scale=0.5,
        margin_mm=3.0,
        stop_gap_mm=0.5,
        override=override,
    )


def test_clearance_chip_names_gap_and_object_coloured_by_proximity(qtbot):
    w = EndoscopeView()
    qtbot.addWidget(w)
    w.show_clearance(view(10.0))
    assert w.overlay.clearance == ("clearance 10.0 mm · R1 blade 3", theme.OK)
    w.show_clearance(view(2.0))
    assert w.overlay.clearance[1] == theme.WARNING
    w.show_clearance(view(0.2, override=True))
    assert w.overlay.clearance[1] == theme.DANGER and "OVERRIDE" in w.overlay.clearance[0]
    w.show_clearance(None)
    assert w.overlay.clearance is None


def test_arcs_coloured_by_section_clearance_and_closest_point_marked(qtbot):
    model = ManipulatorModel(CFG)
    arcs = ArcViews(lambda c: model.backbone_points(c, 16))
    qtbot.addWidget(arcs)
    arcs.show_clearance(view(0.3))
    assert arcs._arc_colours == [theme.SECTION_COLOURS[0], theme.WARNING, theme.DANGER]
    x, _ = arcs.closest[0].getData()
    assert len(x) == 1
    arcs.show_clearance(None)
    assert arcs._arc_colours == [theme.SECTION_COLOURS[s] for s in range(3)]
    assert len(arcs.closest[0].getData()[0] or []) == 0
    assert np.isfinite(arcs.measured[0][0].opts["pen"].widthF())


def test_capture_sidecar_carries_the_clearance():
    from types import SimpleNamespace

    from ppcm_gui.inspection.capture import sidecar_from_snapshot, to_jsonable

    snap = SimpleNamespace(
        configuration=np.array([[0.0, 0.0, 38.0], [0.0, 0.0, 44.0], [0.0, 0.0, 78.0]]),
        commanded=np.zeros((3, 3)),
        tip_pose=np.eye(4),
        tendon_tension_n=np.zeros(9),
        tendon_position_mm=np.zeros(9),
        grippers=SimpleNamespace(
            states=("CLOSED",) * 4,
            d_area=1,
            ballscrew_mm=0.0,
            pressure_mpa=0.6,
            tubes=[],
            sequence="",
        ),
        calibration=SimpleNamespace(state="DONE"),
        compensation=True,
        station_faults=0,
        safe_stop=None,
        t=1.0,
        seq=1,
        backend="test",
        clearance=view(1.25),
    )
    meta = to_jsonable(sidecar_from_snapshot(snap))
    assert meta["clearance"]["gap_mm"] == 1.25 and meta["clearance"]["object"] == "R1 blade 3"


def test_the_clearance_chip_fits_inside_the_overlay(qtbot):
    """The chip is right-aligned by its measured width (it was 8 px per character, and the
    bold text ran past the overlay's right edge: "clearance 2.5 mm · casin")."""
    from PySide6.QtGui import QColor

    w = EndoscopeView()
    qtbot.addWidget(w)
    w.resize(700, 420)
    w.show()
    w.show_clearance(view(2.5, section_gaps=(9.0, 9.0, 2.5)))
    overlay = w.overlay
    image = overlay.grab().toImage()
    orange = QColor(theme.WARNING)

    def is_chip(x: int, y: int) -> bool:
        c = image.pixelColor(x, y)
        return abs(c.red() - orange.red()) + abs(c.green() - orange.green()) < 60 and (
            abs(c.blue() - orange.blue()) < 60
        )

    y = int(10 * image.devicePixelRatio())  # the chip's top border
    xs = [x for x in range(image.width()) if is_chip(x, y)]
    assert xs, "no chip border found"
    assert max(xs) < image.width() - 4  # its right end is inside, with the margin
