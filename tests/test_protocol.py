"""The DBC and its codec: layout requirements, E2E protection, round trips, bus-load budget."""

from __future__ import annotations

import shutil
import subprocess

import cantools
import numpy as np
import pytest
from cantools.autosar.end_to_end import compute_profile2_crc
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.core.station import GripperState
from ppcm_gui.devices.protocol import (
    FEEDBACK_IDS,
    AliveCounters,
    BusLoadMeter,
    CounterSupervisor,
    DropReason,
    FeedbackSample,
    FrameId,
    ProtocolError,
    crc8_h2f,
    decode_feedback,
    default_protocol,
    e2e_crc,
    encode_feedback,
    encode_tendon_velocities,
    frame_bits_worst_case,
)

P = default_protocol()
DB = P.database


def _signal(name: str) -> cantools.database.Signal:
    for m in DB.messages:
        for s in m.signals:
            if s.name == name:
                return s
    raise KeyError(name)


def test_ids_ordered_by_priority_emergency_stop_first() -> None:
    ids = sorted(int(f) for f in FrameId)
    assert ids[0] == FrameId.EMERGENCY_STOP
    assert FrameId.STATION_HEARTBEAT < FrameId.CONSOLE_HEARTBEAT < FrameId.TENDON_VELOCITY_123
    assert max(FrameId.TENDON_VELOCITY_123, FrameId.DRIVE_COMMAND) < min(FEEDBACK_IDS)
    assert all(not m.is_extended_frame and m.frame_id < 0x800 for m in DB.messages)
    assert {m.frame_id for m in DB.messages} == {int(f) for f in FrameId}


def test_every_message_is_e2e_protected_with_a_unique_data_id() -> None:
    data_ids = [s.data_id for s in P.specs.values()]
    assert len(set(data_ids)) == len(data_ids)
    for m in DB.messages:
        crc, counter = m.get_signal_by_name("Crc"), m.get_signal_by_name("Counter")
        assert (crc.start, crc.length, counter.start, counter.length) == (0, 8, 8, 4)
        assert m.comment and all(s.comment for s in m.signals)


@pytest.mark.parametrize(
    ("names", "resolution", "lo", "hi", "unit"),
    [
        ([f"Velocity{i}" for i in range(1, 10)], 0.01, -50.0, 50.0, "mm/s"),
        ([f"Position{i}" for i in range(1, 10)], 0.01, -500.0, 500.0, "mm"),
        ([f"Tension{i}" for i in range(1, 10)], 0.05, 0.0, 100.0, "N"),
        (["BallscrewPosition"], 0.01, 0.0, 300.0, "mm"),
        (["Pressure"], 0.01, 0.0, 1.0, "MPa"),
    ],
)
def test_ranges_and_resolution_meet_the_requirements(names, resolution, lo, hi, unit) -> None:
    for name in names:
        s = _signal(name)
        assert s.scale <= resolution + 1e-12, name
        assert s.minimum <= lo and s.maximum >= hi, name
        assert s.unit == unit, name
        # the declared range must be encodable in the signal's bits
        raw_lo = -(2 ** (s.length - 1)) if s.is_signed else 0
        raw_hi = 2 ** (s.length - 1) - 1 if s.is_signed else 2**s.length - 1
        assert raw_lo * s.scale + s.offset <= s.minimum + 1e-9
        assert raw_hi * s.scale + s.offset >= s.maximum - 1e-9


def _stuffed_length(bits: list[int]) -> int:
    """Length of a bit string after CAN bit stuffing (a complement after 5 equal bits)."""
    out, run, last = 0, 0, None
    for b in bits:
        out += 1
        run = run + 1 if b == last else 1
        last = b
        if run == 5:
            out += 1
            last, run = 1 - b, 1  # the stuff bit starts a new run
    return out


@pytest.mark.parametrize("dlc", range(9))
def test_worst_case_frame_bits_match_an_adversarial_stuffing_pattern(dlc: int) -> None:
    stuffable = 34 + 8 * dlc
    # worst case: 5 equal bits, then runs of 4 equal bits opposite to each stuff bit
    pattern = [0] * 5
    while len(pattern) < stuffable:
        pattern += [1 - pattern[-1]] * 4  # 4 bits equal to the stuff bit just inserted
    pattern = pattern[:stuffable]
    worst = _stuffed_length(pattern) + 10 + 3  # + CRC delimiter, ACK, EOF(7) + IFS(3)
    assert frame_bits_worst_case(dlc) == worst
    assert frame_bits_worst_case(8) == 135


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 8), st.data())
def test_no_bit_string_stuffs_worse_than_the_formula(dlc: int, data) -> None:
    bits = data.draw(st.lists(st.integers(0, 1), min_size=34 + 8 * dlc, max_size=34 + 8 * dlc))
    assert _stuffed_length(bits) + 13 <= frame_bits_worst_case(dlc)


def test_worst_case_bus_load_is_within_70_percent_at_1_mbit() -> None:
    rows = P.bus_load_budget(1_000_000)
    total = sum(r[5] for r in rows)
    assert total <= 70.0
    # the naive one-frame-per-tendon design the layout replaces: 18 x 8-byte frames at 500 Hz
    assert 18 * 135 * 500 / 1e6 * 100 > 100.0
    periodic = [r for r in rows if r[3] >= 500]
    assert len(periodic) == 3 + 1 + 6  # velocities, drive command, feedback sample


def test_crc_matches_cantools_profile2_and_the_standard_check_value() -> None:
    assert crc8_h2f(b"123456789") == 0xDF  # AUTOSAR CRC8H2F check value


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=2, max_size=8), st.integers(0, 255))
def test_e2e_crc_equals_cantools_reference(payload: bytes, data_id: int) -> None:
    assert e2e_crc(payload, data_id) == compute_profile2_crc(payload, data_id)


def _value_strategy(spec_signal) -> st.SearchStrategy[float]:
    return st.integers(spec_signal.raw_min, spec_signal.raw_max).map(
        lambda r: r * spec_signal.scale + spec_signal.offset
    )


@st.composite
def _frames(draw):
    fid = draw(st.sampled_from(sorted(P.specs)))
    spec = P.specs[fid]
    values = {
        s.name: draw(_value_strategy(s)) for s in spec.signals if s.name not in ("Crc", "Counter")
    }
    return fid, draw(st.integers(0, 15)), values


@settings(max_examples=300, deadline=None)
@given(_frames())
def test_every_message_round_trips(frame) -> None:
    fid, counter, values = frame
    data = P.encode(fid, counter, values)
    assert len(data) == P.specs[fid].dlc
    d = P.decode(fid, data)
    assert d.counter == counter
    for name, v in values.items():
        scale = next(s.scale for s in P.specs[fid].signals if s.name == name)
        assert abs(d.values[name] - v) <= scale / 2 + 1e-9, name


@settings(max_examples=200, deadline=None)
@given(_frames(), st.data())
def test_any_single_bit_error_is_caught_by_the_crc(frame, data) -> None:
    fid, counter, values = frame
    raw = bytearray(P.encode(fid, counter, values))
    bit = data.draw(st.integers(0, 8 * len(raw) - 1))
    raw[bit // 8] ^= 1 << (bit % 8)
    with pytest.raises(ProtocolError) as exc:
        P.decode(fid, bytes(raw))
    assert exc.value.reason is DropReason.BAD_CRC


def test_decode_rejects_wrong_dlc_unknown_direction_and_out_of_range() -> None:
    hb = P.encode(FrameId.CONSOLE_HEARTBEAT, 0, {})
    with pytest.raises(ProtocolError) as e:
        P.decode(FrameId.CONSOLE_HEARTBEAT, hb + b"\x00")
    assert e.value.reason is DropReason.WRONG_DLC
    for kwargs in ({"accept": frozenset({0x020})}, {"is_extended": True}, {"is_remote": True}):
        with pytest.raises(ProtocolError) as e:
            P.decode(FrameId.CONSOLE_HEARTBEAT, hb, **kwargs)
        assert e.value.reason is DropReason.UNKNOWN_ID
    with pytest.raises(ProtocolError) as e:
        P.decode(0x7FF, b"\x00" * 8)
    assert e.value.reason is DropReason.UNKNOWN_ID
    # a raw velocity beyond the DBC range but inside the 16 bits, with a valid CRC
    msg = DB.get_message_by_frame_id(FrameId.TENDON_VELOCITY_123)
    raw = bytearray(
        msg.encode(
            {"Crc": 0, "Counter": 1, "Velocity1": 20000, "Velocity2": 0, "Velocity3": 0},
            scaling=False,
            strict=False,
        )
    )
    raw[0] = e2e_crc(raw, P.specs[FrameId.TENDON_VELOCITY_123].data_id)
    with pytest.raises(ProtocolError) as e:
        P.decode(FrameId.TENDON_VELOCITY_123, bytes(raw))
    assert e.value.reason is DropReason.OUT_OF_RANGE


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), 100.01, -1e6])
def test_encode_refuses_values_outside_the_dbc_range_naming_them(bad: float) -> None:
    with pytest.raises(ValueError, match=r"Velocity2 = .*allowed \[-100, 100\]"):
        P.encode(FrameId.TENDON_VELOCITY_123, 0, {"Velocity1": 0, "Velocity2": bad, "Velocity3": 0})
    with pytest.raises(ValueError, match="Velocity3 missing"):
        P.encode(FrameId.TENDON_VELOCITY_123, 0, {"Velocity1": 0, "Velocity2": 0})


def test_counter_supervisor_rejects_repeats_and_backwards_but_resyncs_after_a_gap() -> None:
    sup = CounterSupervisor(P.specs)
    fid = FrameId.FEEDBACK_DRIVE  # 2 ms cycle -> 14 ms resync
    sup.check(fid, 3, 0.000)
    with pytest.raises(ProtocolError) as e:
        sup.check(fid, 3, 0.001)
    assert e.value.reason is DropReason.REPEATED_COUNTER
    with pytest.raises(ProtocolError) as e:
        sup.check(fid, 1, 0.002)
    assert e.value.reason is DropReason.STALE_COUNTER
    sup.check(fid, 4, 0.002)
    sup.check(fid, (4 + 7) % 16, 0.004)  # 6 frames lost: accepted
    sup.check(fid, 11, 0.100)  # same counter after a long gap: resync
    sup.check(FrameId.STATION_HEARTBEAT, 0, 0.0)  # other IDs are independent
    sup.check(fid, 12, 0.101)


def test_alive_counters_wrap_per_message() -> None:
    c = AliveCounters()
    assert [c.next(1) for _ in range(18)] == [*range(16), 0, 1]
    assert c.next(2) == 0


def test_bus_load_meter_counts_worst_case_bits_over_one_second() -> None:
    m = BusLoadMeter(1_000_000)
    for k in range(500):
        m.add(8, now=k * 0.002)
    assert m.frames_per_second(now=0.999) == pytest.approx(500)
    assert m.load_percent(now=0.999) == pytest.approx(500 * 135 / 1e6 * 100)
    assert m.frames_per_second(now=1.5) == pytest.approx(250, abs=1)
    assert m.load_percent(now=10.0) == 0.0
    with pytest.raises(ValueError, match="bitrate"):
        BusLoadMeter(0)


@settings(max_examples=100, deadline=None)
@given(
    st.lists(st.floats(-655.36, 655.35), min_size=9, max_size=9),
    st.lists(st.floats(0.0, 102.35), min_size=9, max_size=9),
    st.tuples(*[st.sampled_from(list(GripperState))] * 4),
    st.floats(0.0, 327.675),
    st.floats(0.0, 1.023),
    st.integers(0, 15),
)
def test_feedback_sample_round_trips_through_its_six_frames(
    pos, ten, grip, bs, pr, counter
) -> None:
    fb = FeedbackSample(np.array(pos), np.array(ten), grip, bs, pr)
    frames = encode_feedback(P, counter, fb)
    assert [f for f, _ in frames] == [int(f) for f in FEEDBACK_IDS]
    merged: dict[str, float] = {}
    for fid, data in frames:
        d = P.decode(fid, data)
        assert d.counter == counter
        merged.update(d.values)
    out = decode_feedback(merged)
    np.testing.assert_allclose(out.tendon_position_mm, pos, atol=0.005 + 1e-9)
    np.testing.assert_allclose(out.tendon_tension_n, ten, atol=0.025 + 1e-9)
    assert out.grippers == grip
    assert abs(out.ballscrew_position_mm - bs) <= 0.0025 + 1e-9
    assert abs(out.pressure_mpa - pr) <= 0.0005 + 1e-9


def test_feedback_saturates_readings_beyond_the_encodable_range() -> None:
    fb = FeedbackSample(
        np.full(9, 1e4), np.full(9, -3.0), (GripperState.OPEN,) * 4, float("nan"), 7.0
    )
    merged: dict[str, float] = {}
    for fid, data in encode_feedback(P, 0, fb):
        merged.update(P.decode(fid, data).values)
    out = decode_feedback(merged)
    assert np.all(out.tendon_position_mm == pytest.approx(655.35))
    assert np.all(out.tendon_tension_n == 0.0)
    assert (out.ballscrew_position_mm, out.pressure_mpa) == (0.0, pytest.approx(1.023))


def test_velocity_frames_carry_nine_tendons_in_order() -> None:
    v = np.arange(9) - 4.0
    frames = encode_tendon_velocities(P, AliveCounters(), v)
    got: dict[str, float] = {}
    for fid, data in frames:
        got.update(P.decode(fid, data).values)
    assert [got[f"Velocity{i + 1}"] for i in range(9)] == pytest.approx(list(v))


def test_cantools_generates_compilable_c_source_for_the_firmware(tmp_path) -> None:
    from cantools.database.can.c_source import generate

    header, source, _fuzzer, _makefile = generate(DB, "ppcm", "ppcm.h", "ppcm.c", "ppcm_fuzzer.c")
    (tmp_path / "ppcm.h").write_text(header)
    (tmp_path / "ppcm.c").write_text(source)
    assert "ppcm_tendon_velocity123_pack" in source
    assert "PPCM_EMERGENCY_STOP_FRAME_ID (0x10u)" in header
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler to check the generated source")
    subprocess.run(
        [cc, "-c", "-std=c99", "-Wall", "-Werror", "ppcm.c", "-o", "ppcm.o"],
        cwd=tmp_path,
        check=True,
        capture_output=True,
        timeout=60,
    )
    assert (tmp_path / "ppcm.o").stat().st_size > 0
