"""Typed messages on the control-process pipes: each side dispatches by type and refuses
anything else (no tuple positions to misread)."""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import pickle

import pytest

from ppcm_gui.control import process
from ppcm_gui.control.messages import (
    Bye,
    CallReply,
    Ready,
    SendCommand,
    SimulatorCall,
    Snapshots,
    StopRequest,
)
from ppcm_gui.core import commands as cmd
from ppcm_gui.core.config import load_config

ALL = [
    SendCommand(cmd.StopMotion()),
    SimulatorCall(7, "sim_energy", (1,), {"x": 2}),
    StopRequest(1.5),
    Ready("virtual:x", True, 42),
    Snapshots([]),
    CallReply(7, value=3.0),
    CallReply(8, error=ValueError("no")),
    Bye("stopped", RuntimeError("why")),
]


@pytest.mark.parametrize("msg", ALL, ids=lambda m: type(m).__name__)
def test_every_message_pickles_and_is_frozen(msg):
    back = pickle.loads(pickle.dumps(msg))
    assert type(back) is type(msg)
    first = dataclasses.fields(msg)[0].name
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(msg, first, None)


class _Worker:
    def __init__(self) -> None:
        self.sent: list[object] = []

    def send(self, command: object) -> None:
        self.sent.append(command)

    def drain_snapshots(self) -> list:
        return []

    def is_alive(self) -> bool:
        return True


class _Sim:
    def sim_energy(self) -> float:
        return 1.25


def _pump(messages: list[object], simulator: object | None = None):
    cmd_r, cmd_w = multiprocessing.Pipe(duplex=False)
    evt_r, evt_w = multiprocessing.Pipe(duplex=False)
    for m in messages:
        cmd_w.send(m)
    worker = _Worker()
    try:
        result = process._pump(worker, simulator, os.getppid(), cmd_r, evt_w)
        replies = []
        while evt_r.poll(0):
            replies.append(evt_r.recv())
        return result, worker, replies
    finally:
        for c in (cmd_r, cmd_w, evt_r, evt_w):
            c.close()


def test_the_child_dispatches_commands_calls_and_stop_by_type():
    (reason, timeout), worker, replies = _pump(
        [
            SendCommand(cmd.StopMotion()),
            SimulatorCall(1, "sim_energy"),
            SimulatorCall(2, "stop"),  # not allow-listed
            StopRequest(2.0),
        ],
        _Sim(),
    )
    assert worker.sent == [cmd.StopMotion()]
    assert replies[0] == CallReply(1, value=1.25)
    assert replies[1].call_id == 2 and isinstance(replies[1].error, ValueError)
    assert "not allowed" in str(replies[1].error)
    assert reason == "stopped by the console" and timeout == pytest.approx(1.5)


def test_the_child_refuses_an_untyped_message():
    with pytest.raises(TypeError, match="unknown message tuple"):
        _pump([("cmd", cmd.StopMotion())])


def test_the_console_side_reports_an_untyped_message_as_bad():
    w = process.WorkerProcess(load_config(use_user_file=False))
    evt_r, evt_w = multiprocessing.Pipe(duplex=False)
    w._evt_r = evt_r
    evt_w.send(("snaps", []))
    try:
        w._feed()
    finally:
        evt_r.close()
        evt_w.close()
    assert "bad message from the control process" in w.exit_reason
    assert "unknown message tuple" in w.exit_reason
