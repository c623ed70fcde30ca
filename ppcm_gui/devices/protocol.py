"""Drive-station CAN protocol: the DBC codec with AUTOSAR E2E profile 2 protection.

``resources/ppcm.dbc`` is the single source of truth (the firmware side is generated from it
with ``cantools generate_c_source``); this module adds what a DBC cannot say: the CRC and alive
counter rules (``e2e.py``), the range check on receive and the worst-case bus-load arithmetic
(``bus_load.py``). Both ends use it, the console driver (``can_station.py``) and the
simulator's station node (``sim/``), so they cannot drift apart. See ``docs/protocol.md``.

Frames are packed by a codec compiled from cantools' signal definitions (``codec.py``), which
``tests/test_codec.py`` holds equal to cantools' own encoder and decoder.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import cantools

from ppcm_gui.core.resources import resource_path
from ppcm_gui.devices.bus_load import BusLoadMeter, frame_bits_worst_case
from ppcm_gui.devices.codec import compile_message
from ppcm_gui.devices.e2e import (
    COUNTER_MODULO,
    CRC8H2F,
    CYCLE_RESYNC_PERIODS,
    EVENT_RESYNC_S,
    MAX_DELTA_COUNTER,
    AliveCounters,
    CounterSupervisor,
    DropReason,
    ProtocolError,
    crc8_h2f,
    e2e_crc,
)
from ppcm_gui.devices.frame_ids import (
    CONSOLE_TO_STATION,
    FEEDBACK_IDS,
    GRIPPER_CMD_SIGNALS,
    GRIPPER_STATE_SIGNALS,
    POSITION_SIGNALS,
    STATION_TO_CONSOLE,
    TENSION_SIGNALS,
    VELOCITY_IDS,
    VELOCITY_SIGNALS,
    FrameId,
)
from ppcm_gui.devices.messages import (
    FeedbackSample,
    clear_auth_payload,
    decode_feedback,
    drive_command_values,
    encode_clear_faults,
    encode_feedback,
    encode_tendon_velocities,
    heartbeat_values,
)
from ppcm_gui.devices.reception_clock import ReceptionClock

__all__ = [  # the names moved out stay importable from here
    "CONSOLE_TO_STATION",
    "COUNTER_MODULO",
    "CRC8H2F",
    "CYCLE_RESYNC_PERIODS",
    "EVENT_RESYNC_S",
    "FEEDBACK_IDS",
    "GRIPPER_CMD_SIGNALS",
    "GRIPPER_STATE_SIGNALS",
    "MAX_DELTA_COUNTER",
    "POSITION_SIGNALS",
    "STATION_TO_CONSOLE",
    "TENSION_SIGNALS",
    "VELOCITY_IDS",
    "VELOCITY_SIGNALS",
    "AliveCounters",
    "BusLoadMeter",
    "CounterSupervisor",
    "DropReason",
    "FeedbackSample",
    "FrameId",
    "ProtocolError",
    "ReceptionClock",
    "clear_auth_payload",
    "crc8_h2f",
    "decode_feedback",
    "drive_command_values",
    "e2e_crc",
    "encode_clear_faults",
    "encode_feedback",
    "encode_tendon_velocities",
    "frame_bits_worst_case",
    "heartbeat_values",
]


_E2E_SIGNALS = ("Crc", "Counter")


@dataclass(frozen=True, slots=True)
class _SignalSpec:
    name: str
    scale: float
    offset: float
    raw_min: int
    raw_max: int


@dataclass(frozen=True, slots=True)
class MessageSpec:
    """What the codec needs of one DBC message, precomputed."""

    frame_id: int
    name: str
    dlc: int
    data_id: int
    cycle_s: float | None  # None for event messages
    max_rate_hz: float  # worst-case rate used in the bus-load budget
    resync_s: float  # after this gap any alive counter is accepted
    signals: tuple[_SignalSpec, ...]


class Decoded(NamedTuple):
    """A validated frame: physical values (units from the DBC)."""

    frame_id: int
    counter: int
    values: dict[str, float]


# One signal as the hot path needs it: name, start bit, mask, sign bit (0 if unsigned), scale,
# offset, raw min, raw max.
_Field = tuple[str, int, int, int, float, float, int, int]


class Protocol:
    """DBC-backed encoder/decoder for both directions; immutable, safe to share.

    :meth:`encode` / :meth:`decode` use the compiled codec; :meth:`encode_reference` /
    :meth:`decode_reference` are the same checks on cantools' own codec (the reference the
    tests and the benchmarks compare against).
    """

    def __init__(self, dbc_path: Path | str | None = None) -> None:
        path = Path(dbc_path) if dbc_path is not None else resource_path("ppcm.dbc")
        database = cantools.database.load_file(str(path))
        if not isinstance(database, cantools.database.can.Database):
            raise ValueError(f"{path}: not a CAN database (DBC)")
        self.database = database
        self._messages = {m.frame_id: m for m in self.database.messages}
        self.specs: dict[int, MessageSpec] = {
            m.frame_id: self._spec(m) for m in self.database.messages
        }
        missing = {int(f) for f in FrameId} - set(self.specs)
        if missing:
            raise ValueError(f"{path}: messages {sorted(missing)} missing from the DBC")
        self._fields: dict[int, tuple[_Field, ...]] = {}
        self._payload: dict[int, tuple[_Field, ...]] = {}  # without Crc and Counter
        self._counter_field: dict[int, tuple[int, int]] = {}  # start bit, mask
        for fid, message in self._messages.items():
            compiled = compile_message(message)
            names = {sig.name: sig for sig in message.signals}
            crc, ctr = names.get("Crc"), names.get("Counter")
            if compiled is None or crc is None or crc.start != 0 or crc.length != 8 or not ctr:
                continue  # left to cantools (and then to encode_reference / decode_reference)
            sigs = {sig.name: sig for sig in self.specs[fid].signals}
            fields = tuple(
                (
                    n,
                    start,
                    mask,
                    sign,
                    sigs[n].scale,
                    sigs[n].offset,
                    sigs[n].raw_min,
                    sigs[n].raw_max,
                )
                for n, start, mask, sign in compiled.fields
            )
            self._fields[fid] = fields
            self._payload[fid] = tuple(f for f in fields if f[0] not in _E2E_SIGNALS)
            self._counter_field[fid] = (ctr.start, (1 << ctr.length) - 1)

    @staticmethod
    def _spec(message: cantools.database.Message) -> MessageSpec:
        if message.dbc is None:
            raise ValueError(f"DBC message {message.name}: no attributes (E2EDataID, ...)")
        attrs = message.dbc.attributes
        cycle = message.cycle_time / 1000.0 if message.cycle_time else None
        resync = cycle * CYCLE_RESYNC_PERIODS if cycle else EVENT_RESYNC_S
        signals = []
        for s in message.signals:
            if s.minimum is None or s.maximum is None:
                raise ValueError(f"DBC signal {message.name}.{s.name}: no [minimum|maximum]")
            lo = math.ceil((s.minimum - s.offset) / s.scale - 1e-6)
            hi = math.floor((s.maximum - s.offset) / s.scale + 1e-6)
            signals.append(_SignalSpec(s.name, float(s.scale), float(s.offset), lo, hi))
        return MessageSpec(
            frame_id=message.frame_id,
            name=message.name,
            dlc=message.length,
            data_id=int(attrs["E2EDataID"].value),
            cycle_s=cycle,
            max_rate_hz=float(attrs["PpcmMaxRateHz"].value),
            resync_s=resync,
            signals=tuple(signals),
        )

    def encode(self, frame_id: int, counter: int, values: Mapping[str, float]) -> bytes:
        """Encode physical ``values`` (all payload signals), set counter and CRC.

        Raises ``ValueError`` naming the signal if a value is outside its DBC range, so a
        sender can never put an invalid frame on the bus.
        """
        payload = self._payload.get(frame_id)
        if payload is None:
            return self.encode_reference(frame_id, counter, values)
        start, mask = self._counter_field[frame_id]
        word = ((counter % COUNTER_MODULO) & mask) << start
        for name, start, mask, _, scale, offset, lo, hi in payload:
            try:
                value = float(values[name])
            except KeyError:
                raise ValueError(f"{self.specs[frame_id].name}: signal {name} missing") from None
            r = round((value - offset) / scale) if math.isfinite(value) else None
            if r is None or not lo <= r <= hi:
                raise self._range_error(frame_id, name, value)
            word |= (r & mask) << start
        spec = self.specs[frame_id]
        data = word.to_bytes(spec.dlc, "little")
        return bytes((e2e_crc(data, spec.data_id),)) + data[1:]

    def encode_reference(self, frame_id: int, counter: int, values: Mapping[str, float]) -> bytes:
        """:meth:`encode` through cantools' encoder (the reference for tests and benchmarks)."""
        spec = self.specs[frame_id]
        raw: dict[str, int] = {"Crc": 0, "Counter": counter % COUNTER_MODULO}
        for s in spec.signals:
            if s.name in _E2E_SIGNALS:
                continue
            try:
                value = float(values[s.name])
            except KeyError:
                raise ValueError(f"{spec.name}: signal {s.name} missing") from None
            r = round((value - s.offset) / s.scale) if math.isfinite(value) else None
            if r is None or not s.raw_min <= r <= s.raw_max:
                raise self._range_error(frame_id, s.name, value)
            raw[s.name] = r
        data = bytearray(
            self._messages[frame_id].encode(raw, scaling=False, padding=False, strict=False)
        )
        data[0] = e2e_crc(data, spec.data_id)
        return bytes(data)

    def _range_error(self, frame_id: int, name: str, value: float) -> ValueError:
        spec = self.specs[frame_id]
        s = next(sig for sig in spec.signals if sig.name == name)
        lo, hi = s.raw_min * s.scale + s.offset, s.raw_max * s.scale + s.offset
        return ValueError(f"{spec.name}.{name} = {value!r}: out of range, allowed [{lo:g}, {hi:g}]")

    def _check_frame(
        self,
        frame_id: int,
        data: bytes | bytearray,
        accept: frozenset[int] | None,
        is_extended: bool,
        is_remote: bool,
    ) -> MessageSpec:
        """ID, DLC and CRC checks, in that order."""
        spec = self.specs.get(frame_id)
        if (
            is_extended
            or is_remote
            or spec is None
            or (accept is not None and frame_id not in accept)
        ):
            kind = "extended " if is_extended else "remote " if is_remote else ""
            raise ProtocolError(DropReason.UNKNOWN_ID, f"{kind}id 0x{frame_id:x}")
        if len(data) != spec.dlc:
            raise ProtocolError(
                DropReason.WRONG_DLC, f"{spec.name}: dlc {len(data)}, expected {spec.dlc}"
            )
        crc = e2e_crc(data, spec.data_id)
        if data[0] != crc:
            raise ProtocolError(
                DropReason.BAD_CRC, f"{spec.name}: crc 0x{data[0]:02x}, expected 0x{crc:02x}"
            )
        return spec

    def decode(
        self,
        frame_id: int,
        data: bytes | bytearray,
        *,
        accept: frozenset[int] | None = None,
        is_extended: bool = False,
        is_remote: bool = False,
    ) -> Decoded:
        """Validate and decode a received frame; raises :class:`ProtocolError` with a reason.

        ``accept`` restricts the IDs this end receives (the other direction is "unknown").
        Checks in order: ID, DLC, CRC, raw range. The alive counter is checked separately by
        :class:`CounterSupervisor` because it needs per-sender state.
        """
        spec = self._check_frame(frame_id, data, accept, is_extended, is_remote)
        fields = self._fields.get(frame_id)
        if fields is None:
            return self._decode_cantools(spec, data)
        word = int.from_bytes(data, "little")
        values: dict[str, float] = {}
        for name, start, mask, sign, scale, offset, lo, hi in fields:
            r = (word >> start) & mask
            if r & sign:
                r -= mask + 1
            if not lo <= r <= hi:
                raise ProtocolError(
                    DropReason.OUT_OF_RANGE, f"{spec.name}.{name} raw {r}, allowed [{lo}, {hi}]"
                )
            values[name] = r * scale + offset
        start, mask = self._counter_field[frame_id]
        return Decoded(frame_id, (word >> start) & mask, values)

    def decode_received(
        self, msg: Any, supervisor: CounterSupervisor, now: float, *, accept: frozenset[int]
    ) -> Decoded:
        """A received ``can.Message``: validated and decoded (:meth:`decode`), then its alive
        counter checked against ``supervisor`` at its reception stamp ``now``. Raises
        :class:`ProtocolError` with the reason; both ends of the bus receive through this."""
        decoded = self.decode(
            msg.arbitration_id,
            msg.data,
            accept=accept,
            is_extended=msg.is_extended_id,
            is_remote=msg.is_remote_frame,
        )
        supervisor.check(decoded.frame_id, decoded.counter, now)
        return decoded

    def decode_reference(
        self,
        frame_id: int,
        data: bytes | bytearray,
        *,
        accept: frozenset[int] | None = None,
        is_extended: bool = False,
        is_remote: bool = False,
    ) -> Decoded:
        """:meth:`decode` through cantools' decoder (the reference for tests and benchmarks)."""
        spec = self._check_frame(frame_id, data, accept, is_extended, is_remote)
        return self._decode_cantools(spec, data)

    def _decode_cantools(self, spec: MessageSpec, data: bytes | bytearray) -> Decoded:
        decoded = self._messages[spec.frame_id].decode(
            bytes(data), decode_choices=False, scaling=False, allow_truncated=False
        )
        # Unscaled, without choices and without containers, cantools gives plain numbers.
        if not isinstance(decoded, dict):
            raise TypeError(f"{spec.name}: cantools decoded a container message")
        raw: dict[str, int | float] = {}
        for name, value in decoded.items():
            if not isinstance(value, int | float):
                raise TypeError(f"{spec.name}.{name}: cantools decoded {value!r}, not a number")
            raw[name] = value
        values: dict[str, float] = {}
        for s in spec.signals:
            r = raw[s.name]
            if not s.raw_min <= r <= s.raw_max:
                raise ProtocolError(
                    DropReason.OUT_OF_RANGE,
                    f"{spec.name}.{s.name} raw {r}, allowed [{s.raw_min}, {s.raw_max}]",
                )
            values[s.name] = r * s.scale + s.offset
        return Decoded(spec.frame_id, int(raw["Counter"]), values)

    def bus_load_budget(self, bitrate: int) -> list[tuple[str, int, int, float, int, float]]:
        """Worst-case budget rows: (name, id, dlc, max rate Hz, bits/frame, load %)."""
        rows = []
        for fid in sorted(self.specs):
            s = self.specs[fid]
            bits = frame_bits_worst_case(s.dlc)
            rows.append(
                (s.name, fid, s.dlc, s.max_rate_hz, bits, 100.0 * bits * s.max_rate_hz / bitrate)
            )
        return rows


@functools.cache
def default_protocol() -> Protocol:
    """The protocol of the packaged DBC, loaded once per process."""
    return Protocol()
