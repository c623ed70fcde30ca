"""Real-time measures of the control loop: applied where permitted, refused cleanly, reported;
the headroom probe that lowers the rate on a host too slow for it."""

from __future__ import annotations

import gc
import itertools
import os
import threading

import pytest
from fakes import FakeStation, default_config

from ppcm_gui.control import realtime
from ppcm_gui.control.realtime import GarbageScheduler, RealtimeStatus, enter_realtime
from ppcm_gui.control.worker import FALLBACK_RATE_HZ, ControlWorker


def _in_thread(fn):
    out: list = []
    t = threading.Thread(target=lambda: out.append(fn()))
    t.start()
    t.join(10.0)
    return out[0]


def test_refused_measures_fall_back_and_say_why(monkeypatch):
    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(realtime, "_mlockall", lambda: (False, "Cannot allocate memory"))
    try:
        status = _in_thread(enter_realtime)
    finally:
        realtime.leave_realtime()
    assert status.policy == "normal" and not status.memory_locked
    assert "SCHED_FIFO refused: Operation not permitted" in status.summary
    assert "mlockall refused: Cannot allocate memory" in status.summary
    assert gc.isenabled()


@pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root or CAP_SYS_NICE")
def test_the_loop_thread_gets_sched_fifo_where_permitted(monkeypatch):
    monkeypatch.setattr(realtime, "_mlockall", lambda: (True, ""))  # do not lock the test run

    def apply_and_read():
        status = enter_realtime(priority=10)
        return status, os.sched_getscheduler(0), os.sched_getparam(0).sched_priority

    try:
        status, policy, prio = _in_thread(apply_and_read)
    finally:
        realtime.leave_realtime()
    assert (policy, prio) == (os.SCHED_FIFO, 10)
    assert status.summary.startswith("SCHED_FIFO 10, memory locked, GC in slack")
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # only that thread


def test_garbage_is_collected_only_in_slack_and_on_schedule(monkeypatch):
    runs: list[int] = []
    monkeypatch.setattr(gc, "collect", lambda gen=2: runs.append(gen))
    g = GarbageScheduler()
    period = 0.002
    for _ in range(realtime.GEN0_EVERY_TICKS - 1):
        assert g.maybe_collect(slack_s=period, period_s=period) is None
    assert g.maybe_collect(slack_s=0.1 * period, period_s=period) is None  # due, but no slack
    assert g.maybe_collect(slack_s=0.1 * period, period_s=period) is None
    assert runs == []
    assert g.maybe_collect(slack_s=period, period_s=period) == 0  # the first period with slack
    assert runs == [0]
    for _ in range(realtime.GEN1_EVERY_TICKS):
        g.maybe_collect(slack_s=period, period_s=period)
    assert 1 in runs and 2 not in runs


def test_status_off_names_the_reason():
    assert RealtimeStatus.off().summary == (
        "normal, memory not locked, GC normal (real-time off in the configuration)"
    )


def _worker():
    cfg = default_config()
    t = [100.0]
    station = FakeStation(cfg, auto=False, clock=lambda: t[0])
    return ControlWorker(cfg, station, backend="fake", model=station.model), station, t


def test_a_host_too_slow_for_the_rate_runs_at_the_fallback_rate_and_says_so():
    worker, station, t = _worker()
    period = 1 / worker.config.control.rate_hz
    assert not worker._probe_headroom([(0.9 * period, True)] * 250)  # one window: a transient
    assert worker.config.control.rate_hz == 500.0
    worker._probe_headroom([(0.9 * period, True)] * 250)  # the next too: every tick late
    assert worker.config.control.rate_hz == FALLBACK_RATE_HZ
    assert worker._period == pytest.approx(1 / FALLBACK_RATE_HZ)
    assert worker._snap_every == round(FALLBACK_RATE_HZ / worker.config.control.snapshot_rate_hz)
    for _ in range(50):  # the loop keeps controlling at the lower rate
        worker.tick(t[0])
        station.advance(worker._period)
        t[0] += worker._period
    snap = worker.drain_snapshots()[-1]
    assert "running at 250 Hz" in snap.loop.note and "tick p90 1.80 ms" in snap.loop.note
    assert worker._probe_headroom([(0.99 * period, True)] * 250)  # as low as it goes: done
    assert snap.safe_stop is None


def test_a_host_with_headroom_keeps_the_configured_rate():
    worker, _, _ = _worker()
    period = 1 / worker.config.control.rate_hz
    assert not worker._probe_headroom([(0.2 * period, False)] * 240 + [(0.9 * period, True)] * 10)
    assert worker.config.control.rate_hz == 500.0 and worker._rate_note == ""
    # the loop keeps probing: a later window the host cannot hold counts, a good one after it
    # forgives it (a start-up transient), two in a row lower the rate
    bad = [(0.7 * period, False)] * 200 + [(1.1 * period, True)] * 50
    assert not worker._probe_headroom(bad)
    assert not worker._probe_headroom([(0.2 * period, False)] * 250)
    assert not worker._probe_headroom(bad) and worker.config.control.rate_hz == 500.0
    assert worker._probe_headroom(bad)
    assert worker.config.control.rate_hz == FALLBACK_RATE_HZ


@pytest.mark.parametrize(
    ("policy", "spin_s"), [("SCHED_FIFO 50", "SPIN_RT_S"), ("normal", "SPIN_S")]
)
def test_the_loop_spins_less_before_each_deadline_when_it_runs_real_time(
    monkeypatch, policy, spin_s
):
    """Under SCHED_FIFO the loop sleeps to SPIN_RT_S before each deadline (the kernel wakes
    it first, without timer slack); refused, it keeps the longer SPIN_S margin. Virtual time:
    every sleep advances the clock by what was asked."""
    from ppcm_gui.control import scheduler as sch

    now = [0.0]
    sleeps: list[float] = []

    def sleep(s: float) -> None:
        sleeps.append(s)
        now[0] += s if s > 0 else 1e-6

    monkeypatch.setattr(sch, "enter_realtime", lambda: RealtimeStatus(policy, True, True))
    monkeypatch.setattr(sch, "leave_realtime", lambda: None)
    monkeypatch.setattr(sch.time, "sleep", sleep)
    loop = sch.LoopScheduler(
        500.0, realtime=True, clock=lambda: now[0], lower_rate=lambda r: None, say=print
    )
    ticks: list[float] = []

    def tick(t: float) -> None:
        ticks.append(t)
        now[0] += 0.0002  # 0.2 ms of compute
        if len(ticks) == 5:
            loop.stop_event.set()

    loop.run(tick, lambda: None)
    margin = getattr(sch, spin_s)
    long_sleeps = [s for s in sleeps if s > 0]
    assert long_sleeps == pytest.approx([0.002 - 0.0002 - margin] * 4, abs=3e-6)
    assert all(t2 - t1 == pytest.approx(0.002, abs=2e-5) for t1, t2 in itertools.pairwise(ticks))
