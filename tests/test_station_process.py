"""The station in a process of its own: a CanDriveStation here, a StationNode in a spawned child.

Every wait is on a condition; no test measures time.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from ppcm_gui.core.config import load_config
from ppcm_gui.core.station import StationFault, StationState
from ppcm_gui.devices.can_station import CanDriveStation
from ppcm_gui.devices.protocol import DropReason
from ppcm_gui.devices.sim.plant import PlantFault
from ppcm_gui.devices.sim.station_node import StationNode
from ppcm_gui.devices.sim.station_process import (
    STATION_CALLS,
    StationProcess,
    StationProcessError,
    open_station_process,
    start_station_process,
)

# A 0.5 s watchdog and link timeout: a host loaded by other test runs must not trip them here
# (these tests are about the transport and the process, not supervision timing).
CONFIG = load_config(use_user_file=False, overrides={"control": {"link_timeout_s": 0.5}})
WAIT_S = 30.0


def wait_for(pred, timeout: float = WAIT_S) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.01)
    return bool(pred())


def pid_state(pid: int) -> str:
    """'' when no such process, else the /proc state letter (Z = zombie)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return ""
    return stat.rsplit(")", 1)[1].split()[0]


class Heartbeats:
    """The console's heartbeat, as the control loop would send it."""

    def __init__(self, station: CanDriveStation, period: float = 0.01) -> None:
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, args=(station, period), daemon=True)

    def _run(self, station: CanDriveStation, period: float) -> None:
        while not self._stop.wait(period):
            station.send_heartbeat()

    def __enter__(self) -> Heartbeats:
        self._t.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._t.join()


def test_the_handle_has_the_station_node_api() -> None:
    """Every fault-injection and ground-truth call of StationNode is forwarded, by name."""
    public = {n for n in dir(StationNode) if not n.startswith("_")}
    calls = {n for n in public if n.startswith(("sim_", "inject_", "clear_", "set_"))}
    assert calls == STATION_CALLS
    for name in STATION_CALLS | {"start", "stop", "running"}:
        assert hasattr(StationProcess, name), name


def test_console_and_station_in_two_processes() -> None:
    handle = open_station_process(CONFIG)
    sim, station = handle.simulator, handle.station
    try:
        assert isinstance(sim, StationProcess)
        assert sim.pid != os.getpid() and pid_state(sim.pid) not in ("", "Z")
        with Heartbeats(station):
            assert wait_for(lambda: station.station_state()[0] == StationState.READY)
            assert wait_for(lambda: station.health().connected)  # station heartbeats arrive
            first = station.latest()
            assert first is not None
            assert wait_for(lambda: station.latest().sample >= first.sample + 50)
            fb = station.latest()
            assert fb.tendon_position_mm.shape == (9,) and fb.tendon_tension_n.shape == (9,)
            assert np.all(np.isfinite(fb.tendon_tension_n))
            health = station.health()
            assert health.dropped.get(DropReason.INCOMPLETE_SAMPLE.value, 0) == 0
            assert health.rx_frames > 0 and health.tx_frames > 0
            assert sim.sim_state()[0] == StationState.READY  # ground truth over the pipe
            assert np.all(np.isfinite(sim.sim_configuration()))
            stats = sim.sim_stats()
            assert stats["rx_frames"] > 0 and stats["tx_frames"] > 0
            # console -> station over the wire, seen in the child's ground truth and back
            station.emergency_stop()
            assert wait_for(lambda: sim.sim_state()[1] & StationFault.EMERGENCY_STOP)
            assert wait_for(lambda: station.station_state()[1] & StationFault.EMERGENCY_STOP)
            assert station.station_state()[0] == StationState.SAFE_HOLD
    finally:
        handle.close()
    assert not sim.running


def test_fault_injection_is_forwarded() -> None:
    handle = open_station_process(CONFIG)
    sim, station = handle.simulator, handle.station
    try:
        with Heartbeats(station):
            assert wait_for(lambda: station.health().connected)
            sim.inject_plant_fault(PlantFault.PRESSURE_LOSS)
            assert wait_for(lambda: sim.sim_state()[1] & StationFault.PRESSURE_LOW)
            assert wait_for(lambda: station.station_state()[1] & StationFault.PRESSURE_LOW)
            sim.clear_plant_fault(PlantFault.PRESSURE_LOSS)
            sim.set_silent(True)  # the station stops transmitting: the link goes quiet
            assert wait_for(lambda: not station.health().connected)
            sim.set_silent(False)
            assert wait_for(lambda: station.health().connected)
            sim.inject_frame_loss(0.0)
            sim.inject_bus_off(0.0)
            assert isinstance(sim.sim_rejects(), dict)
            assert sim.sim_frames_per_second() >= 0.0
            assert sim.sim_bus_load_percent() >= 0.0
            assert sim.sim_tensions().shape == (9,)
            assert np.isfinite(sim.sim_energy())
            sim.sim_section_lengths()
            sim.sim_free_lengths()
            with pytest.raises(ValueError, match="out of range"):  # raised in the child
                sim.inject_frame_loss(200.0)
            with pytest.raises(ValueError, match="not allowed"):
                sim.call("stop")
    finally:
        handle.close()


def test_close_leaves_no_process_and_no_socket() -> None:
    sim = start_station_process(CONFIG)
    pid, sock = sim.pid, sim.channel
    directory = os.path.dirname(sock)
    assert os.path.exists(sock)
    bus = sim.open_bus()
    bus.shutdown()
    sim.close()
    sim.close()  # idempotent
    assert sim.failure is None  # asked to stop: not a crash
    assert pid_state(pid) == ""  # exited and reaped
    assert not os.path.exists(directory)
    assert all(p.pid != pid for p in multiprocessing.active_children())
    with pytest.raises(StationProcessError, match="closed"):
        sim.sim_state()


def test_a_crashed_child_is_reported() -> None:
    told: list[str] = []
    sim = start_station_process(CONFIG, on_exit=told.append)
    bus = sim.open_bus()
    try:
        assert wait_for(lambda: bus.recv(0.05) is not None and bus.peers == 1)
        directory = os.path.dirname(sim.channel)
        os.kill(sim.pid, signal.SIGKILL)
        assert wait_for(lambda: sim.failure is not None)
        assert "died" in sim.failure and str(-signal.SIGKILL) in sim.failure
        assert wait_for(lambda: told == [sim.failure])
        assert not sim.running
        with pytest.raises(StationProcessError, match="died"):
            sim.sim_stats()
        # the console's bus sees the station leave the wire (and hears nothing more)
        assert wait_for(lambda: bus.recv(0.05) is None and bus.peers == 0)
    finally:
        bus.shutdown()
        sim.close()
    assert not os.path.exists(directory)


def _orphan_maker(conn) -> None:
    """A daemonic process (as the console's control process is) that starts a station and then
    dies without closing it."""
    sim = start_station_process(CONFIG)
    conn.send((sim.pid, sim.channel))
    os.kill(os.getpid(), signal.SIGKILL)


def test_the_child_stops_when_its_parent_dies() -> None:
    ctx = multiprocessing.get_context("spawn")
    r, w = ctx.Pipe(duplex=False)
    parent = ctx.Process(target=_orphan_maker, args=(w,), daemon=True)
    parent.start()
    w.close()
    try:
        assert r.poll(120.0)
        pid, sock = r.recv()
        assert wait_for(lambda: pid_state(pid) in ("", "Z"))
        assert wait_for(lambda: not os.path.exists(os.path.dirname(sock)))  # it cleaned up
    finally:
        parent.join(30.0)
        r.close()


def test_a_start_up_failure_is_reported() -> None:
    with pytest.raises(StationProcessError, match="start-up failed"):
        start_station_process(CONFIG, rate_hz=1.0)  # StationNode refuses the rate
