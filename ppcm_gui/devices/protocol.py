"""Drive-station CAN protocol: the DBC codec with AUTOSAR E2E profile 2 protection.

``resources/ppcm.dbc`` is the single source of truth (the firmware side is generated from it
with ``cantools generate_c_source``); this module adds what a DBC cannot say: the CRC and alive
counter rules, the range check on receive and the worst-case bus-load arithmetic. Both ends use
it, the console driver (``can_station.py``) and the simulator's station node (``sim/``), so
they cannot drift apart. See ``docs/protocol.md``.

Every frame starts with the E2E profile 2 header: byte 0 is CRC-8 (polynomial 0x2F, init and
xor-out 0xFF) over bytes 1..DLC-1 followed by the message's ``E2EDataID`` attribute; the low
nibble of byte 1 is a 4-bit alive counter.
"""

from __future__ import annotations

import enum
import functools
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import can
import cantools
import numpy as np
from crccheck.crc import Crc8Autosar, Crc8Base

from ppcm_gui.core.resources import resource_path
from ppcm_gui.core.station import N_TENDONS, GripperState, StationFault, StationState
from ppcm_gui.devices import secoc

COUNTER_MODULO = 16
MAX_DELTA_COUNTER = 7  # forward jumps up to this many are "some frames lost", accepted
EVENT_RESYNC_S = 0.01  # event messages: any counter accepted after this gap
CYCLE_RESYNC_PERIODS = 7  # cyclic messages: any counter accepted after this many cycles


class FrameId(enum.IntEnum):
    """11-bit identifiers; lower is higher priority on the bus."""

    EMERGENCY_STOP = 0x010
    STATION_HEARTBEAT = 0x020
    CONSOLE_HEARTBEAT = 0x030
    TENDON_VELOCITY_123 = 0x100
    TENDON_VELOCITY_456 = 0x101
    TENDON_VELOCITY_789 = 0x102
    DRIVE_COMMAND = 0x110
    CLEAR_FAULTS = 0x130
    FEEDBACK_POSITION_123 = 0x200
    FEEDBACK_POSITION_456 = 0x201
    FEEDBACK_P7_T123 = 0x202
    FEEDBACK_P8_T456 = 0x203
    FEEDBACK_P9_T789 = 0x204
    FEEDBACK_DRIVE = 0x205


CONSOLE_TO_STATION = frozenset(
    {
        FrameId.EMERGENCY_STOP,
        FrameId.CONSOLE_HEARTBEAT,
        FrameId.TENDON_VELOCITY_123,
        FrameId.TENDON_VELOCITY_456,
        FrameId.TENDON_VELOCITY_789,
        FrameId.DRIVE_COMMAND,
        FrameId.CLEAR_FAULTS,
    }
)
VELOCITY_IDS = (
    FrameId.TENDON_VELOCITY_123,
    FrameId.TENDON_VELOCITY_456,
    FrameId.TENDON_VELOCITY_789,
)
FEEDBACK_IDS = (
    FrameId.FEEDBACK_POSITION_123,
    FrameId.FEEDBACK_POSITION_456,
    FrameId.FEEDBACK_P7_T123,
    FrameId.FEEDBACK_P8_T456,
    FrameId.FEEDBACK_P9_T789,
    FrameId.FEEDBACK_DRIVE,
)
STATION_TO_CONSOLE = frozenset({FrameId.STATION_HEARTBEAT, *FEEDBACK_IDS})

VELOCITY_SIGNALS = tuple(f"Velocity{i}" for i in range(1, N_TENDONS + 1))
POSITION_SIGNALS = tuple(f"Position{i}" for i in range(1, N_TENDONS + 1))
TENSION_SIGNALS = tuple(f"Tension{i}" for i in range(1, N_TENDONS + 1))
GRIPPER_CMD_SIGNALS = ("GripperACmd", "GripperBCmd", "GripperCCmd", "GripperDCmd")
GRIPPER_STATE_SIGNALS = ("GripperAState", "GripperBState", "GripperCState", "GripperDState")
_E2E_SIGNALS = ("Crc", "Counter")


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
    return crc ^ CRC8H2F._xor_output


def _crc8_table() -> tuple[int, ...]:
    """Register after one byte from zero, for each byte value, by crccheck's algorithm."""

    class _Register(Crc8Base):
        _poly = CRC8H2F._poly
        _initvalue = 0
        _xor_output = 0
        _reflect_input = False
        _reflect_output = False

    if CRC8H2F._reflect_input or CRC8H2F._reflect_output:  # pragma: no cover - the table's premise
        raise RuntimeError("CRC8H2F is not reflected; crccheck's definition changed")
    return tuple(_Register.calc(bytes((i,))) for i in range(256))


_CRC8_TABLE = _crc8_table()


def e2e_crc(payload: bytes | bytearray, data_id: int) -> int:
    """Profile 2 CRC of a frame: bytes 1.. then the data ID (byte 0 is the CRC itself)."""
    return crc8_h2f(bytes(payload[1:]) + bytes((data_id & 0xFF,)))


def frame_bits_worst_case(dlc: int) -> int:
    """Bits on the wire of a classical 11-bit data frame with worst-case stuffing.

    44 + 8n frame bits, of which 34 + 8n (SOF to CRC) are stuffable, at worst one stuff bit
    after every 4 (the first stuff bit needs 5 equal bits), plus 3 bits of interframe space.
    """
    if not 0 <= dlc <= 8:
        raise ValueError(f"dlc = {dlc}: out of range, allowed 0..8 (classical CAN)")
    return 44 + 8 * dlc + (34 + 8 * dlc - 1) // 4 + 3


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


@dataclass(frozen=True, slots=True)
class Decoded:
    """A validated frame: physical values (units from the DBC)."""

    frame_id: int
    counter: int
    values: dict[str, float]


class Protocol:
    """DBC-backed encoder/decoder for both directions; immutable, safe to share."""

    def __init__(self, dbc_path: Path | str | None = None) -> None:
        path = Path(dbc_path) if dbc_path is not None else resource_path("ppcm.dbc")
        self.database = cantools.database.load_file(str(path))
        self._messages = {m.frame_id: m for m in self.database.messages}
        self.specs: dict[int, MessageSpec] = {
            m.frame_id: self._spec(m) for m in self.database.messages
        }
        missing = {int(f) for f in FrameId} - set(self.specs)
        if missing:
            raise ValueError(f"{path}: messages {sorted(missing)} missing from the DBC")

    @staticmethod
    def _spec(message: cantools.database.Message) -> MessageSpec:
        attrs = message.dbc.attributes
        cycle = message.cycle_time / 1000.0 if message.cycle_time else None
        resync = cycle * CYCLE_RESYNC_PERIODS if cycle else EVENT_RESYNC_S
        signals = []
        for s in message.signals:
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
                lo, hi = s.raw_min * s.scale + s.offset, s.raw_max * s.scale + s.offset
                raise ValueError(
                    f"{spec.name}.{s.name} = {value!r}: out of range, allowed [{lo:g}, {hi:g}]"
                )
            raw[s.name] = r
        data = bytearray(
            self._messages[frame_id].encode(raw, scaling=False, padding=False, strict=False)
        )
        data[0] = e2e_crc(data, spec.data_id)
        return bytes(data)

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
        raw = self._messages[frame_id].decode(
            bytes(data), decode_choices=False, scaling=False, allow_truncated=False
        )
        values: dict[str, float] = {}
        for s in spec.signals:
            r = raw[s.name]
            if not s.raw_min <= r <= s.raw_max:
                raise ProtocolError(
                    DropReason.OUT_OF_RANGE,
                    f"{spec.name}.{s.name} raw {r}, allowed [{s.raw_min}, {s.raw_max}]",
                )
            values[s.name] = r * s.scale + s.offset
        return Decoded(frame_id, int(raw["Counter"]), values)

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


class AliveCounters:
    """Sender side: the next alive counter per message (mod 16)."""

    def __init__(self) -> None:
        self._next: dict[int, int] = {}

    def next(self, frame_id: int) -> int:
        c = self._next.get(frame_id, 0)
        self._next[frame_id] = (c + 1) % COUNTER_MODULO
        return c


class CounterSupervisor:
    """Receiver side: rejects repeated and backwards alive counters per message.

    A forward jump of 1..``MAX_DELTA_COUNTER`` is accepted (frames lost in between). After a
    gap longer than the message's resync time any counter is accepted, because a 4-bit
    counter carries no information across a gap that long (or the sender restarted).
    """

    def __init__(self, specs: Mapping[int, MessageSpec]) -> None:
        self._specs = specs
        self._last: dict[int, tuple[int, float]] = {}

    def check(self, frame_id: int, counter: int, now: float) -> None:
        last = self._last.get(frame_id)
        if last is not None and now - last[1] <= self._specs[frame_id].resync_s:
            delta = (counter - last[0]) % COUNTER_MODULO
            if delta == 0:
                raise ProtocolError(
                    DropReason.REPEATED_COUNTER, f"0x{frame_id:x} counter {counter}"
                )
            if delta > MAX_DELTA_COUNTER:
                raise ProtocolError(
                    DropReason.STALE_COUNTER, f"0x{frame_id:x} counter {counter} after {last[0]}"
                )
        self._last[frame_id] = (counter, now)


class BusLoadMeter:
    """Frames and worst-case bits seen over the last second; thread-safe."""

    def __init__(self, bitrate: int, window_s: float = 1.0) -> None:
        if bitrate <= 0:
            raise ValueError(f"bitrate = {bitrate}: out of range, allowed > 0")
        self.bitrate = bitrate
        self.window_s = window_s
        self._events: deque[tuple[float, int]] = deque()
        self._bits = 0
        self._lock = threading.Lock()
        self._bits_by_dlc = tuple(frame_bits_worst_case(n) for n in range(9))

    def add(self, dlc: int, now: float | None = None) -> None:
        now = time.perf_counter() if now is None else now
        bits = self._bits_by_dlc[min(max(dlc, 0), 8)]
        with self._lock:
            self._events.append((now, bits))
            self._bits += bits
            self._expire(now)

    def _expire(self, now: float) -> None:
        edge = now - self.window_s
        ev = self._events
        while ev and ev[0][0] < edge:
            self._bits -= ev.popleft()[1]

    def frames_per_second(self, now: float | None = None) -> float:
        with self._lock:
            self._expire(time.perf_counter() if now is None else now)
            return len(self._events) / self.window_s

    def load_percent(self, now: float | None = None) -> float:
        with self._lock:
            self._expire(time.perf_counter() if now is None else now)
            return 100.0 * self._bits / (self.bitrate * self.window_s)


# --- typed helpers shared by the console driver and the station node -----------------------


def encode_tendon_velocities(
    protocol: Protocol, counters: AliveCounters, velocity_mm_s: Iterable[float]
) -> list[tuple[int, bytes]]:
    """The three velocity frames of one control tick."""
    v = [float(x) for x in velocity_mm_s]
    frames = []
    for g, fid in enumerate(VELOCITY_IDS):
        values = {VELOCITY_SIGNALS[3 * g + k]: v[3 * g + k] for k in range(3)}
        frames.append((int(fid), protocol.encode(fid, counters.next(fid), values)))
    return frames


def drive_command_values(
    closed: tuple[bool, bool, bool, bool], ballscrew_velocity_mm_s: float
) -> dict[str, float]:
    values = {name: float(bool(c)) for name, c in zip(GRIPPER_CMD_SIGNALS, closed, strict=True)}
    values["BallscrewVelocity"] = ballscrew_velocity_mm_s
    return values


@dataclass(frozen=True, slots=True)
class FeedbackSample:
    """One station sample as it travels in the six feedback frames."""

    tendon_position_mm: np.ndarray
    tendon_tension_n: np.ndarray
    grippers: tuple[GripperState, GripperState, GripperState, GripperState]
    ballscrew_position_mm: float
    pressure_mpa: float


_FEEDBACK_LAYOUT: tuple[tuple[FrameId, tuple[str, ...]], ...] = (
    (FrameId.FEEDBACK_POSITION_123, POSITION_SIGNALS[0:3]),
    (FrameId.FEEDBACK_POSITION_456, POSITION_SIGNALS[3:6]),
    (FrameId.FEEDBACK_P7_T123, (POSITION_SIGNALS[6], *TENSION_SIGNALS[0:3])),
    (FrameId.FEEDBACK_P8_T456, (POSITION_SIGNALS[7], *TENSION_SIGNALS[3:6])),
    (FrameId.FEEDBACK_P9_T789, (POSITION_SIGNALS[8], *TENSION_SIGNALS[6:9])),
)


def encode_feedback(
    protocol: Protocol, sample_counter: int, fb: FeedbackSample
) -> list[tuple[int, bytes]]:
    """The six frames of one feedback sample, all with the same counter.

    Values are saturated to the encodable range first: a sensor reading beyond it is a station
    fault reported through fault bits, never a reason to send nothing.
    """
    values: dict[str, float] = {}
    for i in range(N_TENDONS):
        values[POSITION_SIGNALS[i]] = _clip(fb.tendon_position_mm[i], -655.36, 655.35)
        values[TENSION_SIGNALS[i]] = _clip(fb.tendon_tension_n[i], 0.0, 102.35)
    for name, g in zip(GRIPPER_STATE_SIGNALS, fb.grippers, strict=True):
        values[name] = int(g)
    values["BallscrewPosition"] = _clip(fb.ballscrew_position_mm, 0.0, 327.675)
    values["Pressure"] = _clip(fb.pressure_mpa, 0.0, 1.023)
    frames = [
        (int(fid), protocol.encode(fid, sample_counter, {n: values[n] for n in names}))
        for fid, names in _FEEDBACK_LAYOUT
    ]
    drive = {n: values[n] for n in (*GRIPPER_STATE_SIGNALS, "BallscrewPosition", "Pressure")}
    frames.append(
        (
            int(FrameId.FEEDBACK_DRIVE),
            protocol.encode(FrameId.FEEDBACK_DRIVE, sample_counter, drive),
        )
    )
    return frames


def decode_feedback(values: Mapping[str, float]) -> FeedbackSample:
    """Build a sample from the merged physical values of its six frames."""
    return FeedbackSample(
        tendon_position_mm=np.array([values[n] for n in POSITION_SIGNALS]),
        tendon_tension_n=np.array([values[n] for n in TENSION_SIGNALS]),
        grippers=tuple(GripperState(int(values[n])) for n in GRIPPER_STATE_SIGNALS),  # type: ignore[arg-type]
        ballscrew_position_mm=values["BallscrewPosition"],
        pressure_mpa=values["Pressure"],
    )


def heartbeat_values(
    state: StationState, faults: StationFault, freshness: int = 1
) -> dict[str, float]:
    """Heartbeat signals; ``freshness`` is the station's SecOC challenge (``secoc.py``)."""
    return {"State": int(state), "Faults": int(faults), "Freshness": int(freshness)}


def encode_clear_faults(proto: Protocol, counter: int, key: bytes, freshness: int) -> bytes:
    """An authenticated ClearFaults answering the station's ``freshness`` (docs/protocol.md)."""
    fid = FrameId.CLEAR_FAULTS
    low = int(freshness) % (1 << secoc.FRESHNESS_TX_BITS)
    unsigned = proto.encode(fid, counter, {"FreshnessLow": low, "Mac": 0})
    mac = secoc.clear_mac(key, fid, clear_auth_payload(unsigned), freshness)
    return proto.encode(fid, counter, {"FreshnessLow": low, "Mac": mac})


def clear_auth_payload(data: bytes | bytearray) -> bytes:
    """The bytes of a ClearFaults frame its MAC covers: counter byte and freshness (1..3)."""
    return bytes(data[1:4])


def _clip(x: float, lo: float, hi: float) -> float:
    x = float(x)
    return lo if math.isnan(x) else min(max(x, lo), hi)


class ReceptionClock:
    """Reception stamps on the host's ``perf_counter`` clock, from the frame's own timestamp.

    python-can interfaces stamp each frame when it arrives (the kernel for socketcan, ``send``
    for ``virtual``), in ``time.time()`` seconds. Judging staleness by that stamp rather than by
    when a Python thread got round to the frame keeps a starved receive thread from making old
    commands look fresh. With any other clock (a lock-step virtual clock) the stamp is "now".
    """

    RESYNC_S = 1.0  # the wall clock may be slewed (NTP): re-measure its offset this often
    IMPLAUSIBLE_S = 60.0  # older than this: not a reception stamp (a replayed log), use now

    def __init__(self, clock: Callable[[], float] = time.perf_counter) -> None:
        self._clock = clock
        self._native = clock is time.perf_counter
        self._offset = 0.0
        self._next_sync = -math.inf

    def __call__(self, msg: can.Message) -> float:
        now = self._clock()
        if not self._native or not msg.timestamp:
            return now
        if now >= self._next_sync:
            self._offset = time.time() - time.perf_counter()
            self._next_sync = now + self.RESYNC_S
        t = msg.timestamp - self._offset
        if t < now - self.IMPLAUSIBLE_S:
            return now
        return min(now, t)
