"""The GUI tick's pacer against a plain model of its promises, on virtual time."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.console.pacing import TickPacer

PERIOD = 0.030


def _run(gaps: list[float]) -> tuple[list[float], float]:
    pacer, now, ticks = TickPacer(PERIOD), 0.0, []
    for gap in gaps:
        if pacer.due(now):
            ticks.append(now)
        now += gap
    return ticks, now


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(1e-4, 0.012), min_size=1, max_size=2000))
def test_late_polls_do_not_slow_the_cadence(gaps):
    """Polled at least every 12 ms with any jitter, the ticks keep the 30 ms cadence: over
    T seconds at least floor((T - 12 ms) / 30 ms) ticks, and never more than T / 30 ms + 1."""
    ticks, end = _run(gaps)
    span = end - gaps[-1]  # the last poll's time
    assert len(ticks) <= span / PERIOD + 1 + 1e-9
    assert len(ticks) >= math.floor((span - 0.012) / PERIOD + 1e-9)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(1e-4, 0.012), max_size=200),
    st.floats(2 * PERIOD, 2.0),
    st.lists(st.floats(1e-4, 0.012), min_size=1, max_size=200),
)
def test_a_stall_does_not_fire_a_burst(before, stall, after):
    """After the GUI thread stalls two periods or more (so it is a period behind its slot),
    one tick runs and the next waits a whole period: no catch-up burst. Without a stall no
    window of one period ever holds more than two ticks (a late one and an on-time one)."""
    ticks, _ = _run([*before, stall, *after])
    stalled_at = sum(before) + stall  # the first poll after the stall
    later = [t for t in ticks if t >= stalled_at - 1e-12]
    assert later and later[0] == pytest.approx(stalled_at)
    if len(later) > 1:
        assert later[1] - later[0] >= PERIOD - 1e-9
    assert all(c - a >= PERIOD - 1e-9 for a, c in zip(ticks, ticks[2:], strict=False))


def test_slots_stay_on_the_grid_and_the_first_tick_is_at_once():
    pacer = TickPacer(PERIOD)
    assert pacer.due(10.0)  # the first call ticks
    assert not pacer.due(10.029)
    assert pacer.due(10.035)  # 5 ms late ...
    assert pacer.due(10.060)  # ... made up: the next slot is still 10.060
    assert not pacer.due(10.089)
    assert pacer.restarts == 0
    assert pacer.due(10.500) and pacer.restarts == 1  # stalled: the grid restarts from now
    assert not pacer.due(10.529) and pacer.due(10.530)


@pytest.mark.parametrize("bad", [0.0, -0.03, math.nan])
def test_a_bad_period_is_refused(bad):
    with pytest.raises(ValueError, match="tick period"):
        TickPacer(bad)
