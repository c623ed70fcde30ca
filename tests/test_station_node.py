"""StationNode as firmware: command validation, staleness, watchdog, fault injection, statistics.

A recording fake plant makes the node's decisions observable exactly; raw frames are built with
the protocol codec, so the node is tested without the console driver.
"""

from __future__ import annotations

import itertools
import threading
import time
import uuid
from collections.abc import Callable, Iterator

import can
import numpy as np
import pytest

from ppcm_gui.control.grippers import BackboneActuator, InvalidGripperState, area_of, tube_status
from ppcm_gui.core.config import load_config
from ppcm_gui.core.station import GripperState, StationFault, StationState
from ppcm_gui.devices.protocol import (
    AliveCounters,
    FrameId,
    default_protocol,
    drive_command_values,
    encode_clear_faults,
    encode_tendon_velocities,
    frame_bits_worst_case,
)
from ppcm_gui.devices.secoc import load_or_create_key
from ppcm_gui.devices.sim.station_node import VELOCITY_STALE_S, StationNode, table_i_allows

P = default_protocol()
CFG = load_config(use_user_file=False)


class FakePlant:
    """Records what the node commands; tendons integrate velocity, grippers follow at once."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.steps: list[tuple[float, np.ndarray, float, tuple[bool, ...]]] = []
        self.pos = np.zeros(9)
        self.grip: tuple[bool, ...] = (True, True, True, True)
        self.ballscrew = 0.0
        self.holds = 0
        self.released = 0

    def step(self, dt, vel, bs, grip) -> None:
        with self.lock:
            self.steps.append((dt, np.array(vel), bs, tuple(grip)))
            self.pos += np.asarray(vel) * dt
            self.ballscrew += bs * dt
            self.grip = tuple(grip)

    def read_tendon_positions(self) -> np.ndarray:
        return self.pos.copy()

    def read_tensions(self) -> np.ndarray:
        return np.full(9, 5.0)

    def read_grippers(self) -> tuple[GripperState, ...]:
        return tuple(GripperState.CLOSED if g else GripperState.OPEN for g in self.grip)

    def read_ballscrew_position(self) -> float:
        return self.ballscrew

    def read_pressure(self) -> float:
        return 0.6

    def faults(self) -> StationFault:
        return StationFault.NONE

    def hold(self) -> None:
        self.holds += 1

    def release_hold(self) -> None:
        self.released += 1

    def last(self):
        with self.lock:
            return self.steps[-1]


class RawConsole:
    """Sends protocol frames on a bus object of its own, with correct counters."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.counters = AliveCounters()

    def send(self, fid: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))

    def frame(self, fid: FrameId, values: dict[str, float] | None = None) -> None:
        self.send(fid, P.encode(fid, self.counters.next(fid), values or {}))

    def heartbeat(self) -> None:
        self.frame(FrameId.CONSOLE_HEARTBEAT)

    def velocities(self, v) -> None:
        for fid, data in encode_tendon_velocities(P, self.counters, v):
            self.send(fid, data)

    def drive(self, closed, ballscrew: float) -> None:
        self.frame(FrameId.DRIVE_COMMAND, drive_command_values(closed, ballscrew))

    def freshness(self, received: list[can.Message] | None = None) -> int:
        """The challenge of the newest station heartbeat received so far (or in ``received``)."""
        for m in received if received is not None else iter(lambda: self.bus.recv(0), None):
            if m.arbitration_id == FrameId.STATION_HEARTBEAT:
                self._freshness = int(P.decode(m.arbitration_id, bytes(m.data)).values["Freshness"])
        return getattr(self, "_freshness", 0)

    def clear(self, *, key: bytes | None = None, freshness: int | None = None) -> None:
        """An authenticated ClearFaults (the pairing key, the newest challenge by default)."""
        fid = FrameId.CLEAR_FAULTS
        f = self.freshness() if freshness is None else freshness
        k = load_or_create_key() if key is None else key
        self.send(fid, encode_clear_faults(P, self.counters.next(fid), k, f))


def _wait(cond: Callable[[], bool], timeout: float = 5.0) -> None:
    """Wall-clock wait for the threaded tests (a condition, never a duration)."""
    t0 = time.perf_counter()
    while not cond():
        if time.perf_counter() - t0 > timeout:
            raise AssertionError(f"condition not met within {timeout} s")
        time.sleep(0.001)


class Lockstep:
    """The node on a virtual clock: ``run`` services it every millisecond of simulated time,
    sending console heartbeats every 10 ms while ``beat`` is set, as a live console does."""

    STEP_S = 0.001

    def __init__(self, node: StationNode, console: RawConsole) -> None:
        self.node, self.console = node, console
        self.t = 100.0
        self.beat = False
        self._last_beat = -1.0

    def clock(self) -> float:
        return self.t

    def run(self, seconds: float, each: Callable[[], None] | None = None) -> None:
        for _ in range(round(seconds / self.STEP_S)):
            self._step(each)

    def until(self, cond: Callable[[], bool], timeout: float = 1.0) -> float:
        """Simulated seconds until ``cond`` holds (AssertionError after ``timeout``)."""
        t0 = self.t
        while not cond():
            if self.t - t0 > timeout:
                raise AssertionError(f"condition not met within {timeout} s (simulated)")
            self._step(None)
        return self.t - t0

    def _step(self, each: Callable[[], None] | None) -> None:
        if self.beat and self.t - self._last_beat >= 0.01 - 1e-9:
            self.console.heartbeat()
            self._last_beat = self.t
        if each is not None:
            each()
        self.node.service(self.t)
        self.t += self.STEP_S


@pytest.fixture
def rig() -> Iterator[tuple[StationNode, FakePlant, RawConsole, Lockstep]]:
    channel = f"node-{uuid.uuid4().hex}"
    node_bus = can.Bus(interface="virtual", channel=channel)
    console_bus = can.Bus(interface="virtual", channel=channel)
    plant = FakePlant()
    console = RawConsole(console_bus)
    box: list[Lockstep] = []
    node = StationNode(node_bus, plant, CFG, seed=3, clock=lambda: box[0].clock())
    box.append(Lockstep(node, console))
    try:
        yield node, plant, console, box[0]
    finally:
        node_bus.shutdown()
        console_bus.shutdown()


def _ready(node: StationNode, console: RawConsole, ls: Lockstep) -> None:
    console.heartbeat()
    ls.until(lambda: node.sim_state()[0] == StationState.READY)
    ls.beat = True


@pytest.mark.parametrize("area", [0, 1, 2, 3])
def test_table_i_interlock_matches_the_sequencer_table(area: int) -> None:
    """One Table I: the firmware allows what the sequencer's manual command allows, plus the
    power-up calibration's all-open. A tube is never clamped by nothing (issue 13)."""
    act = BackboneActuator(CFG.drive, CFG.sections)
    pos = {0: -5.0, 1: 30.0, 2: 150.0, 3: 250.0}[area]
    assert area_of(pos, CFG.drive) == area if area else True
    for combo in itertools.product((False, True), repeat=4):
        a, b, c, d = combo
        try:
            BackboneActuator(CFG.drive, CFG.sections).set_manual(combo, pos)
            expected = True
        except InvalidGripperState:
            expected = combo == (False, False, False, False)  # calibration, station only
        if d:
            try:
                tube_status(a, b, c, area)
                assert expected
            except InvalidGripperState:
                assert not expected
        assert table_i_allows(combo, area) is expected, (combo, area)
    del act


def test_station_refuses_d_open_with_a_tube_held_by_nothing(rig) -> None:
    """The issue's case: a closed, b, c, d open lets tube 2 slide; refused and counted."""
    node, plant, console, ls = rig
    _ready(node, console, ls)
    console.drive((True, True, True, False), 0.0)  # d open for a re-grip: allowed
    ls.run(0.02)
    assert plant.last()[3] == (True, True, True, False)
    for abc in [(True, False, False), (False, True, False), (True, True, False)]:
        console.drive((*abc, False), 0.0)
        ls.run(0.02)
        assert plant.last()[3] == (True, True, True, False), abc  # previous command kept
        assert StationFault.INVALID_GRIPPER_COMBINATION in node.sim_state()[1]
    assert node.sim_rejects()["invalid_gripper_combination"] == 3


def test_boot_until_the_first_heartbeat_and_no_motion_before(rig) -> None:
    node, plant, console, ls = rig
    ls.run(0.02)
    assert node.sim_state()[0] == StationState.BOOT
    console.velocities(np.full(9, 5.0))
    ls.run(0.01)
    assert np.all(plant.last()[1] == 0.0)
    _ready(node, console, ls)


def test_velocity_commands_are_applied_then_expire_after_the_ride_through_time(rig) -> None:
    node, plant, console, ls = rig
    _ready(node, console, ls)
    v = np.array([1.0, -2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, -9.0])
    ls.run(0.1, each=lambda: console.velocities(v) if round(ls.t * 1e3) % 2 == 0 else None)
    assert np.array_equal(plant.last()[1], v)  # refreshed like a live console: applied
    stale = ls.until(lambda: np.all(plant.last()[1] == 0.0))
    # ride-through: VELOCITY_STALE_S after the last command, within one node period
    assert VELOCITY_STALE_S - 0.002 <= stale <= VELOCITY_STALE_S + 2 / node.rate_hz
    assert node.sim_state() == (StationState.READY, StationFault.NONE)  # stopped, not latched
    ls.run(0.02, each=lambda: console.velocities(v))
    assert np.array_equal(plant.last()[1], v)  # the next fresh command resumes


def test_motion_after_the_last_fresh_command_is_bounded(rig) -> None:
    """Worst case run-on after the console goes quiet: full speed for the staleness time."""
    node, plant, console, ls = rig
    _ready(node, console, ls)
    vmax = CFG.drive.tendon_speed_max_mm_s
    ls.run(0.05, each=lambda: console.velocities(np.full(9, vmax)))
    before = plant.pos.copy()
    ls.run(0.2)  # silence (heartbeats go on: a stalled control tick, not a dead console)
    run_on_mm = float(np.max(plant.pos - before))
    bound_mm = vmax * (VELOCITY_STALE_S + 1 / node.rate_hz)
    assert 0.0 < run_on_mm <= bound_mm + 1e-9  # 20 mm/s x 17 ms = 0.34 mm of tendon travel


def test_over_limit_and_corrupt_commands_are_rejected_and_counted(rig) -> None:
    node, plant, console, ls = rig
    _ready(node, console, ls)
    console.velocities(np.full(9, 25.0))  # DBC allows 100, the drive only 20 mm/s
    good = P.encode(
        FrameId.TENDON_VELOCITY_123,
        9,
        dict.fromkeys(("Velocity1", "Velocity2", "Velocity3"), 1.0),
    )
    console.send(FrameId.TENDON_VELOCITY_123, bytes([good[0] ^ 0xFF]) + good[1:])
    console.send(FrameId.STATION_HEARTBEAT, good[:4])  # station-direction ID
    console.send(FrameId.TENDON_VELOCITY_456, good[:6])  # truncated
    ls.run(0.005)
    rej = node.sim_rejects()
    assert rej == {"over_speed_limit": 3, "bad_crc": 1, "unknown_id": 1, "wrong_dlc": 1}
    assert np.all(plant.last()[1] == 0.0)
    # 5 bad commands within 100 ms (foreign IDs do not count)
    assert StationFault.COMMAND_INVALID in node.sim_state()[1]
    console.clear()
    ls.until(lambda: node.sim_state()[1] == StationFault.NONE)


def test_refused_gripper_combination_keeps_the_previous_command(rig) -> None:
    node, plant, console, ls = rig
    _ready(node, console, ls)
    console.drive((True, False, False, True), 0.0)  # row 2 needs d in area II: refused
    ls.until(lambda: StationFault.INVALID_GRIPPER_COMBINATION in node.sim_state()[1])
    assert plant.last()[3] == (True, True, True, True)
    console.drive((False, False, False, True), 0.0)  # row 1, d in area I
    ls.until(lambda: plant.last()[3] == (False, False, False, True))
    assert StationFault.INVALID_GRIPPER_COMBINATION not in node.sim_state()[1]


def test_a_moving_ballscrew_stops_when_its_command_goes_stale(rig) -> None:
    node, plant, console, ls = rig
    _ready(node, console, ls)
    console.drive((True, True, True, True), 4.0)
    ls.until(lambda: plant.last()[2] == pytest.approx(4.0), timeout=0.01)
    stale = ls.until(lambda: plant.last()[2] == 0.0)
    assert 0.020 <= stale <= 0.025 + 2 / node.rate_hz
    assert node.sim_state() == (StationState.READY, StationFault.NONE)  # no latch


def test_watchdog_latches_hold_and_clear_needs_a_live_heartbeat(rig) -> None:
    node, plant, console, ls = rig
    console.heartbeat()
    ls.until(lambda: node.sim_state()[0] == StationState.READY)
    latched = ls.until(lambda: node.sim_state()[0] == StationState.SAFE_HOLD)
    assert CFG.control.link_timeout_s - 0.01 <= latched <= CFG.control.link_timeout_s + 0.005
    assert node.sim_state()[1] == StationFault.WATCHDOG and plant.holds == 1
    assert plant.last()[3] == (True, True, True, True)
    ls.run(0.15)
    console.clear()  # heartbeat stale: refused
    ls.run(0.002)
    assert node.sim_rejects().get("clear_without_heartbeat") == 1
    assert node.sim_state()[0] == StationState.SAFE_HOLD
    ls.beat = True
    ls.run(0.02)
    console.clear()
    ls.until(lambda: node.sim_state() == (StationState.READY, StationFault.NONE))
    assert plant.released == 1


def test_emergency_stop_frame_latches_immediately(rig) -> None:
    node, plant, console, ls = rig
    _ready(node, console, ls)
    while console.bus.recv(0) is not None:
        pass
    console.frame(FrameId.EMERGENCY_STOP, {"Source": 0})
    node.service(ls.t)  # handled at reception, before the next period
    assert node.sim_state() == (StationState.SAFE_HOLD, StationFault.EMERGENCY_STOP)
    assert plant.holds == 1
    announced = [m for m in iter(lambda: console.bus.recv(0), None)]
    hb = [P.decode(m.arbitration_id, bytes(m.data)) for m in announced]
    console.freshness(announced)
    assert any(
        d.frame_id == FrameId.STATION_HEARTBEAT and d.values["State"] == StationState.SAFE_HOLD
        for d in hb
    )  # announced by its own heartbeat at once, not only in the next 20 ms one
    console.velocities(np.full(9, 5.0))
    ls.run(0.01)
    assert np.all(plant.last()[1] == 0.0)
    console.clear()  # the emergency stop's frame is 10 ms old: its cause persists
    ls.run(0.002)
    assert node.sim_rejects().get("clear_while_fault_present") == 1
    ls.run(0.02)
    console.clear()
    ls.until(lambda: node.sim_state() == (StationState.READY, StationFault.NONE))


class _FaultyPlant(FakePlant):
    """Reports a station-detected fault while ``fault`` is set."""

    fault = StationFault.NONE

    def faults(self) -> StationFault:
        return self.fault


@pytest.mark.parametrize(
    "fault",
    [
        StationFault.PRESSURE_LOW,
        StationFault.MOTOR_STALL,
        StationFault.TENSION_SENSOR,
        StationFault.BALLSCREW_LIMIT,
    ],
)
def test_a_fault_the_station_detects_holds_at_once_and_clears_only_when_gone(fault) -> None:
    channel = f"node-{uuid.uuid4().hex}"
    node_bus = can.Bus(interface="virtual", channel=channel)
    console_bus = can.Bus(interface="virtual", channel=channel)
    plant = _FaultyPlant()
    console = RawConsole(console_bus)
    box: list[Lockstep] = []
    node = StationNode(node_bus, plant, CFG, clock=lambda: box[0].clock())
    ls = Lockstep(node, console)
    box.append(ls)
    try:
        _ready(node, console, ls)
        v = np.full(9, 5.0)
        ls.run(0.02, each=lambda: console.velocities(v))
        assert np.array_equal(plant.last()[1], v)
        plant.fault = fault
        n = len(plant.steps)
        ls.run(0.004, each=lambda: console.velocities(v))
        # the period that saw the fault holds; nothing moves in the periods after it
        assert node.sim_state() == (StationState.SAFE_HOLD, fault) and plant.holds == 1
        assert all(np.all(st[1] == 0.0) for st in plant.steps[n + 1 :])
        console.clear()  # cause still present: refused
        ls.run(0.005)
        assert node.sim_rejects().get("clear_while_fault_present") == 1
        assert node.sim_state()[0] == StationState.SAFE_HOLD
        plant.fault = StationFault.NONE
        ls.run(0.025)  # the refused clear renewed the challenge: the next heartbeat has it
        console.clear()
        ls.until(lambda: node.sim_state() == (StationState.READY, StationFault.NONE))
    finally:
        node_bus.shutdown()
        console_bus.shutdown()


def test_transmit_rate_and_bus_load_match_the_frame_mix(rig) -> None:
    node, _, _console, ls = rig
    ls.run(1.05)
    fps = node.sim_frames_per_second()
    # 6 feedback frames per period + 50 Hz heartbeat
    assert fps == pytest.approx(3050, rel=0.01)
    expected_bits_per_s = 500 * (5 * 135 + frame_bits_worst_case(6)) + 50 * 135
    assert node.sim_bus_load_percent() == pytest.approx(expected_bits_per_s / 1e4, rel=0.02)


def test_frame_loss_drops_about_the_requested_fraction(rig) -> None:
    node, _, _, ls = rig
    node.inject_frame_loss(40.0)
    ls.run(0.3)
    s = node.sim_stats()
    assert s["lost_frames"] / (s["lost_frames"] + s["tx_frames"]) == pytest.approx(0.4, abs=0.05)
    with pytest.raises(ValueError, match=r"percent = 120: out of range, allowed \[0, 100\]"):
        node.inject_frame_loss(120)


def test_silence_and_bus_off_stop_transmission(rig) -> None:
    node, _, console, ls = rig
    raw = console.bus

    def drain() -> int:
        return sum(1 for _ in iter(lambda: raw.recv(0), None))

    node.set_silent(True)
    drain()
    ls.run(0.05)
    assert drain() == 0
    node.set_silent(False)
    ls.run(0.005)
    assert drain() > 0
    node.inject_bus_off(0.1)
    drain()
    ls.run(0.09)
    assert drain() == 0
    ls.run(0.02)
    assert drain() > 0  # recovered
    with pytest.raises(ValueError, match="duration_s"):
        node.inject_bus_off(-1)


def test_frames_are_handled_on_arrival_while_the_plant_steps() -> None:
    """Threaded node: the receive thread (the CAN interrupt) latches an emergency stop while
    the periodic thread is still inside a plant step, and stamps it at reception."""
    gate = threading.Event()
    entered = threading.Event()

    class SlowPlant(FakePlant):
        def step(self, dt, vel, bs, grip) -> None:
            entered.set()
            gate.wait(5.0)
            super().step(dt, vel, bs, grip)

    channel = f"node-{uuid.uuid4().hex}"
    node_bus = can.Bus(interface="virtual", channel=channel)
    console = RawConsole(can.Bus(interface="virtual", channel=channel))
    node = StationNode(node_bus, SlowPlant(), CFG)
    node.start()
    try:
        console.heartbeat()
        _wait(lambda: node.sim_state()[0] == StationState.READY or entered.is_set())
        _wait(entered.is_set)
        console.heartbeat()
        console.frame(FrameId.EMERGENCY_STOP, {"Source": 0})
        _wait(lambda: node.sim_state()[0] == StationState.SAFE_HOLD)
        assert not gate.is_set()  # the plant step has not returned: handled on arrival
    finally:
        gate.set()
        node.stop()
        node_bus.shutdown()
        console.bus.shutdown()


def test_construction_and_stop_are_checked_and_idempotent() -> None:
    bus = can.Bus(interface="virtual", channel=f"node-{uuid.uuid4().hex}")
    try:
        with pytest.raises(ValueError, match=r"rate_hz = 5: out of range, allowed \[10, 5000\]"):
            StationNode(bus, FakePlant(), CFG, rate_hz=5)
        node = StationNode(bus, FakePlant(), CFG, rate_hz=200)
        node.stop()  # before start: fine
        node.start()
        with pytest.raises(RuntimeError):
            node.start()
        _wait(lambda: node.sim_stats()["periods"] >= 5)
        node.stop()
        node.stop()
        assert not node.running
    finally:
        bus.shutdown()


def test_plant_pass_through_is_serialised_with_the_loop() -> None:
    bus = can.Bus(interface="virtual", channel=f"node-{uuid.uuid4().hex}")
    plant = FakePlant()
    node = StationNode(bus, plant, CFG)
    node.start()
    try:
        proxy = node.plant
        assert proxy.read_pressure() == 0.6 and proxy.holds == 0
        done = threading.Event()
        with node._plant_lock:  # as if the loop were inside plant.step
            t = threading.Thread(target=lambda: (proxy.hold(), done.set()), daemon=True)
            t.start()
            assert not done.wait(0.03)  # the proxied call waits for the lock
            n = len(plant.steps)
            time.sleep(0.01)
            assert len(plant.steps) == n  # and so does the loop
        assert done.wait(5.0) and plant.holds == 1
        t.join(5.0)
    finally:
        node.stop()
        bus.shutdown()


def test_ppcm_sim_prints_status_and_stops_on_ctrl_c(tmp_path) -> None:
    import signal
    import subprocess
    import sys

    cfg = tmp_path / "empty.toml"
    cfg.write_text("")
    args = ["--interface", "virtual", "--channel", f"cli-{uuid.uuid4().hex}", "--seed", "2"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "ppcm_gui.devices.sim.cli", *args, "--config", str(cfg)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        banner = proc.stdout.readline()
        assert "ppcm-sim: station on virtual:" in banner
        status = proc.stdout.readline()
        assert status.startswith("BOOT") and "frames/s" in status  # no console: stays in BOOT
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert out.strip().endswith("ppcm-sim: stopped") and "Traceback" not in err


def test_ppcm_sim_reports_bad_arguments_clearly(capsys, tmp_path) -> None:
    from ppcm_gui.devices.sim.cli import main

    cfg = tmp_path / "empty.toml"
    cfg.write_text("")
    args = ["--interface", "virtual", "--channel", "x", "--config", str(cfg)]
    assert main([*args, "--rate", "1"]) == 2
    assert "rate_hz = 1.0: out of range, allowed [10, 5000]" in capsys.readouterr().err
    assert main(["--interface", "no-such-interface", "--channel", "x", "--config", str(cfg)]) == 1
    assert "cannot open no-such-interface:x" in capsys.readouterr().err


class _BrokenPlant(FakePlant):
    def step(self, dt, vel, bs, grip) -> None:
        raise RuntimeError("solver diverged")


def test_a_failing_plant_step_latches_fault_and_stops_feedback() -> None:
    channel = f"node-{uuid.uuid4().hex}"
    node_bus = can.Bus(interface="virtual", channel=channel)
    raw = can.Bus(interface="virtual", channel=channel)
    node = StationNode(node_bus, _BrokenPlant(), CFG)
    node.start()
    try:
        _wait(lambda: node.sim_stats()["tick_errors"] >= 10)
        assert node.running and node.sim_state()[0] == StationState.FAULT
        while raw.recv(0) is not None:  # the heartbeat before the first failure said BOOT
            pass
        ids = set()
        heartbeats = 0
        while heartbeats < 3:  # three heartbeats (60 ms of node time) and nothing else
            msg = raw.recv(5.0)
            assert msg is not None, "no heartbeat from the failed node"
            ids.add(msg.arbitration_id)
            if msg.arbitration_id == FrameId.STATION_HEARTBEAT:
                heartbeats += 1
                state = P.decode(msg.arbitration_id, bytes(msg.data)).values["State"]
                assert state == StationState.FAULT
        assert ids == {FrameId.STATION_HEARTBEAT}  # supervision alive, no feedback samples
    finally:
        node.stop()
        node_bus.shutdown()
        raw.shutdown()
