"""``kill -9`` of the control process (issue 13): the console shows the loss at once and restarts.

A real ``WorkerProcess`` child (control loop + embedded simulator) under the real console,
offscreen. Waits are on conditions with generous timeouts (a loaded 2-core box), never on
durations.
"""

from __future__ import annotations

import logging
import os
import signal

import pytest
from PySide6.QtCore import Qt

from ppcm_gui.core import commands as cmd
from ppcm_gui.core.config import load_config

CONFIG = load_config(use_user_file=False)
WAIT_MS = 60_000


@pytest.fixture
def console(qapp_theme, tmp_path):
    from ppcm_gui.app import Console, ConsoleOptions
    from ppcm_gui.devices.camera_pattern import TestPatternSource

    c = Console(
        CONFIG,
        ConsoleOptions(
            settings_path=tmp_path / "settings.ini", capture_dir=tmp_path / "caps", scene="none"
        ),
        camera_source=TestPatternSource(64, 36, 10),
    )
    c.window.show()
    try:
        yield c
    finally:
        c.window.close()
        c.shutdown()


def test_kill_9_of_the_control_process_shows_the_loss_logs_once_and_restarts(
    console, qtbot, caplog
) -> None:
    w = console.window
    session = console.session
    assert not session.in_process
    qtbot.waitUntil(lambda: console.bridge.latest is not None, timeout=WAIT_MS)
    assert w.act_connect.text() == "Connected"
    old_pid = session.worker.pid
    caplog.set_level(logging.INFO)
    caplog.clear()

    os.kill(old_pid, signal.SIGKILL)
    qtbot.waitUntil(lambda: w.control_loss_banner.isVisible(), timeout=WAIT_MS)
    # shown at once: banner naming the loss, panels greyed, disconnected everywhere
    assert "CONTROL PROCESS LOST" in w.control_loss_banner.text.text()
    assert "SIGKILL" in w.control_loss_banner.text.text()
    assert "holds the robot" in w.control_loss_banner.text.text()
    for panel in (w.grippers, w.sections, w.tensions, w.arcs):
        assert not panel.isEnabled()
    assert w.act_connect.text() == "Disconnected" and not w.act_connect.isChecked()
    assert "CONTROL LOOP STOPPED" in w.status.link.text()
    assert "unknown" in w.status.faults.text() and w.status.loop.text() == "loop: —"

    # every command now refused, logged once, no traceback per command
    for _ in range(200):
        assert console.bridge.send(cmd.StopMotion()) is False
    w.emergency_stop()
    qtbot.wait(100)
    # (the worker's own last messages, e.g. a ride-through pause, may still arrive: not ours)
    records = [
        r
        for r in caplog.records
        if r.levelno >= logging.WARNING and not r.getMessage().startswith("refused/warning:")
    ]
    assert [r for r in records if r.exc_info] == []
    lost = [r for r in records if "control process lost" in r.getMessage()]
    assert len(lost) == 1, [r.getMessage() for r in records]
    assert len(records) <= 2, [r.getMessage() for r in records]

    # restart: a new control process, live again
    qtbot.mouseClick(w.control_loss_banner.button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(
        lambda: session.worker is not None and session.worker.is_alive(), timeout=WAIT_MS
    )
    assert session.worker.pid != old_pid
    qtbot.waitUntil(lambda: console.bridge.latest is not None, timeout=WAIT_MS)
    qtbot.waitUntil(lambda: not w.control_loss_banner.isVisible(), timeout=WAIT_MS)
    assert w.act_connect.text() == "Connected"
    for panel in (w.grippers, w.sections, w.tensions, w.arcs):
        assert panel.isEnabled()
    assert console.bridge.send(cmd.StopMotion()) is True
