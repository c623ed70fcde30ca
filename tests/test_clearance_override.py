"""Robot > Allow contact: the explicit, logged clearance override from the console."""

from __future__ import annotations

import pytest

pytest.importorskip("pytestqt")

from ppcm_gui.core import commands as cmd
from ppcm_gui.core.snapshot import ClearanceView

VIEW = ClearanceView(
    gap_mm=2.0,
    point=(0.0, 0.0, 150.0),
    surface_point=(0.0, 2.0, 150.0),
    object="R1 blade 3",
    section_gap_mm=(9.0, 9.0, 2.0),
    scale=0.5,
    margin_mm=3.0,
    stop_gap_mm=1.0,
    override=False,
)


def _overrides(worker) -> list:
    return [c for c in worker.commands if isinstance(c, cmd.ClearanceOverride)]


def test_allow_contact_asks_a_reason_sends_it_and_follows_the_worker(fake_console, qtbot):
    w, worker = fake_console.window, fake_console.workers[-1]
    act = w.act_override
    with worker._lock:
        worker.clearance = None
    qtbot.waitUntil(lambda: not act.isEnabled())  # no engine model: nothing to override
    with worker._lock:
        worker.clearance = VIEW
    qtbot.waitUntil(act.isEnabled)
    assert not act.isChecked()

    w.ask_override_reason = lambda: ""  # cancelled / empty: nothing sent
    act.trigger()
    assert not act.isChecked() and _overrides(worker) == []

    w.ask_override_reason = lambda: "touch the R1 leading edge with the probe"
    act.trigger()
    qtbot.waitUntil(lambda: _overrides(worker) != [])
    assert _overrides(worker)[-1] == cmd.ClearanceOverride(
        True, "touch the R1 leading edge with the probe"
    )
    qtbot.waitUntil(lambda: act.isChecked() and w.video.overlay.clearance is not None)
    qtbot.waitUntil(lambda: "OVERRIDE" in w.video.overlay.clearance[0])

    act.trigger()  # off again
    qtbot.waitUntil(lambda: len(_overrides(worker)) == 2)
    assert _overrides(worker)[-1].enabled is False
    qtbot.waitUntil(lambda: not act.isChecked() and "OVERRIDE" not in w.video.overlay.clearance[0])
    with worker._lock:
        worker.clearance = None
    qtbot.waitUntil(lambda: not act.isEnabled())


def test_the_override_follows_a_reconnected_worker(fake_console, qtbot):
    """A worker whose guard is overridden shows the action checked; one that is not (e.g. a
    new process after a reconnect) unchecks it, without sending anything."""
    w, worker = fake_console.window, fake_console.workers[-1]
    import dataclasses

    with worker._lock:
        worker.clearance = dataclasses.replace(VIEW, override=True)
    qtbot.waitUntil(w.act_override.isChecked)
    with worker._lock:
        worker.clearance = VIEW
    qtbot.waitUntil(lambda: not w.act_override.isChecked())
    assert _overrides(worker) == []
    with worker._lock:
        worker.clearance = None
