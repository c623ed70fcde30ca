"""Measure mode widget: clicks on view A become marks in image pixels; the result is in mm."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from PySide6.QtCore import QPoint, Qt

sys.path.insert(0, str(Path(__file__).resolve().parent))

from test_measurement_stereo import _rendered_pair

from ppcm_gui.widgets.measure import MeasureView


def test_clicks_become_marks_and_a_length_in_mm(qtbot):
    pair, uv_a, _, _ = _rendered_pair(1, 0.1)
    view = MeasureView(pair)
    qtbot.addWidget(view)
    view.resize(660, 460)
    view.show()
    qtbot.waitExposed(view)
    assert view.measure() is None and "at least 2" in view.result.text()
    for uv in (uv_a, uv_a + np.array([0.0, 40.0])):
        pos = view.canvas.to_widget(*uv)
        qtbot.mouseClick(
            view.canvas, Qt.MouseButton.LeftButton, pos=QPoint(round(pos.x()), round(pos.y()))
        )
    marks = np.array(view.canvas.marks)
    assert len(marks) == 2
    np.testing.assert_allclose(marks[0], uv_a, atol=1.5)  # one widget pixel ~ 2 image pixels
    with qtbot.waitSignal(view.measured) as sig:
        view.measure_button.click()
    res = sig.args[0]
    assert res.unit == "mm" and res.value > 0 and "mm" in view.result.text()
    view.clear_button.click()
    assert view.canvas.marks == []


def test_annotation_view_shows_the_capture_measurement_in_mm(qtbot, tmp_path):
    from ppcm_gui.inspection import SessionInfo, SessionStore
    from ppcm_gui.measurement.measure import PointSet
    from ppcm_gui.measurement.record import sidecar_entry
    from ppcm_gui.widgets.observation import ObservationDialog

    pair, uv_a, _, _ = _rendered_pair(1, 0.1)
    ps = PointSet.mark(pair, np.stack([uv_a, uv_a + np.array([0.0, 40.0])]))
    res = ps.length()
    session = SessionStore(tmp_path).create(SessionInfo("ESN-7", "HPC"))
    rec = session.capture(pair.image_a, extra={"measurement": sidecar_entry("p.json", ps, [res])})
    dlg = ObservationDialog(session.folder / rec.image, session)
    qtbot.addWidget(dlg)
    assert f"length {res.value:.2f} ± {res.plus_minus:.2f} mm" in dlg.where.text()
