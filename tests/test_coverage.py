"""Coverage per stage: the model from the session, the report section, the ring widget."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PySide6.QtCore import Qt

from ppcm_gui.inspection import Observation, SessionInfo, SessionStore
from ppcm_gui.inspection.report import report_html
from ppcm_gui.survey.capture import survey_capture
from ppcm_gui.survey.coverage import (
    CAPTURED,
    FLAGGED,
    MISSING,
    ring_svg,
    slot_wedge,
    stage_coverage,
    surveyed_blade_counts,
)
from ppcm_gui.survey.report_section import _ranges
from ppcm_gui.widgets.coverage import CoverageRing

IMG = np.full((24, 32, 3), 120, np.uint8)


@pytest.fixture
def session(tmp_path):
    s = SessionStore(tmp_path).create(SessionInfo("E9", "HPC"))
    for b in (0, 1, 2, 5, 7):
        survey_capture(s, IMG, None, stage="R1", blade=b, location="LE", survey={"blade_count": 10})
    flagged = next(r for r in s.captures if r.blade == 5)
    s.set_observation(flagged.sidecar, Observation("nick", "LE nick"))
    s.capture(IMG)  # a free capture: no blade, not in any ring
    return s


def test_stage_coverage_and_blade_counts(session):
    assert surveyed_blade_counts(session) == {"R1": 10}
    cov = stage_coverage(session, "R1", 10)
    assert cov.blades(CAPTURED) == (0, 1, 2, 7)
    assert cov.blades(FLAGGED) == (5,)
    assert cov.blades(MISSING) == (3, 4, 6, 8, 9)
    assert cov.seen == 5 and cov.slots[5].image.endswith(".png")
    assert stage_coverage(session, "R1", 10, location="TE").seen == 0


def test_report_has_a_survey_section_with_ring_count_and_flagged_first(session):
    html = report_html(session)
    sec = html[html.index("Blade-by-blade surveys") : html.index("<h2>Captures</h2>")]
    assert 'data-seen="5"' in sec and "5 of 10" in sec
    assert sec.index("Flagged") < sec.index("Missing")
    assert "blade 5 LE: nick" in sec and "3-4, 6, 8-9" in sec
    assert sec.count("<path") == 10 and 'data-status="flagged"' in sec


def test_no_survey_no_section(tmp_path):
    s = SessionStore(tmp_path).create(SessionInfo("E9", "HPC"))
    s.capture(IMG)
    assert "Blade-by-blade" not in report_html(s)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 50), unique=True).map(sorted))
def test_ranges_round_trip(blades):
    text = _ranges(tuple(blades))
    back = []
    for part in filter(None, text.split(", ")):
        a, _, b = part.partition("-")
        back += range(int(a), int(b or a) + 1)
    assert back == blades


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 200), st.data())
def test_slots_tile_the_ring_clockwise_from_the_top(n, data):
    b = data.draw(st.integers(0, n - 1))
    start, span = slot_wedge(b, n, gap=0.0)
    centre_clockwise = (90.0 - (start + 0.5 * span)) % 360.0
    assert centre_clockwise == pytest.approx((b * 360.0 / n) % 360.0, abs=1e-9)
    assert span == pytest.approx(360.0 / n)


def test_ring_widget_click_opens_the_image_or_asks_for_a_reshoot(qtbot, session):
    ring = CoverageRing()
    qtbot.addWidget(ring)
    ring.resize(240, 240)
    ring.show()
    cov = stage_coverage(session, "R1", 10)
    ring.set_coverage(cov, current=3)
    assert "5 of 10" in ring.toolTip()
    for b in range(10):
        assert ring.blade_at(ring.slot_centre(b)) == b
    with qtbot.waitSignal(ring.imageRequested) as sig:
        qtbot.mouseClick(ring, Qt.MouseButton.LeftButton, pos=ring.slot_centre(5).toPoint())
    assert sig.args == [cov.slots[5].image]
    with qtbot.waitSignal(ring.reshootRequested) as sig:
        qtbot.mouseClick(ring, Qt.MouseButton.LeftButton, pos=ring.slot_centre(4).toPoint())
    assert sig.args == [4]
    ring.grab()  # paints
    assert ring_svg(cov).count('data-status="missing"') == 5
