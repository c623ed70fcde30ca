"""AUTOSAR E2E profile 2 protection of a frame, and the verdicts a receiver gives.

Byte 0 of every frame is CRC-8 (polynomial 0x2F, init and xor-out 0xFF) over bytes 1..DLC-1
followed by the message's ``E2EDataID``; the low nibble of byte 1 is a 4-bit alive counter.
The sender counts with :class:`AliveCounters`, the receiver checks with
:class:`CounterSupervisor`; both ends share this module so they cannot drift apart.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from typing import Protocol as _Typing

from crccheck.crc import Crc, Crc8Autosar

COUNTER_MODULO = 16
MAX_DELTA_COUNTER = 7  # forward jumps up to this many are "some frames lost", accepted
EVENT_RESYNC_S = 0.01  # event messages: any counter accepted after this gap
CYCLE_RESYNC_PERIODS = 7  # cyclic messages: any counter accepted after this many cycles


class DropReason(enum.StrEnum):
    """Why a received frame was dropped (keys of ``LinkHealth.dropped``)."""

    UNKNOWN_ID = "unknown_id"  # not a frame this end receives (or extended / remote)
    WRONG_DLC = "wrong_dlc"
    BAD_CRC = "bad_crc"
    REPEATED_COUNTER = "repeated_counter"
    STALE_COUNTER = "stale_counter"  # counter went backwards
    OUT_OF_RANGE = "out_of_range"  # a raw value outside the DBC [min|max]
    INCOMPLETE_SAMPLE = "incomplete_sample"  # feedback sample superseded before complete
    IMPLAUSIBLE_SAMPLE = "implausible_sample"  # positions jumped faster than the drives move


class ProtocolError(Exception):
    """A received frame failed validation; ``reason`` says which check."""

    def __init__(self, reason: DropReason, detail: str) -> None:
        super().__init__(f"{reason.value}: {detail}")
        self.reason = reason


#: The CRC itself is crccheck's definition: ``Crc8Autosar`` is AUTOSAR's CRC8H2F (width 8,
#: poly 0x2F, init 0xFF, xor-out 0xFF, not reflected; check value 0xDF).
CRC8H2F = Crc8Autosar


def crc8_h2f(data: bytes | bytearray | memoryview, crc: int = CRC8H2F._initvalue) -> int:
    """AUTOSAR CRC8H2F of ``data``, identical to ``crccheck.crc.Crc8Autosar.calc``.

    A lookup table built by crccheck's own algorithm: crccheck computes bit by bit, which
    measured 16-22 us per 8-byte frame against 0.9 us here, at several thousand frames a second
    in both the console and the station.
    """
    table = _CRC8_TABLE
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ _XOR_OUT


def _crc8_table() -> tuple[int, ...]:
    """Register after one byte from zero, for each byte value, by crccheck's algorithm."""

    if CRC8H2F._reflect_input or CRC8H2F._reflect_output:  # pragma: no cover - the table's premise
        raise RuntimeError("CRC8H2F is not reflected; crccheck's definition changed")
    poly = int(CRC8H2F._poly)
    return tuple(int(Crc(8, poly).process(bytes((i,))).final()) for i in range(256))


_CRC8_TABLE = _crc8_table()
_INIT = int(CRC8H2F._initvalue)
_XOR_OUT = int(CRC8H2F._xor_output)


def e2e_crc(payload: bytes | bytearray, data_id: int) -> int:
    """Profile 2 CRC of a frame: bytes 1.. then the data ID (byte 0 is the CRC itself).

    The same as ``crc8_h2f(payload[1:] + bytes((data_id,)))``, without building that buffer.
    """
    table = _CRC8_TABLE
    crc = _INIT
    for byte in payload[1:]:
        crc = table[crc ^ byte]
    return table[crc ^ (data_id & 0xFF)] ^ _XOR_OUT


class AliveCounters:
    """Sender side: the next alive counter per message (mod 16)."""

    def __init__(self) -> None:
        self._next: dict[int, int] = {}

    def next(self, frame_id: int) -> int:
        c = self._next.get(frame_id, 0)
        self._next[frame_id] = (c + 1) % COUNTER_MODULO
        return c


class _HasResync(_Typing):
    @property
    def resync_s(self) -> float: ...  # read-only: MessageSpec is frozen


class CounterSupervisor:
    """Receiver side: rejects repeated and backwards alive counters per message.

    A forward jump of 1..``MAX_DELTA_COUNTER`` is accepted (frames lost in between). After a
    gap longer than the message's resync time any counter is accepted, because a 4-bit
    counter carries no information across a gap that long (or the sender restarted).
    """

    def __init__(self, specs: Mapping[int, _HasResync]) -> None:
        self._resync = {fid: spec.resync_s for fid, spec in specs.items()}
        self._last: dict[int, tuple[int, float]] = {}

    def check(self, frame_id: int, counter: int, now: float) -> None:
        last = self._last.get(frame_id)
        self._last[frame_id] = (counter, now)
        if last is None or now - last[1] > self._resync[frame_id]:
            return
        delta = (counter - last[0]) % COUNTER_MODULO
        if delta == 0 or delta > MAX_DELTA_COUNTER:
            self._last[frame_id] = last  # a rejected frame does not move the reference
            if delta == 0:
                raise ProtocolError(
                    DropReason.REPEATED_COUNTER, f"0x{frame_id:x} counter {counter}"
                )
            raise ProtocolError(
                DropReason.STALE_COUNTER, f"0x{frame_id:x} counter {counter} after {last[0]}"
            )
