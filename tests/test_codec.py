"""The compiled codec equals cantools' own encoder and decoder, for random messages.

cantools (loading ``resources/ppcm.dbc``) is the reference: ``devices/codec.py`` and the fast
paths of ``Protocol.encode`` / ``Protocol.decode`` must give the same bytes, the same values
and the same errors for every frame, so the DBC stays the single source of truth.
"""

from __future__ import annotations

import math

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.devices.codec import CompiledMessage, compile_message
from ppcm_gui.devices.e2e import DropReason, ProtocolError, e2e_crc
from ppcm_gui.devices.protocol import default_protocol

P = default_protocol()
MESSAGES = sorted(P.database.messages, key=lambda m: m.frame_id)
IDS = [m.frame_id for m in MESSAGES]


def _raw_strategy(message: cantools.database.Message) -> st.SearchStrategy[dict[str, int]]:
    """Any raw value the signal's bits can hold (not only its DBC range)."""
    fields = {}
    for s in message.signals:
        lo, hi = (
            (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1)
            if s.is_signed
            else (
                0,
                (1 << s.length) - 1,
            )
        )
        fields[s.name] = st.integers(lo, hi)
    return st.fixed_dictionaries(fields)


def test_every_message_of_the_dbc_is_compiled() -> None:
    assert all(isinstance(compile_message(m), CompiledMessage) for m in MESSAGES)
    assert set(P._fields) == set(IDS)  # no message falls back to cantools in the hot path


def test_a_big_endian_signal_is_left_to_cantools() -> None:
    sig = cantools.database.Signal("X", start=7, length=8, byte_order="big_endian")
    msg = cantools.database.Message(0x55, "Big", 1, [sig])
    assert compile_message(msg) is None


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_pack_equals_cantools_encode(data: st.DataObject) -> None:
    message = data.draw(st.sampled_from(MESSAGES))
    raw = data.draw(_raw_strategy(message))
    compiled = compile_message(message)
    assert compiled is not None
    expected = message.encode(raw, scaling=False, padding=False, strict=False)
    assert compiled.pack(raw) == expected


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_unpack_equals_cantools_decode(data: st.DataObject) -> None:
    message = data.draw(st.sampled_from(MESSAGES))
    payload = data.draw(st.binary(min_size=message.length, max_size=message.length))
    compiled = compile_message(message)
    assert compiled is not None
    expected = message.decode(payload, decode_choices=False, scaling=False)
    assert compiled.unpack(payload) == expected


def _physical(data: st.DataObject, fid: int) -> dict[str, float]:
    """Values in (and a little beyond) each payload signal's DBC range, some not finite."""
    values: dict[str, float] = {}
    for s in P.specs[fid].signals:
        if s.name in ("Crc", "Counter"):
            continue
        lo, hi = s.raw_min * s.scale + s.offset, s.raw_max * s.scale + s.offset
        span = hi - lo
        values[s.name] = data.draw(
            st.one_of(
                st.floats(lo, hi),
                st.floats(lo - 0.01 * span - 1, hi + 0.01 * span + 1),
                st.sampled_from([math.nan, math.inf, -math.inf]),
            )
            if data.draw(st.integers(0, 9)) == 0
            else st.floats(lo, hi)
        )
    return values


@settings(max_examples=400, deadline=None)
@given(st.data())
def test_protocol_encode_equals_the_cantools_reference(data: st.DataObject) -> None:
    fid = data.draw(st.sampled_from(IDS))
    counter = data.draw(st.integers(0, 40))
    values = _physical(data, fid)
    try:
        expected = P.encode_reference(fid, counter, values)
    except ValueError as exc:
        with pytest.raises(ValueError) as got:
            P.encode(fid, counter, values)
        assert str(got.value) == str(exc)
        return
    assert P.encode(fid, counter, values) == expected


def test_a_missing_signal_is_named_by_both_encoders() -> None:
    fid = IDS[3]
    for encode in (P.encode, P.encode_reference):
        with pytest.raises(ValueError, match="missing"):
            encode(fid, 0, {})


@settings(max_examples=400, deadline=None)
@given(st.data())
def test_protocol_decode_equals_the_cantools_reference(data: st.DataObject) -> None:
    fid = data.draw(st.sampled_from(IDS))
    dlc = P.specs[fid].dlc
    length = data.draw(st.sampled_from([dlc, dlc, dlc, max(0, dlc - 1), min(8, dlc + 1)]))
    payload = bytearray(data.draw(st.binary(min_size=length, max_size=length)))
    if payload and data.draw(st.booleans()):
        payload[0] = e2e_crc(payload, P.specs[fid].data_id)  # mostly a valid CRC
    frame = bytes(payload)
    try:
        expected = P.decode_reference(fid, frame)
    except ProtocolError as exc:
        with pytest.raises(ProtocolError) as got:
            P.decode(fid, frame)
        assert got.value.reason is exc.reason and str(got.value) == str(exc)
        return
    got = P.decode(fid, frame)
    assert got == expected
    assert got.counter == expected.counter and got.values == expected.values


def test_out_of_range_raw_values_are_refused_by_both_decoders() -> None:
    fid = 0x020  # StationHeartbeat: State 0..3 in 4 bits, Faults 0..1023 in 16
    frame = bytearray(8)
    frame[1] = 0xF0  # State = 15
    frame[0] = e2e_crc(frame, P.specs[fid].data_id)
    for decode in (P.decode, P.decode_reference):
        with pytest.raises(ProtocolError) as exc:
            decode(fid, bytes(frame))
        assert exc.value.reason is DropReason.OUT_OF_RANGE
