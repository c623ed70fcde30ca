"""Inspection widgets with pytest-qt: session dialog, plan dock, annotation round trip."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
from PySide6.QtCore import QPoint, QPointF, Qt, QTimer
from PySide6.QtGui import QDesktopServices
from PySide6.QtWidgets import QApplication, QDialog, QDialogButtonBox, QMessageBox

from ppcm_gui.inspection import (
    Mark,
    Observation,
    PlanPoint,
    Session,
    SessionInfo,
    SessionStore,
    read_observation,
)
from ppcm_gui.widgets.inspection import (
    FREE,
    InspectionDock,
    ObservationDialog,
    SessionDialog,
    annotate_capture,
)

IMAGE = np.random.default_rng(3).integers(0, 256, (240, 320, 3), dtype=np.uint8)


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture
def session(tmp_path) -> Session:
    plan = (PlanPoint("3", 17, "LE"), PlanPoint("3", 18, "TE"), PlanPoint("4", None, "tip"))
    return SessionStore(tmp_path).create(SessionInfo("ESN77", "HPC", "3", plan=plan))


def test_session_dialog_builds_validated_info(qtbot):
    dlg = SessionDialog()
    qtbot.addWidget(dlg)
    dlg.esn.setText(" ESN 1234 ")
    dlg.module.setCurrentText("HPT")
    dlg.stage.setText("1")
    dlg.operator.setText("J. Doe")
    dlg.add_point(PlanPoint("1", 5, "PS", "burn check"))
    dlg.add_point()
    dlg.accept()
    assert dlg.result() == QDialog.DialogCode.Accepted
    info = dlg.info
    assert (info.esn, info.module, info.stage, info.operator) == ("ESN 1234", "HPT", "1", "J. Doe")
    assert info.plan == (PlanPoint("1", 5, "PS", "burn check"), PlanPoint("1", None, "LE"))


def test_session_dialog_keeps_open_and_names_the_bad_field(qtbot):
    dlg = SessionDialog()
    qtbot.addWidget(dlg)
    dlg.esn.setText("E")
    dlg.add_point(PlanPoint("2", 1, "LE"))
    dlg.plan.cellWidget(0, 1).setText("seven")
    dlg.accept()
    assert dlg.info is None and dlg.result() != QDialog.DialogCode.Accepted
    assert "plan point 1" in dlg.error.text() and "'seven'" in dlg.error.text()
    dlg.plan.cellWidget(0, 1).setText("7")
    dlg.esn.setText("  ")
    dlg.accept()
    assert "esn" in dlg.error.text() and dlg.info is None


def test_dock_reopens_session_and_tracks_the_plan(qtbot, session):
    dock = InspectionDock(SessionStore(session.folder.parent))
    qtbot.addWidget(dock)
    with qtbot.waitSignal(dock.sessionChanged) as sig:
        again = dock.panel.reopen_last()
    assert sig.args[0] is again and again.folder == session.folder
    panel = dock.panel
    assert panel.points.count() == 1 + len(session.plan)
    with qtbot.waitSignal(dock.currentPointChanged) as sig:
        panel.select_point(1)
    assert sig.args == [1] and again.current_point == 1
    assert "stg3_B018_TE" in panel.header.text()
    again.capture(IMAGE)
    panel.refresh()
    assert panel.points.item(2).text().startswith("✓")
    assert panel.points.item(1).text().startswith("○")
    panel.next_point()  # first unvisited after point 2 (index 1), wrapping: index 2
    assert again.current_point == 2
    panel.next_point()
    assert again.current_point == 0
    with qtbot.waitSignal(dock.currentPointChanged) as sig:
        panel.select_point(FREE)
    assert sig.args == [FREE] and again.current_point is None
    assert SessionStore(session.folder.parent).reopen_last().current_point is None
    with qtbot.waitSignal(dock.reportWritten) as sig:
        panel.btn_report.click()
    assert Path(sig.args[0]).is_file() and Path(sig.args[0]).parent == session.folder
    panel.close_session()
    assert dock.session is None and not panel.btn_report.isEnabled()
    assert SessionStore(session.folder.parent).reopen_last() is None


def _drag(qtbot, canvas, a: QPoint, b: QPoint) -> None:
    vp = canvas.viewport()
    qtbot.mousePress(vp, Qt.MouseButton.LeftButton, pos=a)
    qtbot.mouseMove(vp, b)
    qtbot.mouseRelease(vp, Qt.MouseButton.LeftButton, pos=b)


def test_annotation_dialog_round_trip(qtbot, session):
    session.set_current_point(0)
    rec = session.capture(IMAGE)
    png = session.folder / rec.image
    before = digest(png)
    dlg = ObservationDialog(png, session)
    qtbot.addWidget(dlg)
    dlg.show()
    qtbot.waitExposed(dlg)
    canvas = dlg.canvas
    target = (30.0, 40.0, 250.0, 200.0)  # image pixels
    a = canvas.mapFromScene(QPointF(*target[:2]))
    b = canvas.mapFromScene(QPointF(*target[2:]))
    _drag(qtbot, canvas, a, b)
    assert len(canvas.marks) == 1
    m = canvas.marks[0]
    tol = 1.5 / canvas.transform().m11()  # one screen pixel of rounding, in image pixels
    assert m.kind == "line"
    assert (m.x0, m.y0, m.x1, m.y1) == pytest.approx(target, abs=tol)
    assert m.length_px == pytest.approx(np.hypot(220, 160), abs=2 * tol)
    rect_button = next(b for b in dlg.tool_buttons.buttons() if b.text() == "Rectangle")
    rect_button.click()
    _drag(qtbot, canvas, QPoint(60, 60), QPoint(120, 100))
    qtbot.mouseClick(canvas.viewport(), Qt.MouseButton.LeftButton, pos=QPoint(70, 70))  # no mark
    assert [m.kind for m in canvas.marks] == ["line", "rect"]
    assert "px" in dlg.mark_list.text()
    dlg.classification.setCurrentIndex(dlg.classification.findData("crack"))
    dlg.comment.setPlainText("crack from the tip, ~1.5 mm")
    expected = dlg.observation()
    dlg.findChild(QDialogButtonBox).button(QDialogButtonBox.StandardButton.Save).click()
    assert dlg.result() == QDialog.DialogCode.Accepted
    assert read_observation(session.folder / rec.sidecar) == expected
    assert session.captures[0].classification == "crack"
    assert digest(png) == before  # the original is never modified
    # reopening shows what was saved
    dlg2 = ObservationDialog(session.folder / rec.sidecar, session)
    qtbot.addWidget(dlg2)
    assert dlg2.observation() == expected
    dlg2.canvas.undo()
    assert len(dlg2.canvas.marks) == 1


def test_drag_outside_the_image_is_clamped(qtbot, session):
    rec = session.capture(IMAGE)
    dlg = ObservationDialog(session.folder / rec.image)
    qtbot.addWidget(dlg)
    dlg.show()
    qtbot.waitExposed(dlg)
    vp = dlg.canvas.viewport()
    _drag(qtbot, dlg.canvas, QPoint(5, 5), QPoint(vp.width() - 1, vp.height() - 1))
    m = dlg.canvas.marks[0]
    assert min(m.x0, m.x1) >= 0 and max(m.x0, m.x1) <= 320
    assert min(m.y0, m.y1) >= 0 and max(m.y0, m.y1) <= 240


def _answer_modal(accept: bool) -> None:
    def go() -> None:
        w = QApplication.activeModalWidget()
        if w is None:
            QTimer.singleShot(10, go)
            return
        if accept:
            w.classification.setCurrentIndex(1)
            w.accept()
        else:
            w.reject()

    QTimer.singleShot(0, go)


def test_annotate_capture_returns_whether_saved(qtbot, session):
    rec = session.capture(IMAGE)
    side = session.folder / rec.sidecar
    _answer_modal(accept=False)
    assert annotate_capture(None, session.folder / rec.image, session) is False
    assert read_observation(side) == Observation()
    _answer_modal(accept=True)
    assert annotate_capture(None, session.folder / rec.image, session) is True
    assert read_observation(side).classification == "nick"


def test_annotate_capture_with_broken_sidecar_warns(qtbot, session, monkeypatch):
    rec = session.capture(IMAGE)
    (session.folder / rec.sidecar).write_text("[1, 2]")
    shown = []
    monkeypatch.setattr(QMessageBox, "warning", lambda *a: shown.append(a[2]))
    assert annotate_capture(None, session.folder / rec.image) is False
    assert shown and "expected a JSON object" in shown[0]
    assert (session.folder / rec.sidecar).read_text() == "[1, 2]"


def test_existing_marks_are_drawn(qtbot, session):
    rec = session.capture(IMAGE)
    obs = Observation("dent", "", (Mark("arrow", 10, 10, 100, 80), Mark("line", 0, 0, 30, 40)))
    session.set_observation(rec.sidecar, obs)
    dlg = ObservationDialog(session.folder / rec.image, session)
    qtbot.addWidget(dlg)
    drawn = [it for it in dlg.canvas.scene().items() if it is not dlg.canvas.pixmap]
    assert len(drawn) == 3  # arrow path, line path, the line's length label
    assert "50 px" in dlg.mark_list.text()


# ------------------------------------------------- MRO fields, report job (issue 17)


def test_session_dialog_takes_engine_model_work_order_scope_and_percent(qtbot):
    dlg = SessionDialog()
    qtbot.addWidget(dlg)
    dlg.esn.setText("E1")
    dlg.engine_model.setText("V2500-A5")
    dlg.work_order.setText("WO-9")
    dlg.scope.setText("HPC stages 3-5")
    dlg.percent.setText("lots")
    dlg.accept()
    assert dlg.info is None and "percent inspected = 'lots'" in dlg.error.text()
    dlg.percent.setText("75 %")
    dlg.accept()
    info = dlg.info
    assert (info.engine_model, info.work_order, info.scope) == (
        "V2500-A5",
        "WO-9",
        "HPC stages 3-5",
    )
    assert info.percent_inspected == 75.0


def test_report_is_written_off_the_gui_thread_with_progress_and_a_notice(
    qtbot, session, monkeypatch
):
    import threading

    import ppcm_gui.inspection.report as report

    for _ in range(3):
        session.capture(IMAGE)
    dock = InspectionDock(SessionStore(session.folder.parent))
    qtbot.addWidget(dock)
    panel = dock.panel
    panel.set_session(session)
    gate, threads = threading.Event(), []
    real = report.write_report

    def held(sess, path=None, progress=None):
        threads.append(threading.current_thread())
        assert gate.wait(30)
        return real(sess, path, progress)

    monkeypatch.setattr(report, "write_report", held)
    job = panel.write_report("html")
    qtbot.waitUntil(lambda: bool(threads), timeout=10000)
    assert threads[0] is not threading.main_thread()  # the GUI thread stays free meanwhile
    assert panel.report_running and not panel.btn_report.isEnabled()
    assert not panel.btn_pdf.isEnabled() and panel.write_report("pdf") is None  # one at a time
    assert not panel.progress.isHidden()
    seen = []
    panel.progress.valueChanged.connect(seen.append)
    with qtbot.waitSignal(dock.reportWritten, timeout=30000) as sig:
        gate.set()
    assert job.result == Path(sig.args[0]) and job.result.is_file()
    assert 3 in seen and panel.progress.isHidden() and panel.btn_report.isEnabled()
    assert not panel.notice.isHidden() and str(job.result) in panel.notice.text.text()
    opened = []
    monkeypatch.setattr(QDesktopServices, "openUrl", lambda url: opened.append(url) or True)
    panel.notice.btn_open.click()
    assert [u.toLocalFile() for u in opened] == [str(job.result)]
    qtbot.wait(50)
    assert not panel.notice.isHidden()  # stays until dismissed
    panel.notice.btn_dismiss.click()
    assert panel.notice.isHidden()


def test_pdf_report_from_the_dock(qtbot, session):
    session.capture(IMAGE)
    dock = InspectionDock(SessionStore(session.folder.parent))
    qtbot.addWidget(dock)
    dock.panel.set_session(session)
    with qtbot.waitSignal(dock.reportWritten, timeout=60000) as sig:
        dock.panel.btn_pdf.click()
    path = Path(sig.args[0])
    assert path.suffix == ".pdf" and path.read_bytes().startswith(b"%PDF-")


def test_a_failed_report_says_why_and_offers_nothing_to_open(qtbot, session, monkeypatch):
    import ppcm_gui.inspection.report as report

    def fail(*_a, **_k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(report, "write_report", fail)
    dock = InspectionDock(SessionStore(session.folder.parent))
    qtbot.addWidget(dock)
    dock.panel.set_session(session)
    dock.panel.write_report("html")
    qtbot.waitUntil(lambda: not dock.panel.notice.isHidden(), timeout=30000)
    assert "HTML report failed" in dock.panel.notice.text.text()
    assert "No space left" in dock.panel.notice.text.text()
    assert dock.panel.notice.btn_open.isHidden() and dock.panel.btn_report.isEnabled()


def test_annotation_shows_unknown_blade_lets_it_be_set_and_signs_off(qtbot, session):
    session.set_current_point(2)  # plan point "4", any blade
    rec = session.capture(IMAGE)
    dlg = ObservationDialog(session.folder / rec.image, session)
    qtbot.addWidget(dlg)
    assert "blade unknown" in dlg.where.text() and "None" not in dlg.where.text()
    dlg.blade.setText("23")
    dlg.classification.setCurrentIndex(dlg.classification.findData("crack"))
    dlg.disposition.setCurrentIndex(dlg.disposition.findData("unserviceable"))
    dlg.limit.setText("EM 72-41 fig 601: no cracks")
    dlg.inspector.setText("A. Inspector")
    dlg.licence.setText("B1-1234")
    dlg.sign.setChecked(True)
    dlg.accept()
    assert dlg.result() == QDialog.DialogCode.Accepted, dlg.error.text()
    obs = read_observation(session.folder / rec.sidecar)
    assert (obs.disposition, obs.licence) == ("unserviceable", "B1-1234") and obs.signed_off
    assert [c.blade for c in session.captures] == [23]
    again = ObservationDialog(session.folder / rec.image, session)
    qtbot.addWidget(again)
    assert "blade 23" in again.where.text() and again.sign.isChecked()
    assert again.observation().signed_off_utc == obs.signed_off_utc  # unchanged: same date


def test_sign_off_without_licence_is_refused_in_the_dialog(qtbot, session):
    rec = session.capture(IMAGE)
    dlg = ObservationDialog(session.folder / rec.image, session)
    qtbot.addWidget(dlg)
    dlg.classification.setCurrentIndex(dlg.classification.findData("nick"))
    dlg.sign.setChecked(True)
    dlg.accept()
    assert dlg.result() != QDialog.DialogCode.Accepted
    assert "sign-off needs" in dlg.error.text() and "licence" in dlg.error.text()
    assert read_observation(session.folder / rec.sidecar) == Observation()
