"""Inspection report: every capture listed, images embedded, marks as SVG, findings per stage."""

from __future__ import annotations

import base64
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_inspection import IMAGE, make_snapshot

from ppcm_gui.inspection import (
    InspectionError,
    Mark,
    Observation,
    PlanPoint,
    SessionInfo,
    SessionStore,
)
from ppcm_gui.inspection.report import (
    MARK_BGR,
    burn_marks,
    marks_svg,
    report_html,
    stage_findings,
    write_report,
)


class _Tree(HTMLParser):
    """Collects tags with attributes and the text of every stage row."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str]]] = []
        self.stage_rows: dict[str, str] = {}
        self._stage: str | None = None

    def handle_starttag(self, tag, attrs):
        a = {k: v or "" for k, v in attrs}
        self.tags.append((tag, a))
        if tag == "tr" and a.get("class") == "stage":
            self._stage = a["data-stage"]
            self.stage_rows[self._stage] = ""

    def handle_endtag(self, tag):
        if tag == "tr":
            self._stage = None

    def handle_data(self, data):
        if self._stage is not None:
            self.stage_rows[self._stage] += data

    def find(self, tag: str, **attrs: str) -> list[dict[str, str]]:
        return [
            a for t, a in self.tags if t == tag and all(a.get(k) == v for k, v in attrs.items())
        ]


def parse(text: str) -> _Tree:
    tree = _Tree()
    tree.feed(text)
    return tree


@pytest.fixture
def session(tmp_path):
    plan = (PlanPoint("R1", 3, "LE"), PlanPoint("S1", None, "TE"), PlanPoint("R2", 0, "tip"))
    s = SessionStore(tmp_path).create(SessionInfo("ESN-42", "HPC", operator="Q <op>", plan=plan))
    s.set_current_point(0)
    a = s.capture(IMAGE, make_snapshot())
    b = s.capture(IMAGE, make_snapshot())
    s.set_current_point(1)
    c = s.capture(IMAGE)
    s.set_current_point(None)
    d = s.capture(IMAGE)  # unplanned, session default stage ""
    marks = (Mark("line", 2, 3, 40, 30), Mark("rect", 5, 5, 20, 25), Mark("arrow", 60, 40, 30, 20))
    s.set_observation(a.sidecar, Observation("nick", "LE nick <b>0.4 mm</b>", marks))
    s.set_observation(c.sidecar, Observation("no_finding", "clean"))
    return s, (a, b, c, d)


def test_report_lists_every_capture_with_embedded_original(session):
    s, caps = session
    path = write_report(s)
    text = path.read_text(encoding="utf-8")
    tree = parse(text)
    assert [a["data-image"] for a in tree.find("div", **{"class": "capture"})] == [
        c.image for c in caps
    ]
    imgs = tree.find("img")
    assert len(imgs) == len(caps)
    for img, cap in zip(imgs, caps, strict=True):
        prefix = "data:image/png;base64,"
        assert img["src"].startswith(prefix)  # self-contained: no external files
        assert base64.b64decode(img["src"][len(prefix) :]) == (s.folder / cap.image).read_bytes()
    assert not re.search(r'(src|href)="(?!data:|#)', text)
    assert "ESN-42" in text and "<b>0.4 mm</b>" not in text and "Q &lt;op&gt;" in text


def test_marks_are_svg_over_the_image(session):
    s, _ = session
    tree = parse(report_html(s))
    svgs = tree.find("svg")
    assert len(svgs) == 1 and svgs[0]["viewbox"] == f"0 0 {IMAGE.shape[1]} {IMAGE.shape[0]}"
    lines = tree.find("line", **{"class": "mark line"})
    assert [(float(x["x1"]), float(x["y2"])) for x in lines] == [(2.0, 30.0)]
    assert len(tree.find("rect", **{"class": "mark rect"})) == 1
    arrows = tree.find("line", **{"class": "mark arrow"})
    assert len(arrows) == 1 and arrows[0]["marker-end"] == "url(#ah)"


def test_findings_per_stage_and_plan_coverage(session):
    s, (a, *_) = session
    tree = parse(report_html(s))
    rows = tree.stage_rows
    assert list(rows)[:3] == ["R1", "S1", "R2"]  # every planned stage, in plan order
    assert "nick" in rows["R1"] and a.image in rows["R1"]
    assert rows["S1"] == "S1Found satisfactory"  # inspected, nothing found
    assert rows["R2"] == "R2Not inspected"  # planned, never captured: not "satisfactory"
    assert rows[""] == "unspecifiedFound satisfactory"  # the unplanned capture has no stage
    assert {k: [c.image for c in v] for k, v in stage_findings(s).items()} == {
        "R1": [a.image],
        "S1": [],
        "R2": [],
        "": [],
    }
    text = report_html(s)
    assert "2 of 3 planned points visited; 1 unplanned captures." in text
    plan_rows = tree.find("tr", **{"class": "plan-point"})
    assert len(plan_rows) == 3 and text.count("NOT VISITED") == 1


def test_unreadable_sidecar_and_missing_image_still_report(session):
    s, (a, b, *_) = session
    (s.folder / b.sidecar).write_text("{broken")
    (s.folder / a.image).unlink()
    text = report_html(s)
    assert "image missing" in text and "not valid JSON" in text
    assert len(parse(text).find("div", **{"class": "capture"})) == len(s.captures)


def test_empty_session_report(tmp_path):
    s = SessionStore(tmp_path).create(SessionInfo("E", "fan"))
    text = report_html(s)
    assert "No captures." in text and "No plan" in text


@settings(max_examples=30, deadline=None)
@given(
    st.sampled_from(["line", "rect", "arrow"]),
    st.integers(5, 58),
    st.integers(5, 42),
    st.integers(5, 58),
    st.integers(5, 42),
)
def test_burnt_marks_cover_their_geometry_and_leave_the_original(kind, x0, y0, x1, y1):
    img = np.zeros((48, 64, 3), np.uint8)
    out = burn_marks(img, (Mark(kind, x0, y0, x1, y1),))
    assert not img.any()  # the original is untouched
    hit = np.all(out == MARK_BGR, axis=2)
    # the start point is on every kind of mark; rectangles also cover the opposite corners
    corners = [(x0, y0)] + ([(x1, y0), (x0, y1)] if kind == "rect" else [])
    for x, y in corners:
        assert hit[max(0, y - 1) : y + 2, max(0, x - 1) : x + 2].any()


def test_marks_svg_counts():
    marks = tuple(Mark(k, 1, 1, 9, 9) for k in ("line", "rect", "arrow", "line"))
    svg = marks_svg(marks, 10, 10)
    assert svg.count('class="mark') == 4 and svg.count("<text") == 4


def test_pdf_report(qapp, session, tmp_path):
    from ppcm_gui.widgets.report_pdf import write_report_pdf

    s, _ = session
    try:
        path = write_report_pdf(s, tmp_path / "r.pdf")
    except ImportError as exc:  # pragma: no cover - Qt without PDF support
        pytest.skip(f"Qt cannot print PDF here: {exc}")
    data = Path(path).read_bytes()
    assert data.startswith(b"%PDF-") and data.rstrip().endswith(b"%%EOF")
    assert len(data) > 5000  # text plus four images
    assert data.count(b"/Subtype /Image") + data.count(b"/Subtype/Image") >= 3


def test_lone_surrogates_never_break_the_report(session, tmp_path):
    """Session files refuse them on load; text that reaches the report anyway is escaped."""
    s, _ = session
    object.__setattr__(s.info, "esn", "E\ud800")  # bypass validation, as a future caller might
    path = write_report(s, tmp_path / "r.html")
    assert "E\\ud800" in path.read_text(encoding="utf-8")


# ----------------------------------------------------------------- MRO report (issue 17)


def test_header_carries_engine_model_esn_work_order_scope_and_percent(tmp_path):
    info = SessionInfo(
        "ESN-7",
        "HPT",
        engine_model="V2500-A5",
        work_order="WO-2026-0412",
        scope="HPT stage 1 blades, LE and tip",
        percent_inspected=85,
    )
    s = SessionStore(tmp_path).create(info)
    text = report_html(s)
    for words in ("V2500-A5", "ESN-7", "WO-2026-0412", "HPT stage 1 blades, LE and tip"):
        assert words in text
    assert 'Percent of component inspected</th><td id="percent">85 %' in text
    assert "not stated" in report_html(SessionStore(tmp_path / "b").create(SessionInfo("E", "fan")))


def test_findings_carry_disposition_limit_inspector_licence_and_sign_off(session):
    s, (a, b, *_) = session
    obs = Observation("nick", "LE nick", (), "monitor", "EM 72-41-00 fig 601: nick <= 0.5 mm")
    s.set_observation(
        a.sidecar, obs.sign_off("A. Inspector", "EASA-66-B1-1234", "2026-12-17T10:00:00+00:00")
    )
    s.set_observation(b.sidecar, Observation("crack", "tip crack"))
    tree = parse(report_html(s))
    text = report_html(s)
    assert "monitor (limit: EM 72-41-00 fig 601: nick &lt;= 0.5 mm)" in text
    assert "A. Inspector, licence EASA-66-B1-1234" in text
    assert "2026-12-17 (2026-12-17T10:00:00+00:00)" in text
    assert text.count("NOT SIGNED OFF") == 1 and "not dispositioned" in text  # b is open
    assert "1 of 2 findings dispositioned and signed off" in text
    assert "monitor (limit" in tree.stage_rows["R1"]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"disposition": "scrap", "limit": "x"}, "disposition = 'scrap': allowed serviceable"),
        ({"disposition": "monitor"}, "name the limit it was judged against"),
        ({"signed_off_utc": "2026-12-17T10:00:00"}, "sign-off needs inspector, licence, disp"),
        ({"signed_off_utc": "yesterday", "inspector": "a", "licence": "1"}, "ISO date-time"),
    ],
)
def test_dispositions_and_sign_offs_are_validated(kwargs, match):
    with pytest.raises(InspectionError, match=match):
        Observation("crack", **kwargs)


def test_version_1_session_and_old_sidecars_still_load(session):
    import json

    from ppcm_gui.inspection import SESSION_FILE, Session

    s, (a, *_) = session
    path = s.folder / SESSION_FILE
    data = json.loads(path.read_text())
    data["version"] = 1
    for key in ("engine_model", "work_order", "scope", "percent_inspected"):
        del data[key]
    path.write_text(json.dumps(data))
    side = s.folder / a.sidecar
    sd = json.loads(side.read_text())
    sd["observation"] = {"classification": "nick", "comment": "old", "marks": []}
    side.write_text(json.dumps(sd))
    again = Session.load(s.folder)
    assert again.info.engine_model == "" and again.info.percent_inspected is None
    assert "not dispositioned" in report_html(again)
    again.save()
    assert json.loads(path.read_text())["version"] == 2


def test_unknown_blade_reads_unknown_and_can_be_set(session):
    s, (_, _, c, _) = session
    assert c.blade is None  # plan point "any blade"
    text = report_html(s)
    assert "blade ?" not in text and "blade -," not in text and "blade unknown" in text
    s.set_blade(c.sidecar, 12)
    from ppcm_gui.inspection import Session, read_sidecar

    assert read_sidecar(s.folder / c.sidecar)["inspection"]["blade"] == 12
    assert [r.blade for r in Session.load(s.folder).captures if r.image == c.image] == [12]
    assert (s.folder / c.image).exists()  # the original keeps its name
    with pytest.raises(InspectionError, match="blade = -1"):
        s.set_blade(c.sidecar, -1)


def test_re_signing_an_unchanged_verdict_keeps_its_date():
    first = Observation("nick", "", (), "serviceable", "limit A").sign_off("A", "L1", "2026-01-01")
    again = Observation("nick", "new comment", (), "serviceable", "limit A", "A", "L1")
    assert again.signed_like(first, True).signed_off_utc == "2026-01-01"
    changed = Observation("nick", "", (), "monitor", "limit A", "A", "L1").signed_like(first, True)
    assert changed.signed_off and changed.signed_off_utc != "2026-01-01"
    assert not again.signed_like(first, False).signed_off


def test_report_job_reports_progress_and_any_failure(session, monkeypatch):
    import ppcm_gui.inspection.report as report
    from ppcm_gui.inspection.report_job import ReportJob

    s, caps = session
    seen, done = [], []
    job = ReportJob(
        s, "html", on_progress=lambda a, b: seen.append((a, b)), on_done=lambda *r: done.append(r)
    )
    assert job.start().join(60) and not job.error and job.result.is_file()
    assert seen[-1] == (len(caps), len(caps)) and done == [(job.result, "")]

    def broken(*_a, **_k):
        raise RuntimeError("Qt went away")

    monkeypatch.setattr(report, "write_report", broken)
    failed = ReportJob(s, "html", on_done=lambda *r: done.append(r)).start()
    assert failed.join(60) and done[-1] == (None, "HTML report failed: Qt went away")
    with pytest.raises(InspectionError, match="report kind = 'docx'"):
        ReportJob(s, "docx")
