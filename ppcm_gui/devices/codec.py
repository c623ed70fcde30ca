"""Bit codec of one DBC message, compiled once from cantools' own signal definitions.

The DBC (loaded by cantools) stays the single source of truth; this module only precomputes,
per message, each signal's shift, mask and sign bit, so a frame is packed and unpacked with one
``int.from_bytes`` / ``int.to_bytes`` and a few shifts. cantools' general encoder walks
per-signal dictionaries and a bitstruct format on every call: at ~4,500 frames/s on both ends
of the link that was the largest single cost of a control tick (docs/performance.md).
``tests/test_codec.py`` checks, for random messages, that both give the same bytes and values.

Only little-endian (Intel) integer signals are compiled; a message with any other kind is
left to cantools (``compile_message`` returns None), so a DBC change can never be mis-coded.
"""

from __future__ import annotations

from collections.abc import Mapping

import cantools


class CompiledMessage:
    """Raw (unscaled) pack / unpack of one message; immutable after construction."""

    __slots__ = ("dlc", "fields", "frame_id", "name", "names")

    def __init__(self, message: cantools.database.Message) -> None:
        self.frame_id = int(message.frame_id)
        self.name = str(message.name)
        self.dlc = int(message.length)
        fields = []
        for s in message.signals:
            mask = (1 << s.length) - 1
            sign = 1 << (s.length - 1) if s.is_signed else 0
            fields.append((s.name, int(s.start), mask, sign))
        self.fields: tuple[tuple[str, int, int, int], ...] = tuple(fields)
        self.names = tuple(f[0] for f in fields)

    def pack(self, raw: Mapping[str, int]) -> bytes:
        """Bytes of the raw values (two's complement for signed signals, unused bits zero).

        Like cantools' non-strict encode: a value wider than its signal is masked to it.
        """
        word = 0
        for name, start, mask, _ in self.fields:
            word |= (int(raw[name]) & mask) << start
        return word.to_bytes(self.dlc, "little")

    def unpack(self, data: bytes | bytearray) -> dict[str, int]:
        """Raw values of ``data`` (exactly ``dlc`` bytes: the caller checks the length)."""
        word = int.from_bytes(data, "little")
        out = {}
        for name, start, mask, sign in self.fields:
            r = (word >> start) & mask
            if r & sign:
                r -= mask + 1
            out[name] = r
        return out


def compile_message(message: cantools.database.Message) -> CompiledMessage | None:
    """The compiled codec, or None when a signal is not a little-endian integer."""
    for s in message.signals:
        if s.byte_order != "little_endian" or s.is_float or s.is_multiplexer:
            return None
        if s.multiplexer_ids or s.start + s.length > 8 * message.length:
            return None
    return CompiledMessage(message)
