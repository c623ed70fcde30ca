"""Authenticated fault release (SecOC, ``devices/secoc.py``): key file, station checks, replay.

The station is the real firmware (``StationNode``) and the console the real driver, in lock
step on a virtual clock; the attacker is a third node on the same bus that knows the DBC, the
CRC and the counters but not the pairing key.
"""

from __future__ import annotations

import os
import stat

import can
import pytest

from ppcm_gui.core.config import load_config
from ppcm_gui.core.station import StationFault, StationState
from ppcm_gui.devices import secoc
from ppcm_gui.devices.protocol import FrameId, default_protocol, encode_clear_faults
from ppcm_gui.devices.sim.lockstep import LockstepSimulator

P = default_protocol()
CFG = load_config(use_user_file=False)
PERIOD = 1.0 / CFG.control.rate_hz


# --- the pairing key --------------------------------------------------------------------------


def test_the_key_is_created_on_first_pairing_with_mode_0600_and_kept(tmp_path) -> None:
    path = tmp_path / "cfg" / "ppcm-gui" / "station.key"
    key = secoc.load_or_create_key(path)
    assert len(key) == secoc.KEY_BYTES
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert secoc.load_or_create_key(path) == key  # the same robot next time
    assert secoc.load_or_create_key(tmp_path / "other.key") != key  # per robot


def test_the_key_lives_beside_the_user_config(monkeypatch, tmp_path) -> None:
    monkeypatch.delenv(secoc.KEY_ENV, raising=False)
    monkeypatch.delenv("PPCM_CONFIG", raising=False)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path))
    assert secoc.pairing_key_path() == tmp_path / "ppcm-gui" / "station.key"


def test_a_key_others_may_read_or_of_the_wrong_size_is_refused(tmp_path) -> None:
    path = tmp_path / "station.key"
    secoc.load_or_create_key(path)
    os.chmod(path, 0o644)
    with pytest.raises(secoc.PairingKeyError, match="chmod 600"):
        secoc.load_or_create_key(path)
    path.write_bytes(b"short")
    os.chmod(path, 0o600)
    with pytest.raises(secoc.PairingKeyError, match="expected a 32-byte"):
        secoc.load_or_create_key(path)


def test_the_mac_covers_id_payload_and_freshness() -> None:
    key = bytes(range(32))
    base = secoc.clear_mac(key, 0x130, b"\x01\x02\x03", 0x12345678)
    assert base == secoc.clear_mac(key, 0x130, b"\x01\x02\x03", 0x12345678)
    assert base != secoc.clear_mac(key, 0x131, b"\x01\x02\x03", 0x12345678)
    assert base != secoc.clear_mac(key, 0x130, b"\x01\x02\x04", 0x12345678)
    assert base != secoc.clear_mac(key, 0x130, b"\x01\x02\x03", 0x12345679)
    assert base != secoc.clear_mac(bytes(32), 0x130, b"\x01\x02\x03", 0x12345678)


# --- the station's checks, lock step ----------------------------------------------------------


class _Bench:
    """Lock-step simulator, driven by hand: heartbeats every period, plus an attacker bus."""

    def __init__(self) -> None:
        self.sim = LockstepSimulator(CFG)
        channel = self.sim.description.split()[0].split(":", 1)[1]
        self.attacker = can.Bus(interface="virtual", channel=channel)
        self.sniffed: list[can.Message] = []

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / PERIOD)):
            self.sim.receive()
            self.sim.station.send_heartbeat()
            self.sim.respond()
            self.sim.clock.advance(PERIOD)
            for m in iter(lambda: self.attacker.recv(0), None):
                self.sniffed.append(m)

    def state(self) -> tuple[StationState, StationFault]:
        return self.sim.node.sim_state()

    def inject(self, fid: int, data: bytes) -> None:
        self.attacker.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))

    def close(self) -> None:
        self.attacker.shutdown()
        self.sim.close()


@pytest.fixture
def bench():
    b = _Bench()
    try:
        yield b
    finally:
        b.close()


HELD = (StationState.SAFE_HOLD, StationFault.EMERGENCY_STOP)


def _stopped(bench: _Bench) -> None:
    bench.run(0.05)
    assert bench.state()[0] == StationState.READY
    bench.sim.station.emergency_stop()
    bench.run(0.05)
    assert bench.state() == HELD


def test_a_forged_clear_does_not_release_an_emergency_stop(bench) -> None:
    """The issue's attack: valid CRC, any counter, no key. Refused, counted, still held."""
    _stopped(bench)
    for counter in range(16):  # every counter, so the alive-counter check cannot be why
        low = bench.sim.station._freshness % 65536  # even knowing the challenge
        bench.inject(
            FrameId.CLEAR_FAULTS,
            P.encode(FrameId.CLEAR_FAULTS, counter, {"FreshnessLow": low, "Mac": counter}),
        )
        bench.run(0.012)
    state, faults = bench.state()
    assert state == StationState.SAFE_HOLD and StationFault.EMERGENCY_STOP in faults
    assert StationFault.COMMAND_INVALID in faults  # a burst of refused clears is reported
    rejects = bench.sim.node.sim_rejects()
    assert rejects.get("clear_bad_mac", 0) + rejects.get("clear_stale_freshness", 0) >= 8
    assert rejects.get("clear_bad_mac", 0) >= 1
    bench.run(0.1)
    bench.sim.station.clear_faults()  # the console, with the key, after the operator's ack
    bench.run(0.02)
    assert bench.state() == (StationState.READY, StationFault.NONE)


def test_a_clear_under_another_key_is_refused(bench) -> None:
    _stopped(bench)
    fresh = bench.sim.station._freshness
    bench.inject(FrameId.CLEAR_FAULTS, encode_clear_faults(P, 0, secoc.KEY_BYTES * b"\x5a", fresh))
    bench.run(0.02)
    assert bench.state() == HELD
    assert bench.sim.node.sim_rejects() == {"clear_bad_mac": 1}


def test_a_recorded_clear_is_refused_on_replay(bench) -> None:
    """A genuine clear, sniffed and replayed after the next stop: its challenge is gone."""
    _stopped(bench)
    bench.sim.station.clear_faults()
    bench.run(0.02)
    assert bench.state()[0] == StationState.READY
    recorded = [m for m in bench.sniffed if m.arbitration_id == FrameId.CLEAR_FAULTS]
    assert len(recorded) == 1
    bench.sim.station.emergency_stop()
    bench.run(0.05)
    assert bench.state() == HELD
    bench.inject(FrameId.CLEAR_FAULTS, bytes(recorded[0].data))
    bench.run(0.02)
    assert bench.state() == HELD
    assert bench.sim.node.sim_rejects().get("clear_stale_freshness") == 1


def test_a_clear_while_the_emergency_stop_is_still_sent_is_refused(bench) -> None:
    """A held stop button resends its frame: the cause persists, the clear is refused."""
    _stopped(bench)
    for _ in range(10):
        bench.sim.station.emergency_stop()
        bench.run(0.01)
        bench.sim.station.clear_faults()
        bench.run(0.002)
    state, faults = bench.state()
    assert state == StationState.SAFE_HOLD and StationFault.EMERGENCY_STOP in faults
    assert bench.sim.node.sim_rejects().get("clear_while_fault_present", 0) >= 5


def test_a_clear_without_console_heartbeats_is_refused_even_with_a_valid_mac(bench) -> None:
    """The watchdog's cause persists while the console is silent."""
    bench.run(0.05)
    for _ in range(round((CFG.control.link_timeout_s + 0.05) / PERIOD)):  # silent: watchdog
        bench.sim.receive()
        bench.sim.respond()
        bench.sim.clock.advance(PERIOD)
    assert bench.state() == (StationState.SAFE_HOLD, StationFault.WATCHDOG)
    bench.sim.receive()
    bench.sim.station.clear_faults()
    bench.sim.respond()
    assert bench.sim.node.sim_rejects().get("clear_without_heartbeat") == 1
    assert bench.state()[0] == StationState.SAFE_HOLD
