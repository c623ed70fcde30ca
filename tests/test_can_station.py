"""CanDriveStation: decoder robustness, send-side behaviour, and contract tests against the node.

The contract tests run the driver against the simulator's ``StationNode`` on a private
``virtual`` channel, or, when ``PPCM_TEST_CAN_INTERFACE`` (+ ``PPCM_TEST_CAN_CHANNEL``) names a
python-can interface, back-to-back on that channel (node and driver on separate bus objects).
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
import uuid
from collections.abc import Callable, Iterator

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ppcm_gui.core.config import Config, load_config
from ppcm_gui.core.station import (
    DriveStation,
    GripperState,
    StationFault,
    StationState,
)
from ppcm_gui.devices.can_station import SEND_FAILED, CanDriveStation
from ppcm_gui.devices.factory import open_station
from ppcm_gui.devices.protocol import (
    GRIPPER_CMD_SIGNALS,
    STATION_TO_CONSOLE,
    FeedbackSample,
    FrameId,
    ProtocolError,
    default_protocol,
    encode_feedback,
    heartbeat_values,
)
from ppcm_gui.devices.sim.lockstep import LockstepSimulator
from ppcm_gui.devices.sim.plant import Plant
from ppcm_gui.devices.sim.station_node import StationNode

P = default_protocol()
CFG: Config = load_config(use_user_file=False)
ENV_IFACE = os.environ.get("PPCM_TEST_CAN_INTERFACE")
ENV_CHANNEL = os.environ.get("PPCM_TEST_CAN_CHANNEL", "vcan0")


def _wait(cond: Callable[[], bool], timeout: float = 1.0, step: float = 0.002) -> float:
    """Poll ``cond`` until true; return the elapsed time (raise on timeout)."""
    t0 = time.perf_counter()
    while not cond():
        if time.perf_counter() - t0 > timeout:
            raise AssertionError(f"condition not met within {timeout} s")
        time.sleep(step)
    return time.perf_counter() - t0


# --- driver in isolation -------------------------------------------------------------------


class _Clock:
    """A virtual clock for the driver: ages and rate limits in simulated time."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def driver() -> Iterator[tuple[CanDriveStation, can.BusABC]]:
    """A driver on a private virtual channel (receiving on ``poll``, on a virtual clock in
    ``station.test_clock``) plus a raw bus to inject station frames."""
    channel = f"test-{uuid.uuid4().hex}"
    bus = can.Bus(interface="virtual", channel=channel)
    raw = can.Bus(interface="virtual", channel=channel)
    clock = _Clock()
    station = CanDriveStation(
        bus, CFG, description=f"virtual:{channel}", clock=clock, notifier=False
    )
    station.test_clock = clock  # type: ignore[attr-defined]
    yield station, raw
    station.close()
    bus.shutdown()
    raw.shutdown()


def test_driver_implements_the_drive_station_protocol(driver) -> None:
    station, _ = driver
    assert isinstance(station, DriveStation)
    assert station.latest() is None
    h = station.health()
    assert not h.connected and h.heartbeat_age_s == float("inf")


def _good_sample_frames(counter: int) -> list[tuple[int, bytes]]:
    fb = FeedbackSample(
        np.linspace(-10, 10, 9), np.linspace(1, 9, 9), (GripperState.CLOSED,) * 4, 12.5, 0.6
    )
    return encode_feedback(P, counter, fb)


def _feed(station: CanDriveStation, fid: int, data: bytes, **kw) -> None:
    station._on_frame(can.Message(arbitration_id=fid, data=data, is_extended_id=False, **kw))


def test_complete_samples_are_published_and_incomplete_ones_counted(driver) -> None:
    station, _ = driver
    hb = P.encode(FrameId.STATION_HEARTBEAT, 0, heartbeat_values(StationState.READY, 0))
    _feed(station, FrameId.STATION_HEARTBEAT, hb)
    frames = _good_sample_frames(5)
    for fid, data in frames[:-1]:
        _feed(station, fid, data)
    assert station.latest() is None  # five of six parts: nothing published
    for fid, data in _good_sample_frames(6):
        _feed(station, fid, data)
    fb = station.latest()
    assert fb is not None and fb.state == StationState.READY
    np.testing.assert_allclose(fb.tendon_position_mm, np.linspace(-10, 10, 9), atol=0.005)
    np.testing.assert_allclose(fb.tendon_tension_n, np.linspace(1, 9, 9), atol=0.025)
    assert fb.ballscrew_position_mm == pytest.approx(12.5) and fb.pressure_mpa == pytest.approx(0.6)
    assert not fb.tendon_position_mm.flags.writeable
    h = station.health()
    assert h.dropped == {"incomplete_sample": 1}
    assert h.connected and h.rx_frames == 1 + 5 + 6
    first = fb.sample
    for fid, data in _good_sample_frames(9):  # samples 7 and 8 lost
        _feed(station, fid, data)
    assert station.latest().sample == first + 3


def _bad_frames() -> list[tuple[str, can.Message]]:
    good = P.encode(FrameId.STATION_HEARTBEAT, 1, heartbeat_values(StationState.READY, 0))
    flipped = bytes([good[0] ^ 0x01]) + good[1:]
    cmd = P.encode(FrameId.CONSOLE_HEARTBEAT, 0, {})
    msg = P.database.get_message_by_frame_id(FrameId.STATION_HEARTBEAT)
    over = bytearray(
        msg.encode(
            {"Crc": 0, "Counter": 2, "State": 9, "Faults": 0, "Freshness": 1},
            scaling=False,
            strict=False,
        )
    )
    from ppcm_gui.devices.protocol import e2e_crc

    over[0] = e2e_crc(over, P.specs[FrameId.STATION_HEARTBEAT].data_id)

    def m(fid, data, **kw):
        return can.Message(arbitration_id=fid, data=data, is_extended_id=False, **kw)

    return [
        ("bad_crc", m(FrameId.STATION_HEARTBEAT, flipped)),
        ("wrong_dlc", m(FrameId.STATION_HEARTBEAT, good[:3])),
        ("unknown_id", m(0x555, good)),
        ("unknown_id", m(FrameId.CONSOLE_HEARTBEAT, cmd)),  # the other direction
        ("unknown_id", can.Message(arbitration_id=0x20, data=good, is_extended_id=True)),
        ("out_of_range", m(FrameId.STATION_HEARTBEAT, bytes(over))),
    ]


@pytest.mark.parametrize(("reason", "msg"), _bad_frames(), ids=lambda x: str(x)[:20])
def test_each_kind_of_bad_frame_is_dropped_and_counted_under_its_reason(driver, reason, msg):
    station, _ = driver
    station._on_frame(msg)
    h = station.health()
    assert h.dropped == {reason: 1} and h.rx_frames == 1 and not h.connected


def test_repeated_and_stale_counters_are_dropped(driver) -> None:
    station, _ = driver
    hb = [
        P.encode(FrameId.STATION_HEARTBEAT, c, heartbeat_values(StationState.READY, 0))
        for c in range(16)
    ]
    for c in (4, 4, 2, 5):
        _feed(station, FrameId.STATION_HEARTBEAT, hb[c])
    assert station.health().dropped == {"repeated_counter": 1, "stale_counter": 1}


def test_error_frames_count_as_bus_errors(driver) -> None:
    station, _ = driver
    station._on_frame(can.Message(is_error_frame=True))
    assert station.health().bus_errors == 1


@settings(
    max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    st.integers(0, 0x1FFFFFFF),
    st.booleans(),
    st.binary(min_size=0, max_size=8),
    st.booleans(),
)
def test_fuzzed_frames_never_raise_and_every_bad_one_is_counted(driver, fid, ext, data, remote):
    station, _ = driver
    if not ext:
        fid &= 0x7FF
    msg = can.Message(
        arbitration_id=fid,
        data=b"" if remote else data,
        is_extended_id=ext,
        is_remote_frame=remote,
        dlc=len(data),
    )
    before = station.health()
    try:  # the independent verdict: would the protocol decoder accept it?
        P.decode(fid, bytes(msg.data), accept=STATION_TO_CONSOLE, is_extended=ext, is_remote=remote)
        valid = True
    except ProtocolError as exc:
        valid, reason = False, exc.reason.value
    station._on_frame(msg)
    after = station.health()
    assert after.rx_frames == before.rx_frames + 1
    grown = {k: after.dropped.get(k, 0) - before.dropped.get(k, 0) for k in after.dropped}
    grown = {k: v for k, v in grown.items() if v}
    if not valid:
        assert grown == {reason: 1}
    else:  # passed the codec: at most the counter check or sample assembly may drop it
        assert set(grown) <= {"repeated_counter", "stale_counter", "incomplete_sample"}


def test_input_validation_names_the_value_and_range(driver) -> None:
    station, _ = driver
    with pytest.raises(ValueError, match=r"shape \(8,\)"):
        station.send_tendon_velocities(np.zeros(8))
    with pytest.raises(ValueError, match=r"velocity_mm_s\[3\] = nan.*-100.0, 100.0"):
        station.send_tendon_velocities(np.array([0, 0, 0, np.nan, 0, 0, 0, 0, 0]))
    with pytest.raises(ValueError, match=r"velocity_mm_s\[8\] = 150.0"):
        station.send_tendon_velocities(np.array([0] * 8 + [150.0]))
    with pytest.raises(ValueError, match="4 booleans"):
        station.command_drive((True, False, True), 0.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"ballscrew velocity_mm_s = 60.*\[-50.0, 50.0\]"):
        station.command_drive((True, True, True, True), 60.0)
    assert station.health().tx_frames == 0


def test_event_frames_are_rate_limited_and_drive_commands_coalesced(driver) -> None:
    station, raw = driver
    clock = station.test_clock
    for _ in range(1000):  # 0.1 s of calls every 0.1 ms: far faster than the limits
        station.send_heartbeat()
        station.command_drive((True, True, True, True), 0.0)
        clock.t += 0.0001
    seen: dict[int, int] = {}
    while (msg := raw.recv(0.01)) is not None:
        seen[msg.arbitration_id] = seen.get(msg.arbitration_id, 0) + 1
    assert seen[FrameId.CONSOLE_HEARTBEAT] == 10  # at most 100/s
    assert seen[FrameId.DRIVE_COMMAND] == 5  # unchanged and still: the 20 ms refresh
    for _ in range(1000):  # the ballscrew moves: refreshed every 10 ms
        station.command_drive((True, True, True, True), 3.0)
        clock.t += 0.0001
    moving = sum(1 for _ in iter(lambda: raw.recv(0.01), None))
    assert moving == 10


class _FailingBus(can.BusABC):
    """Sends always fail; receives nothing (a bus-off adapter)."""

    def __init__(self) -> None:
        super().__init__(channel="failing")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("bus off")

    def _recv_internal(self, timeout: float | None):
        time.sleep(timeout or 0.0)
        return None, False


def test_send_errors_are_counted_not_raised_and_reported_as_bus_off() -> None:
    station = CanDriveStation(_FailingBus(), CFG, description="failing")
    try:
        for _ in range(12):
            station.send_tendon_velocities(np.zeros(9))
        h = station.health()
        assert h.dropped[SEND_FAILED] >= 12 * 3 and h.tx_frames == 0 and h.bus_off
    finally:
        station.close()


class _FlakyBus(can.BusABC):
    """Wraps a virtual bus; the first receive raises, as a glitching adapter would."""

    def __init__(self, channel: str) -> None:
        super().__init__(channel=channel)
        self._inner = can.Bus(interface="virtual", channel=channel)
        self._raised = threading.Event()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None):
        if not self._raised.is_set():
            self._raised.set()
            raise can.CanOperationError("glitch")
        return self._inner.recv(timeout), False

    def shutdown(self) -> None:
        super().shutdown()
        self._inner.shutdown()


def test_a_receive_error_is_counted_and_the_notifier_keeps_running() -> None:
    channel = f"test-{uuid.uuid4().hex}"
    raw = can.Bus(interface="virtual", channel=channel)
    station = CanDriveStation(_FlakyBus(channel), CFG, description="flaky")
    try:
        _wait(lambda: station.health().bus_errors == 1)
        hb = P.encode(FrameId.STATION_HEARTBEAT, 0, heartbeat_values(StationState.READY, 0))
        raw.send(
            can.Message(arbitration_id=FrameId.STATION_HEARTBEAT, data=hb, is_extended_id=False)
        )
        _wait(lambda: station.health().connected)
        assert station._notifier.exception is not None  # python-can saw it, we handled it
    finally:
        station.close()
        raw.shutdown()


def test_close_is_idempotent_and_sends_after_close_do_nothing(driver) -> None:
    station, _ = driver
    station.close()
    station.close()
    station.send_tendon_velocities(np.zeros(9))
    station.send_heartbeat()
    assert station.health().tx_frames == 0 and not station.health().connected


# --- contract tests against the station node -----------------------------------------------


class Console:
    """A stand-in for the control worker, in lock-step with the station on a virtual clock:
    every 2 ms the driver receives, then sends heartbeat + velocities + drive command, then the
    station handles them and runs its period."""

    PERIOD_S = 0.002

    def __init__(self, sim: LockstepSimulator) -> None:
        self.sim = sim
        self.station = sim.station
        self.velocity = np.zeros(9)
        self.grippers = (True, True, True, True)
        self.ballscrew = 0.0
        self.heartbeats = True
        self.motion = True
        self.last_heartbeat = -1.0

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / self.PERIOD_S)):
            self.step()

    def until(self, cond: Callable[[], bool], timeout: float = 1.0) -> float:
        """Simulated seconds until ``cond`` holds."""
        t0 = self.sim.now
        while not cond():
            if self.sim.now - t0 > timeout:
                raise AssertionError(f"condition not met within {timeout} s (simulated)")
            self.step()
        return self.sim.now - t0

    def step(self) -> None:
        self.sim.receive()
        if self.motion:
            self.station.send_tendon_velocities(self.velocity)
            self.station.command_drive(self.grippers, self.ballscrew)
        if self.heartbeats:
            self.station.send_heartbeat()
            self.last_heartbeat = self.sim.now
        self.sim.respond()
        self.sim.clock.advance(self.PERIOD_S)


@contextlib.contextmanager
def _open_link(cfg: Config) -> Iterator[tuple[CanDriveStation, StationNode, Console]]:
    with LockstepSimulator(cfg, seed=1) as sim:
        console = Console(sim)
        console.until(lambda: (fb := sim.station.latest()) is not None and fb.state == 1)
        yield sim.station, sim.node, console


@pytest.fixture
def link() -> Iterator[tuple[CanDriveStation, StationNode, Console]]:
    with _open_link(CFG) as parts:
        yield parts


def _state(station: CanDriveStation) -> tuple[StationState, StationFault]:
    fb = station.latest()
    assert fb is not None
    return fb.state, fb.faults


def test_feedback_arrives_and_the_link_is_healthy(link) -> None:
    station, node, console = link
    assert station.health().connected
    a = station.latest().sample
    console.run(0.05)
    assert station.latest().sample == a + 25  # 50 ms at 500 Hz, none lost
    b = station.latest()
    assert b.grippers == (GripperState.CLOSED,) * 4 and b.pressure_mpa == pytest.approx(
        0.6, abs=0.01
    )
    console.run(1.0)
    h = station.health()
    assert h.rx_frames > 0 and h.tx_frames > 0 and 50.0 <= h.bus_load_percent <= 70.0
    assert not h.dropped
    assert node.sim_rejects() == {}


def test_feedback_and_heartbeats_flow_between_threads_on_a_real_bus() -> None:
    """Threaded smoke test (and, with PPCM_TEST_CAN_INTERFACE, on that interface)."""
    if ENV_IFACE:
        node_bus = can.Bus(interface=ENV_IFACE, channel=ENV_CHANNEL, bitrate=CFG.can.bitrate)
        bus = can.Bus(interface=ENV_IFACE, channel=ENV_CHANNEL, bitrate=CFG.can.bitrate)
    else:
        channel = f"test-{uuid.uuid4().hex}"
        node_bus = can.Bus(interface="virtual", channel=channel)
        bus = can.Bus(interface="virtual", channel=channel)
    node = StationNode(node_bus, Plant(CFG, seed=1), CFG)
    station = CanDriveStation(bus, CFG, description="contract")
    node.start()
    try:
        _wait(lambda: station.latest() is not None, timeout=10.0)
        a = station.latest().sample
        _wait(lambda: station.latest().sample >= a + 25, timeout=10.0)
        station.send_heartbeat()  # the node leaves BOOT on a console heartbeat
        _wait(lambda: node.sim_state()[0] == StationState.READY, timeout=10.0)
        assert not {"bad_crc", "wrong_dlc", "unknown_id"} & set(station.health().dropped)
    finally:
        station.close()
        node.stop()
        node_bus.shutdown()


def test_velocity_commands_move_the_tendons(link) -> None:
    station, _node, console = link
    v = np.array([4.0, -4.0, 2.0, 0, 0, 0, 1.0, 0, -2.0])
    console.velocity = v
    console.run(0.05)  # past the acceleration ramp
    fb0 = station.latest()
    console.run(0.3)
    fb1 = station.latest()
    rate = (fb1.tendon_position_mm - fb0.tendon_position_mm) / (fb1.t - fb0.t)
    np.testing.assert_allclose(rate, v, atol=0.05)
    console.velocity = np.zeros(9)


def test_stale_velocity_commands_stop_the_motors(link) -> None:
    station, _, console = link
    console.velocity = np.full(9, 5.0)
    console.run(0.1)
    console.motion = False  # heartbeats continue, velocity frames stop
    console.run(0.05)
    p0 = station.latest().tendon_position_mm.copy()
    console.run(0.1)
    moved = np.abs(station.latest().tendon_position_mm - p0)
    assert moved.max() < 0.02  # would be 0.5 mm if the station kept the last command
    assert _state(station) == (StationState.READY, StationFault.NONE)  # stopped, not latched


def test_gripper_commands_move_the_grippers(link) -> None:
    station, node, console = link
    console.grippers = (False, False, False, True)  # Table I row 1: d (area I) drives tube 1
    console.until(lambda: station.latest().grippers[:3] == (GripperState.OPEN,) * 3)
    assert station.latest().grippers[3] == GripperState.CLOSED
    console.grippers = (False, True, False, True)  # not in Table I: refused
    console.until(lambda: StationFault.INVALID_GRIPPER_COMBINATION in _state(station)[1])
    assert station.latest().grippers[1] == GripperState.OPEN
    assert node.sim_rejects().get("invalid_gripper_combination", 0) >= 1


def test_missing_console_heartbeat_trips_the_station_watchdog_at_the_link_timeout(link) -> None:
    station, _node, console = link
    console.velocity = np.full(9, 3.0)
    console.run(0.05)
    console.heartbeats = False
    console.motion = False
    t_last = console.last_heartbeat
    console.until(lambda: _state(station)[0] == StationState.SAFE_HOLD)
    elapsed = console.sim.now - t_last
    timeout = CFG.control.link_timeout_s
    assert timeout <= elapsed <= timeout + 3 * Console.PERIOD_S  # detected + announced + seen
    assert StationFault.WATCHDOG in _state(station)[1]
    console.run(0.2)
    assert station.latest().grippers == (GripperState.CLOSED,) * 4
    # heartbeats and motion resume: still latched, nothing moves
    console.heartbeats = console.motion = True
    console.run(0.1)
    p0 = station.latest().tendon_position_mm.copy()
    console.run(0.1)
    assert _state(station)[0] == StationState.SAFE_HOLD
    assert np.abs(station.latest().tendon_position_mm - p0).max() < 0.02
    station.clear_faults()
    console.until(lambda: _state(station) == (StationState.READY, StationFault.NONE))
    p1 = station.latest().tendon_position_mm.copy()
    console.run(0.1)
    assert (station.latest().tendon_position_mm - p1).min() > 0.2  # moving again (0.3 nominal)


def test_silent_station_is_reported_as_link_lost_at_the_link_timeout(link) -> None:
    station, node, console = link
    assert station.health().connected
    node.set_silent(True)
    elapsed = console.until(lambda: not station.health().connected)
    # the last heartbeat left up to 20 ms before the silence
    timeout = CFG.control.link_timeout_s
    assert timeout - 0.02 <= elapsed <= timeout + Console.PERIOD_S
    assert station.health().heartbeat_age_s >= timeout
    node.set_silent(False)
    console.until(lambda: station.health().connected)


def test_emergency_stop_latches_until_cleared(link) -> None:
    station, node, console = link
    console.velocity = np.full(9, 3.0)
    console.run(0.05)
    station.emergency_stop()
    dt = console.until(lambda: _state(station)[0] == StationState.SAFE_HOLD)
    assert dt <= 2 * Console.PERIOD_S  # one frame each way, announced at once, next sample
    assert StationFault.EMERGENCY_STOP in _state(station)[1]
    assert node.sim_state()[0] == StationState.SAFE_HOLD
    console.run(0.05)
    p0 = station.latest().tendon_position_mm.copy()
    console.run(0.15)
    assert np.abs(station.latest().tendon_position_mm - p0).max() < 0.02
    assert _state(station)[0] == StationState.SAFE_HOLD  # still latched with commands flowing
    station.clear_faults()
    console.until(lambda: _state(station) == (StationState.READY, StationFault.NONE))


def test_frame_loss_leaves_complete_samples_and_a_live_link(link) -> None:
    station, node, console = link
    node.inject_frame_loss(10.0)
    console.run(0.3)
    h = station.health()
    assert h.connected
    assert h.dropped.get("incomplete_sample", 0) > 0
    a = station.latest().sample
    console.run(0.1)
    assert station.latest().sample > a
    assert node.sim_stats()["lost_frames"] > 0


def test_one_drive_frame_per_tick_carries_grippers_and_ballscrew_together(link) -> None:
    """Regression (issue 12): grippers and ballscrew were two calls, each able to send the
    frame; when the send limiter opened between them, a frame carried this tick's all-closed
    grippers with the previous tick's velocity. Every frame must carry one tick's pair."""
    station, _node, console = link
    sent: list[tuple[tuple[bool, ...], float]] = []
    real_send = station._send

    def spy(fid, data):
        if fid == FrameId.DRIVE_COMMAND:
            v = P.decode(fid, data).values
            sent.append(
                (
                    tuple(bool(v[n]) for n in GRIPPER_CMD_SIGNALS),
                    v["BallscrewVelocity"],
                )
            )
        return real_send(fid, data)

    station._send = spy
    pairs = [((True, True, True, True), 0.0), ((False, False, False, True), 6.0)]
    for k in range(200):  # alternate every tick, and every few ticks, at every limiter phase
        closed, v = pairs[(k // (1 + k % 3)) % 2]
        console.grippers, console.ballscrew = closed, v
        console.step()
    assert sent and set(sent) <= set(pairs)


def test_open_station_embeds_a_simulator_on_a_private_channel() -> None:
    with open_station(CFG) as h1, open_station(CFG) as h2:
        assert h1.description != h2.description and "(simulator)" in h1.description
        assert h1.simulator is not None
        h1.station.send_heartbeat()
        _wait(lambda: h1.station.latest() is not None and h2.station.latest() is not None)
        _wait(lambda: h1.station.latest().state == StationState.READY)
        time.sleep(0.05)
        assert h2.station.latest().state == StationState.BOOT  # h1's heartbeat did not leak
        assert h1.station.health().description == h1.description
    h1.close()  # idempotent
    assert not h1.simulator.running


def test_open_station_refuses_a_bad_bitrate() -> None:
    with pytest.raises(ValueError, match="bitrate = 5: out of range"):
        open_station(CFG, bitrate=5)
