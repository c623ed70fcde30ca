"""The E2E CRC is crccheck's CRC8H2F: identical results over many inputs, and still fast."""

from __future__ import annotations

import random

from crccheck.crc import Crc8Autosar
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.devices.protocol import crc8_h2f, e2e_crc


def test_every_one_and_two_byte_input_matches_crccheck() -> None:
    for a in range(256):
        assert crc8_h2f(bytes((a,))) == Crc8Autosar.calc(bytes((a,)))
    for a in range(256):
        for b in range(256):
            data = bytes((a, b))
            assert crc8_h2f(data) == Crc8Autosar.calc(data), data.hex()


def test_twenty_thousand_random_frames_match_crccheck() -> None:
    rng = random.Random(17)
    for _ in range(20_000):
        data = rng.randbytes(rng.randint(0, 64))  # classic frames and CAN FD sizes
        assert crc8_h2f(data) == Crc8Autosar.calc(data), data.hex()
    assert crc8_h2f(b"") == Crc8Autosar.calc(b"")


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=2, max_size=8), st.integers(0, 255))
def test_e2e_profile2_crc_is_crccheck_over_payload_and_data_id(payload, data_id) -> None:
    expected = Crc8Autosar.calc(payload[1:] + bytes((data_id,)))
    assert e2e_crc(payload, data_id) == expected


def test_check_value() -> None:
    assert crc8_h2f(b"123456789") == Crc8Autosar.calc(b"123456789") == 0xDF
