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

from ppcm_gui.config import load_config
from ppcm_gui.control.grippers import InvalidGripperState, tube_status
from ppcm_gui.devices.protocol import (
    AliveCounters,
    FrameId,
    default_protocol,
    drive_command_values,
    encode_tendon_velocities,
    frame_bits_worst_case,
)
from ppcm_gui.devices.sim.station_node import StationNode, table_i_allows
from ppcm_gui.devices.station import GripperState, StationFault, StationState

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


def _wait(cond: Callable[[], bool], timeout: float = 1.0) -> float:
    t0 = time.perf_counter()
    while not cond():
        if time.perf_counter() - t0 > timeout:
            raise AssertionError(f"condition not met within {timeout} s")
        time.sleep(0.001)
    return time.perf_counter() - t0


@pytest.fixture
def rig() -> Iterator[tuple[StationNode, FakePlant, RawConsole]]:
    channel = f"node-{uuid.uuid4().hex}"
    node_bus = can.Bus(interface="virtual", channel=channel)
    console_bus = can.Bus(interface="virtual", channel=channel)
    plant = FakePlant()
    node = StationNode(node_bus, plant, CFG, seed=3)
    node.start()
    try:
        yield node, plant, RawConsole(console_bus)
    finally:
        node.stop()
        node_bus.shutdown()
        console_bus.shutdown()


def _ready(node: StationNode, console: RawConsole) -> None:
    console.heartbeat()
    _wait(lambda: node.sim_state()[0] == StationState.READY)


class _Beat:
    """Heartbeats every 10 ms in the background, as a live console does."""

    def __init__(self, console: RawConsole) -> None:
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, args=(console,), daemon=True)
        self._t.start()

    def _run(self, console: RawConsole) -> None:
        while not self._stop.wait(0.01):
            console.heartbeat()

    def __enter__(self) -> _Beat:
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._t.join(1.0)


@pytest.mark.parametrize("area", [0, 1, 2, 3])
def test_table_i_interlock_matches_the_sequencer_table(area: int) -> None:
    for combo in itertools.product((False, True), repeat=4):
        a, b, c, d = combo
        if not d:
            expected = True  # an open d holds nothing, never refused
        else:
            try:
                tube_status(a, b, c, area)
                expected = True
            except InvalidGripperState:
                expected = False
        assert table_i_allows(combo, area) is expected, (combo, area)


def test_boot_until_the_first_heartbeat_and_no_motion_before(rig) -> None:
    node, plant, console = rig
    time.sleep(0.02)
    assert node.sim_state()[0] == StationState.BOOT
    console.velocities(np.full(9, 5.0))
    time.sleep(0.01)
    assert np.all(plant.last()[1] == 0.0)
    _ready(node, console)


def test_velocity_commands_are_applied_then_expire_after_five_periods(rig) -> None:
    node, plant, console = rig
    with _Beat(console):
        _ready(node, console)
        v = np.array([1.0, -2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, -9.0])
        t_end = time.perf_counter() + 1.0
        while not np.array_equal(plant.last()[1], v):  # refreshed like a live console
            assert time.perf_counter() < t_end, "commands never reached the plant"
            console.velocities(v)
            time.sleep(0.002)
        t0 = time.perf_counter()
        _wait(lambda: np.all(plant.last()[1] == 0.0), timeout=0.2)
        assert time.perf_counter() - t0 <= 0.06  # 10 ms nominal; slack for a loaded machine


def test_over_limit_and_corrupt_commands_are_rejected_and_counted(rig) -> None:
    node, plant, console = rig
    with _Beat(console):
        _ready(node, console)
        console.velocities(np.full(9, 25.0))  # DBC allows 100, the drive only 20 mm/s
        good = P.encode(
            FrameId.TENDON_VELOCITY_123,
            9,
            dict.fromkeys(("Velocity1", "Velocity2", "Velocity3"), 1.0),
        )
        console.send(FrameId.TENDON_VELOCITY_123, bytes([good[0] ^ 0xFF]) + good[1:])
        console.send(FrameId.STATION_HEARTBEAT, good[:4])  # station-direction ID
        console.send(FrameId.TENDON_VELOCITY_456, good[:6])  # truncated
        _wait(lambda: sum(node.sim_rejects().values()) >= 6, timeout=0.5)
        rej = node.sim_rejects()
        assert rej == {"over_speed_limit": 3, "bad_crc": 1, "unknown_id": 1, "wrong_dlc": 1}
        assert np.all(plant.last()[1] == 0.0)
        # 5 bad commands within 100 ms (foreign IDs do not count)
        assert StationFault.COMMAND_INVALID in node.sim_state()[1]
        console.frame(FrameId.CLEAR_FAULTS)
        _wait(lambda: node.sim_state()[1] == StationFault.NONE, timeout=0.5)


def test_refused_gripper_combination_keeps_the_previous_command(rig) -> None:
    node, plant, console = rig
    with _Beat(console):
        _ready(node, console)
        console.drive((True, False, False, True), 0.0)  # row 2 needs d in area II: refused
        _wait(lambda: StationFault.INVALID_GRIPPER_COMBINATION in node.sim_state()[1])
        assert plant.last()[3] == (True, True, True, True)
        console.drive((False, False, False, True), 0.0)  # row 1, d in area I
        _wait(lambda: plant.last()[3] == (False, False, False, True))
        assert StationFault.INVALID_GRIPPER_COMBINATION not in node.sim_state()[1]


def test_ballscrew_velocity_expires_after_100_ms(rig) -> None:
    node, plant, console = rig
    with _Beat(console):
        _ready(node, console)
        console.drive((True, True, True, True), 4.0)
        _wait(lambda: plant.last()[2] == pytest.approx(4.0), timeout=0.2)
        t0 = time.perf_counter()
        _wait(lambda: plant.last()[2] == 0.0, timeout=0.5)
        assert 0.07 <= time.perf_counter() - t0 <= 0.25


def test_watchdog_latches_hold_and_clear_needs_a_live_heartbeat(rig) -> None:
    node, plant, console = rig
    _ready(node, console)
    t0 = time.perf_counter()
    _wait(lambda: node.sim_state()[0] == StationState.SAFE_HOLD, timeout=0.5)
    assert 0.08 <= time.perf_counter() - t0 <= 0.25
    assert node.sim_state()[1] == StationFault.WATCHDOG and plant.holds == 1
    assert plant.last()[3] == (True, True, True, True)
    time.sleep(0.15)
    console.frame(FrameId.CLEAR_FAULTS)  # heartbeat stale: refused
    _wait(lambda: node.sim_rejects().get("clear_without_heartbeat") == 1, timeout=0.5)
    assert node.sim_state()[0] == StationState.SAFE_HOLD
    with _Beat(console):
        console.heartbeat()
        time.sleep(0.01)
        console.frame(FrameId.CLEAR_FAULTS)
        _wait(lambda: node.sim_state() == (StationState.READY, StationFault.NONE), timeout=0.5)
        assert plant.released == 1


def test_emergency_stop_frame_latches_immediately(rig) -> None:
    node, plant, console = rig
    with _Beat(console):
        _ready(node, console)
        console.frame(FrameId.EMERGENCY_STOP, {"Source": 0})
        dt = _wait(lambda: node.sim_state()[0] == StationState.SAFE_HOLD, timeout=0.5)
        assert dt < 0.05 and node.sim_state()[1] == StationFault.EMERGENCY_STOP
        console.velocities(np.full(9, 5.0))
        time.sleep(0.02)
        assert np.all(plant.last()[1] == 0.0)
        console.frame(FrameId.CLEAR_FAULTS)
        _wait(lambda: node.sim_state() == (StationState.READY, StationFault.NONE), timeout=0.5)


def test_transmit_rate_and_bus_load_match_the_frame_mix(rig) -> None:
    node, _, _console = rig
    time.sleep(1.05)
    fps = node.sim_frames_per_second()
    # 6 feedback frames per period + 50 Hz heartbeat, never more; a loaded machine skips periods
    assert 0.1 * 3050 <= fps <= 3050 * 1.02
    expected_bits_per_s = fps / 3050 * (500 * (5 * 135 + frame_bits_worst_case(6)) + 50 * 95)
    assert node.sim_bus_load_percent() == pytest.approx(expected_bits_per_s / 1e4, rel=0.1)


def test_frame_loss_drops_about_the_requested_fraction(rig) -> None:
    node, _, _ = rig
    node.inject_frame_loss(40.0)
    time.sleep(0.3)
    s = node.sim_stats()
    assert s["lost_frames"] / (s["lost_frames"] + s["tx_frames"]) == pytest.approx(0.4, abs=0.1)
    with pytest.raises(ValueError, match=r"percent = 120: out of range, allowed \[0, 100\]"):
        node.inject_frame_loss(120)


def test_silence_and_bus_off_stop_transmission(rig) -> None:
    node, _, console = rig
    raw = console.bus
    node.set_silent(True)
    time.sleep(0.02)
    while raw.recv(0) is not None:
        pass
    time.sleep(0.05)
    assert raw.recv(0) is None
    node.set_silent(False)
    assert raw.recv(0.1) is not None
    node.inject_bus_off(0.1)
    time.sleep(0.02)
    while raw.recv(0) is not None:
        pass
    time.sleep(0.03)
    assert raw.recv(0) is None
    assert raw.recv(0.3) is not None  # recovered
    with pytest.raises(ValueError, match="duration_s"):
        node.inject_bus_off(-1)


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


def test_plant_pass_through_is_serialised_with_the_loop(rig) -> None:
    node, plant, _ = rig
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
    assert done.wait(1.0) and plant.holds == 1
    t.join(1.0)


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
        t_end = time.perf_counter() + 0.1
        while time.perf_counter() < t_end:
            if (msg := raw.recv(0.01)) is not None:
                ids.add(msg.arbitration_id)
                if msg.arbitration_id == FrameId.STATION_HEARTBEAT:
                    state = P.decode(msg.arbitration_id, bytes(msg.data)).values["State"]
                    assert state == StationState.FAULT
        assert ids == {FrameId.STATION_HEARTBEAT}  # supervision alive, no feedback samples
    finally:
        node.stop()
        node_bus.shutdown()
        raw.shutdown()
