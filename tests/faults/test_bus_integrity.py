"""A second sender on the bus (issue 13): takeover, replay, impossible rates, forged jumps.

Lock step: the real worker, driver, firmware and plant on a virtual clock (``campaign.Rig``),
plus an attacker node on the same virtual channel that knows the DBC, the CRC and the alive
counters, and sniffs every frame. Every attack must end in a safe stop with its own cause
(``BUS_INTEGRITY``), and the console must never adopt the forged values.
"""

from __future__ import annotations

import uuid

import can
import numpy as np
import pytest

from faults.campaign import Rig, campaign_config
from ppcm_gui.core import commands as cmd
from ppcm_gui.core.snapshot import SafeStopCause
from ppcm_gui.core.station import GripperState, StationState
from ppcm_gui.devices import can_station
from ppcm_gui.devices.can_station import CanDriveStation
from ppcm_gui.devices.protocol import (
    FEEDBACK_IDS,
    FeedbackSample,
    FrameId,
    default_protocol,
    encode_feedback,
    heartbeat_values,
)

P = default_protocol()
CFG = campaign_config()


class _Attacker:
    """A third node: sniffs everything, sends what it is told."""

    def __init__(self, rig: Rig) -> None:
        channel = rig.sim.description.split()[0].split(":", 1)[1]
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.sent = 0

    def sniff(self) -> list[can.Message]:
        return list(iter(lambda: self.bus.recv(0), None))

    def send(self, fid: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        self.sent += 1

    def close(self) -> None:
        self.bus.shutdown()


@pytest.fixture
def rig():
    with Rig(CFG) as r:
        r.past_startup_grace()
        attacker = _Attacker(r)
        r.attacker = attacker  # type: ignore[attr-defined]
        try:
            yield r
        finally:
            attacker.close()


def _ballscrew_seen(rig: Rig) -> list[float]:
    seen: list[float] = []
    real = rig.station._assemble

    def spy(*a, **kw):
        real(*a, **kw)
        fb = rig.station.latest()
        if fb is not None:
            seen.append(fb.ballscrew_position_mm)

    rig.station._assemble = spy  # type: ignore[method-assign]
    return seen


def test_a_node_sending_counter_plus_one_after_the_station_is_a_bus_integrity_stop(rig) -> None:
    """The issue's takeover: forged samples (ballscrew 150 mm) with counter + 1 right after each
    of the station's made the console drop the real ones as repeated and adopt the forgery."""
    attacker: _Attacker = rig.attacker  # type: ignore[attr-defined]
    true_bs = rig.station.latest().ballscrew_position_mm
    seen = _ballscrew_seen(rig)

    def forge(now: float) -> None:
        for m in attacker.sniff():
            if m.arbitration_id not in FEEDBACK_IDS:
                continue
            d = P.decode(m.arbitration_id, bytes(m.data))
            values = dict(d.values)
            if "BallscrewPosition" in values:
                values["BallscrewPosition"] = 150.0
            values.pop("Crc"), values.pop("Counter")
            attacker.send(m.arbitration_id, P.encode(m.arbitration_id, d.counter + 1, values))

    rig.hooks.append(forge)
    t0 = rig.now
    assert rig.until(lambda: rig.worker.safe_stop is not None, 0.5)
    stop = rig.worker.safe_stop
    assert stop.cause is SafeStopCause.BUS_INTEGRITY, stop
    assert "second node" in stop.detail or "forged" in stop.detail
    assert rig.now - t0 <= 0.05  # within a few samples
    assert all(abs(bs - true_bs) < 1.0 for bs in seen), max(seen)  # never adopted
    rig.hooks.remove(forge)
    rig.run(0.1)
    assert rig.node.sim_state()[0] == StationState.SAFE_HOLD  # the console stopped the station
    # the attack over, the operator can release after the hold time
    rig.run(can_station.INTEGRITY_HOLD_S)
    rig.worker.send(cmd.AcknowledgeSafeStop())
    assert rig.until(lambda: rig.worker.safe_stop is None, 1.0)


def test_a_sample_replayed_later_when_its_counter_fits_is_a_bus_integrity_stop(rig) -> None:
    """Recorded 1.5 s earlier, replayed when its 4-bit counter is the next expected one."""
    attacker: _Attacker = rig.attacker  # type: ignore[attr-defined]
    recorded: dict[int, list[can.Message]] = {}

    def record(now: float) -> None:
        for m in attacker.sniff():
            if m.arbitration_id in FEEDBACK_IDS:
                c = P.decode(m.arbitration_id, bytes(m.data)).counter
                recorded.setdefault(c, []).append(m)

    rig.hooks.append(record)
    rig.run(0.04)  # more than 16 samples: every counter value recorded
    rig.hooks.remove(record)
    rig.run(1.5)
    attacker.sniff()
    newest = rig.station._sample_raw
    assert newest is not None
    replay = recorded[(newest + 1) % 16][:6]
    for m in replay:
        attacker.send(m.arbitration_id, bytes(m.data))
    assert rig.until(lambda: rig.worker.safe_stop is not None, 0.2)
    assert rig.worker.safe_stop.cause is SafeStopCause.BUS_INTEGRITY


# --- the driver's detectors alone ------------------------------------------------------------


class _Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def driver():
    channel = "integrity-" + uuid.uuid4().hex
    bus = can.Bus(interface="virtual", channel=channel)
    clock = _Clock()
    st = CanDriveStation(bus, CFG, description="t", clock=clock, notifier=False)
    try:
        yield st, clock
    finally:
        st.close()


def _feed(st: CanDriveStation, fid: int, data: bytes) -> None:
    st._on_frame(can.Message(arbitration_id=fid, data=data, is_extended_id=False))


def _sample(st, counter: int, positions, ballscrew: float = 10.0) -> None:
    fb = FeedbackSample(
        np.asarray(positions, float), np.full(9, 5.0), (GripperState.CLOSED,) * 4, ballscrew, 0.6
    )
    for fid, data in encode_feedback(P, counter, fb):
        _feed(st, fid, data)


def test_an_impossible_heartbeat_rate_is_a_violation(driver) -> None:
    """Heartbeats at twice the station's rate, each counter + 1 (so no counter check fires)."""
    st, clock = driver
    for c in range(40):
        _feed(st, FrameId.STATION_HEARTBEAT, P.encode(0x20, c, heartbeat_values(1, 0)))
        clock.t += 0.01  # 100 Hz, the station sends 50
    assert "at most 50/s" in st.health().integrity
    assert st.health().dropped == {}  # no counter anomaly: the rate alone told


def test_the_stations_own_rate_and_an_odd_duplicate_are_no_violation(driver) -> None:
    st, clock = driver
    x = np.zeros(9)
    for k in range(500):  # 1 s of samples and heartbeats at the station's rates
        if k % 10 == 0:
            _feed(st, FrameId.STATION_HEARTBEAT, P.encode(0x20, k // 10, heartbeat_values(1, 0)))
        x = x + 0.02 * 2e-3 * 1000  # 20 mm/s
        _sample(st, k, x)
        if k in (100, 300):  # a controller delivering one frame twice
            fid, data = encode_feedback(
                P, k, FeedbackSample(x, np.full(9, 5.0), (GripperState.CLOSED,) * 4, 10.0, 0.6)
            )[0]
            _feed(st, fid, data)
        clock.t += 0.002
    h = st.health()
    assert h.integrity == "" and st.integrity_violations() == 0
    assert h.dropped == {"repeated_counter": 2}


def test_a_replay_across_the_resync_gap_with_old_positions_is_refused(driver) -> None:
    """After a silence longer than the resync time any counter is accepted: the positions, which
    cannot jump faster than the drives move, still tell a replayed sample."""
    st, clock = driver
    _sample(st, 0, np.zeros(9))
    first = st.latest()
    for k in range(1, 11):
        clock.t += 0.002
        _sample(st, k, np.full(9, 0.03 * k))
    clock.t += 0.05  # station silent 50 ms: counters resync
    _sample(st, 3, np.full(9, 5.0))  # a sample of another moment: 4.7 mm in 50 ms
    assert st.latest().sample == first.sample + 10  # not adopted
    h = st.health()
    assert h.dropped.get("implausible_sample") == 1
    assert "forged or replayed" in h.integrity
