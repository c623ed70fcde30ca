"""Fault campaign: every injectable fault must end in the stated outcome, in every motion mode.

The default run is a representative cross-section (each fault once, each mode at least once);
``PPCM_FULL_CAMPAIGN=1`` runs the whole fault x mode matrix (``benchmarks/fault_campaign.py``
prints it as the table in docs/reliability.md). Console-side faults follow: an exception in
the tick, a consumer that stops draining, a console that dies (no frames at all), a full disk.
"""

from __future__ import annotations

import errno
import json
import os

import numpy as np
import pytest
from fakes import FakeStation, default_config

from faults.campaign import (
    FAULTS,
    MODES,
    REFRESH_S,
    Rig,
    campaign_config,
    run_case,
)
from ppcm_gui.control.worker import SNAPSHOT_QUEUE, ControlWorker
from ppcm_gui.core import commands as cmd
from ppcm_gui.core.snapshot import CalibrationState, SafeStopCause
from ppcm_gui.core.station import GripperState, StationFault, StationState
from ppcm_gui.inspection.capture import CaptureError, CaptureWriter

FULL = os.environ.get("PPCM_FULL_CAMPAIGN") == "1"

# each fault once, each mode at least once; the slow calibrating mode once (re-calibration 4 s)
CI_SUBSET = [
    ("tendon_break", "bending"),
    ("tendon_break", "push_pull_2"),
    ("sensor_stuck", "rotating"),
    ("sensor_dropped", "push_pull_1"),
    ("pressure_loss", "push_pull_3"),
    ("frame_loss_1", "bending"),
    ("frame_loss_10", "push_pull_1"),
    ("frame_loss_50", "rotating"),
    ("station_silent", "idle"),
    ("motor_stall", "bending"),
    ("bus_off", "push_pull_2"),
    ("station_silent", "calibrating"),
]
FULL_MATRIX = [(f, m) for f in FAULTS for m in MODES if (f, m) not in CI_SUBSET]


def _check(fault: str, mode: str) -> None:
    out = run_case(fault, mode)
    assert out.ok, out.row()
    assert out.recovered
    if out.expected.cause is not None:
        assert out.stopped and out.expected.accepts(out.cause)
        assert out.reaction_ms <= out.expected.bound_s * 1e3


def test_the_ci_subset_covers_every_fault_and_every_mode():
    assert {f for f, _ in CI_SUBSET} == set(FAULTS)
    assert {m for _, m in CI_SUBSET} == set(MODES)


@pytest.mark.parametrize(("fault", "mode"), CI_SUBSET, ids=[f"{f}-{m}" for f, m in CI_SUBSET])
def test_fault_reaches_its_stated_outcome_and_recovers(fault, mode):
    _check(fault, mode)


@pytest.mark.skipif(not FULL, reason="full matrix: set PPCM_FULL_CAMPAIGN=1")
@pytest.mark.parametrize(("fault", "mode"), FULL_MATRIX, ids=[f"{f}-{m}" for f, m in FULL_MATRIX])
def test_full_matrix(fault, mode):
    _check(fault, mode)


# ----------------------------------------------------------------------------- console side


def _bend_for(rig: Rig, seconds: float, section: int = 1) -> None:
    for _ in range(max(1, round(seconds / REFRESH_S))):
        rig.worker.send(cmd.SetSectionVelocity(section, kappa_dot=0.005))
        rig.run(REFRESH_S)


def test_an_exception_in_the_tick_holds_the_robot_and_the_loop_keeps_running():
    cfg = campaign_config()
    with Rig(cfg) as rig:
        worker, node = rig.worker, rig.node
        _bend_for(rig, 0.3)
        real_step = worker.controller.step

        def boom(*args, **kwargs):
            raise RuntimeError("injected controller failure")

        worker.controller.step = boom
        t_inj = rig.now
        worker.send(cmd.SetSectionVelocity(1, kappa_dot=0.005))
        assert rig.until(lambda: worker.safe_stop is not None, 0.5)
        stop = worker.safe_stop
        assert stop.cause is SafeStopCause.EXCEPTION
        assert "RuntimeError: injected controller failure" in stop.detail
        assert stop.t - t_inj <= 1 / cfg.control.rate_hz  # the very tick that raised
        rig.run(0.3)  # grippers confirm closed, motors ramp down
        seq = worker.latest_snapshot().seq
        positions = node.plant.read_tendon_positions()
        rig.run(0.3)
        assert worker.latest_snapshot().seq > seq + 5  # still publishing
        np.testing.assert_allclose(node.plant.read_tendon_positions(), positions, atol=1e-6)
        assert all(g is GripperState.CLOSED for g in node.plant.read_grippers())
        worker.controller.step = real_step
        worker.send(cmd.AcknowledgeSafeStop())
        assert rig.until(lambda: worker.safe_stop is None, 1.5)
        k0 = node.sim_configuration()[1, 0]
        _bend_for(rig, 0.4)
        assert node.sim_configuration()[1, 0] > k0 + 5e-4


def test_a_consumer_that_stops_draining_for_2_s_costs_neither_memory_nor_motion():
    """2 s with a consumer draining at 50 Hz; then 2 s with nobody draining: the same ticks,
    snapshots and motion, the queue bounded, nothing lost below the bound."""
    cfg = campaign_config()
    with Rig(cfg) as rig:
        worker = rig.worker

        def window(drain: bool) -> tuple[int, int, list, float]:
            worker.drain_snapshots()
            ticks0, seq0 = worker._ticks, worker.latest_snapshot().seq
            k0 = rig.node.sim_configuration()[2, 0]
            for _ in range(100):  # 2 s: the operator bends the distal, the GUI drains or not
                worker.send(cmd.SetSectionVelocity(2, kappa_dot=0.002))
                rig.run(0.02)
                if drain:
                    worker.drain_snapshots()
            kept = worker.drain_snapshots()
            moved = rig.node.sim_configuration()[2, 0] - k0
            return worker._ticks - ticks0, worker.latest_snapshot().seq - seq0, kept, moved

        base_ticks, base_snaps, _, base_moved = window(drain=True)
        ticks, produced, kept, moved = window(drain=False)
        assert ticks == base_ticks and produced == base_snaps
        assert moved == pytest.approx(base_moved, rel=0.2)  # motion went on while stalled
        assert len(kept) <= SNAPSHOT_QUEUE  # the bound holds whatever the stall
        assert len(kept) >= produced - 1  # below the bound nothing is dropped
        assert [s.seq for s in kept] == list(range(kept[0].seq, kept[-1].seq + 1))
        assert worker.safe_stop is None


def test_the_snapshot_queue_stays_bounded_however_long_nobody_drains():
    """Lock-step (no threads): 3 x the queue length of snapshots, only the newest are kept."""
    cfg = default_config()
    t = [100.0]
    station = FakeStation(cfg, auto=False, clock=lambda: t[0])
    worker = ControlWorker(cfg, station, backend="fake", model=station.model)
    every = round(cfg.control.rate_hz / cfg.control.snapshot_rate_hz)
    for _ in range(3 * SNAPSHOT_QUEUE * every):
        worker.tick(t[0])
        station.advance(1 / cfg.control.rate_hz)
        t[0] += 1 / cfg.control.rate_hz
    snaps = worker.drain_snapshots()
    assert len(snaps) == SNAPSHOT_QUEUE
    assert snaps[-1].seq == 3 * SNAPSHOT_QUEUE
    assert all(s.samples.t.shape[0] == every for s in snaps)  # sample buffers do not grow


def test_a_dead_console_is_held_by_the_station_watchdog_within_the_link_timeout():
    """Nothing leaves the console any more (process killed): the station must hold alone."""
    cfg = campaign_config()
    with Rig(cfg) as rig:
        worker, node, station = rig.worker, rig.node, rig.station
        _bend_for(rig, 0.4)
        moving = node.plant.read_tendon_positions()
        worker.send(cmd.SetSectionVelocity(1, kappa_dot=0.005))
        rig.run(0.02)
        assert np.max(np.abs(node.plant.read_tendon_positions() - moving)) > 1e-3
        t_kill = rig.now
        station._send = lambda fid, data: False  # every frame the console sends vanishes
        assert rig.until(lambda: node.sim_state()[0] == StationState.SAFE_HOLD, 0.3)
        t_hold = rig.now - t_kill
        assert StationFault.WATCHDOG in node.sim_state()[1]
        assert t_hold <= cfg.control.link_timeout_s + 2 / cfg.control.rate_hz
        held = node.plant.read_tendon_positions()
        rig.run(0.2)
        np.testing.assert_allclose(node.plant.read_tendon_positions(), held, atol=1e-6)
        assert all(g is GripperState.CLOSED for g in node.plant.read_grippers())


# ----------------------------------------------------------------------------- start-up bugs


def _startup_rig(**control):
    cfg = default_config(**control)
    t = [100.0]
    station = FakeStation(cfg, auto=False, clock=lambda: t[0])
    worker = ControlWorker(cfg, station, backend="fake", model=station.model)

    def tick(n: int) -> None:
        for _ in range(n):
            worker.tick(t[0])
            station.advance(1 / cfg.control.rate_hz)
            t[0] += 1 / cfg.control.rate_hz

    return cfg, station, worker, tick


def test_a_watchdog_latched_before_the_console_started_waits_for_the_operator():
    """Issue 13: the console never clears without the operator's acknowledge, not even the
    watchdog a previous control process left latched (it may have stopped mid-motion)."""
    _, station, worker, tick = _startup_rig()
    station.state, station.faults = StationState.SAFE_HOLD, StationFault.WATCHDOG
    tick(20)
    assert station.clears == 0
    assert worker.safe_stop is not None and worker.safe_stop.cause is SafeStopCause.STATION_FAULT
    assert "since before this console started" in worker.safe_stop.detail
    tick(500)  # a second: still nothing cleared
    assert station.clears == 0
    worker.send(cmd.AcknowledgeSafeStop())
    tick(20)
    assert station.clears == 1
    assert worker.safe_stop is None


def test_a_link_loss_during_an_early_calibration_latches_within_the_link_timeout():
    cfg, station, worker, tick = _startup_rig()
    tick(10)
    worker.send(cmd.StartCalibration())
    tick(50)  # 0.1 s into the calibration: grippers open, tendons being tensioned
    assert station.grippers_cmd == (False, False, False, False)
    station.connected = False
    tick(round(0.1 * cfg.control.rate_hz) + 2)
    assert worker.safe_stop is not None and worker.safe_stop.cause is SafeStopCause.LINK_LOST


# ----------------------------------------------------------------------------- disk full


class _FullDisk:
    """``os.fdopen`` stand-in whose file takes half the bytes, then fails with ENOSPC."""

    def __init__(self, real, fail_when) -> None:
        self.real, self.fail_when = real, fail_when
        self.failures = 0

    def __call__(self, fd, *args, **kwargs):
        f = self.real(fd, *args, **kwargs)
        if not self.fail_when():
            return f
        outer = self

        class Torn:
            def __enter__(self):
                return self

            def __exit__(self, *exc):
                f.close()

            def write(self, data):
                f.write(data[: len(data) // 2])
                f.flush()
                outer.failures += 1
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

            def __getattr__(self, name):
                return getattr(f, name)

        return Torn()


def _image(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 255, (48, 64, 3), dtype=np.uint8)


def _tree(folder) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


@pytest.mark.parametrize("fail_on", ["image", "sidecar"])
def test_disk_full_during_a_capture_keeps_every_previous_capture_and_leaves_no_torn_file(
    tmp_path, monkeypatch, fail_on
):
    import ppcm_gui.inspection.capture as capture

    writer = CaptureWriter(tmp_path)
    writer.save(_image(1), {"n": 1})
    writer.save(_image(2), {"n": 2})
    before = _tree(tmp_path)
    calls = {"n": 0}

    def fail_when() -> bool:
        calls["n"] += 1
        return (calls["n"] == 1) == (fail_on == "image")

    full = _FullDisk(os.fdopen, fail_when)
    monkeypatch.setattr(capture.os, "fdopen", full)
    with pytest.raises(CaptureError, match="No space left"):
        writer.save(_image(3), {"n": 3})
    assert full.failures == 1
    after = _tree(tmp_path)
    for name, data in before.items():
        assert after[name] == data  # previous captures intact, byte for byte
    assert not [n for n in after if n.endswith(".tmp") or n.startswith(".")]
    assert all(data for data in after.values())  # no placeholder, no torn file
    for name in after:
        if name.endswith(".json"):
            json.loads(after[name])
    monkeypatch.undo()  # space freed: the next capture works and never overwrites
    cap = writer.save(_image(4), {"n": 4})
    assert cap.number == 3 + (fail_on == "sidecar")  # an image kept alone keeps its number
    assert json.loads(cap.sidecar_path.read_text())["n"] == 4


def test_disk_full_while_indexing_a_session_loses_no_capture(tmp_path, monkeypatch):
    import ppcm_gui.inspection.capture as capture
    from ppcm_gui.inspection import SessionInfo, SessionStore

    store = SessionStore(tmp_path)
    session = store.create(SessionInfo("ESN123", "HPC", stage="S1", blade=1))
    session.capture(_image(1))
    index_before = (session.folder / "session.json").read_bytes()
    calls = {"n": 0}

    def third_write() -> bool:  # image and sidecar fit, the session index does not
        calls["n"] += 1
        return calls["n"] == 3

    monkeypatch.setattr(capture.os, "fdopen", _FullDisk(os.fdopen, third_write))
    with pytest.raises(OSError, match="No space left"):
        session.capture(_image(2))
    monkeypatch.undo()
    assert (session.folder / "session.json").read_bytes() == index_before  # old index intact
    reopened = store.open(session.folder)
    assert len(reopened.captures) == 2 and reopened.recovered == 1  # the capture is found
    for rec in reopened.captures:
        assert (session.folder / rec.image).stat().st_size > 0


# ----------------------------------------------------------------------------- a late loop


def _late_ticks(rig: Rig, seed: int, gap_max_s: float) -> None:
    """The worker skips ticks now and then (a starved host), the station keeps its periods."""
    rng = np.random.default_rng(seed)
    real_tick = rig.worker.tick
    skip_until = [0.0]

    def tick(now: float) -> None:
        if now < skip_until[0]:
            return
        real_tick(now)
        if rng.random() < 0.05:
            skip_until[0] = now + rng.uniform(0.0, gap_max_s)

    rig.worker.tick = tick


def _bends_deg(rig: Rig) -> np.ndarray:
    c = rig.node.sim_configuration()
    h = rig.config.geometry.disk_height_mm
    n = np.array([s.n_segments for s in rig.config.sections], dtype=float)
    return np.degrees(c[:, 0] * (c[:, 2] - n * h))


def test_a_late_loop_neither_stops_nor_couples_the_sections():
    """Issue 12's symptoms on a starved host: bending the distal bent the others, false
    tendon breaks, stops. Ticks skipped for up to 60 ms (below the link timeout): no stop, the
    other sections stay within 1 deg, the distal bends, and a hold does not drift."""
    cfg = campaign_config()
    with Rig(cfg) as rig:
        rig.past_startup_grace()
        _late_ticks(rig, seed=1, gap_max_s=0.06)
        before = _bends_deg(rig)
        for _ in range(40):  # 2 s of distal bending, refreshed every 50 ms
            rig.worker.send(cmd.SetSectionVelocity(2, kappa_dot=0.004))
            rig.run(REFRESH_S)
        rig.worker.send(cmd.StopMotion())
        rig.run(0.3)
        after = _bends_deg(rig)
        assert rig.worker.safe_stop is None
        assert after[2] - before[2] > 10.0  # less than on time (ride-through pauses), but bends
        assert np.all(np.abs(after[:2] - before[:2]) < 1.0), after - before
        rig.worker.send(cmd.EmergencyStop("hold"))
        rig.run(0.1)
        held = _bends_deg(rig)
        rig.run(3.0)  # held with nothing commanded: no drift (truth)
        assert np.all(np.abs(_bends_deg(rig) - held) < 0.5)
        rig.worker.send(cmd.AcknowledgeSafeStop())
        assert rig.until(lambda: rig.worker.safe_stop is None, 1.0)
        for _ in range(20):  # push-pull right after the acknowledge
            rig.worker.send(cmd.SetSectionVelocity(0, s_dot=5.0))
            rig.run(REFRESH_S)
        assert rig.worker.safe_stop is None


def test_calibrating_the_calibrated_simulator_succeeds():
    """Issue 12: Calibrate on the calibrated simulator made all nine tendons slack."""
    cfg = campaign_config()
    with Rig(cfg) as rig:
        rig.past_startup_grace()
        t0 = rig.now
        rig.worker.send(cmd.StartCalibration())

        def done() -> bool:
            snap = rig.worker.latest_snapshot()
            return snap.t > t0 + 0.1 and snap.calibration.state is not CalibrationState.RUNNING

        assert rig.until(done, 15.0)
        assert rig.worker.latest_snapshot().calibration.state is CalibrationState.CALIBRATED
        assert rig.worker.safe_stop is None
        assert np.all(rig.node.sim_tensions() > cfg.control.slack_threshold_n)
