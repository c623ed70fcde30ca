"""A turning tool on a serial line (pyserial): a small line-based ASCII command set.

Every command is one line (``\\n``-terminated, ASCII) and gets exactly one reply line;
``ERR <code> <text>`` is a refusal. Speeds are rpm at the blades, angles degrees of spool.

=============  ==================================  ===========================================
command        reply                               meaning
=============  ==================================  ===========================================
``ID?``        ``ID <text>``                       identify (model, firmware)
``SPD <rpm>``  ``OK``                              set the speed, e.g. ``SPD 0.350``
``RUN F|R``    ``OK``                              turn continuously forward / reverse
``MOV <deg>``  ``OK``                              turn by a signed angle, then stop
``STOP``       ``OK``                              stop now (also ends a ``MOV``)
``POS?``       ``POS <deg>`` or ``POS NA``         spool angle from the encoder, NA = none
``STA?``       ``STA <RUN|MOV|STOP> <F|R> <rpm>``  state, speed; the position is ``POS?``
=============  ==================================  ===========================================

The driver serialises commands with a lock so a safe stop from another thread waits at most
one reply; a missing or malformed reply raises :class:`TurningToolError`.
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections.abc import Callable
from typing import Protocol, cast

from ppcm_gui.devices.turning_tool import (
    Direction,
    ToolState,
    TurningToolError,
    check_rpm,
    index_degrees,
)


class SerialLine(Protocol):
    """What the tool needs of a pyserial port (and what a test's fake provides)."""

    def write(self, data: bytes, /) -> int | None: ...

    def readline(self) -> bytes: ...

    def close(self) -> None: ...


def _open_serial(port: str, baudrate: int, timeout: float) -> SerialLine:
    import serial  # pyserial; imported here so the console starts without a serial tool

    try:
        return cast(SerialLine, serial.serial_for_url(port, baudrate=baudrate, timeout=timeout))
    except (serial.SerialException, ValueError) as exc:
        raise TurningToolError(f"turning tool {port!r}: cannot open: {exc}") from exc


class SerialTurningTool:
    """:class:`~ppcm_gui.devices.turning_tool.TurningTool` over pyserial (``port`` is a device
    such as ``/dev/ttyUSB0`` / ``COM3`` or any pyserial URL)."""

    def __init__(
        self,
        port: str,
        *,
        baudrate: int = 115200,
        timeout: float = 0.5,
        opener: Callable[[str, int, float], SerialLine] = _open_serial,
    ) -> None:
        self.port = port
        self.description = f"turning tool on {port}"
        self._baud, self._timeout, self._opener = baudrate, timeout, opener
        self._ser: SerialLine | None = None
        self._lock = threading.Lock()
        self._rpm = 0.35
        self._dir = Direction.FORWARD
        self._error = ""
        self.identity = ""

    # ----- link
    def connect(self) -> None:
        with self._lock:
            if self._ser is None:
                self._ser = self._opener(self.port, self._baud, self._timeout)
                # optional: pyserial has it, a minimal fake need not
                reset = getattr(self._ser, "reset_input_buffer", None)
                if reset is not None:
                    reset()
        reply = self._ask("ID?")
        if not reply.startswith("ID "):
            self.close()
            raise TurningToolError(f"{self.description}: not a turning tool (ID? -> {reply!r})")
        self.identity = reply[3:].strip()
        self.description = f"{self.identity} on {self.port}"

    def close(self) -> None:
        if self._ser is None:
            return
        with contextlib.suppress(TurningToolError):
            self.stop()
        with self._lock:
            ser, self._ser = self._ser, None
            if ser is not None:
                ser.close()

    def _ask(self, command: str) -> str:
        """Send one command line, return its reply line; ``ERR`` raises."""
        with self._lock:
            if self._ser is None:
                raise TurningToolError(f"{self.description}: not connected")
            try:
                self._ser.write((command + "\n").encode("ascii"))
                raw = self._ser.readline()
            except Exception as exc:  # pyserial raises SerialException and OSError alike
                self._error = f"link: {exc}"
                raise TurningToolError(f"{self.description}: {command!r}: {exc}") from exc
        if not raw or not raw.endswith(b"\n"):
            self._error = "no reply"
            raise TurningToolError(f"{self.description}: {command!r}: no reply (timeout)")
        try:
            reply = raw.decode("ascii").strip()
        except UnicodeDecodeError as exc:
            raise TurningToolError(f"{self.description}: {command!r}: garbled {raw!r}") from exc
        if reply.startswith("ERR"):
            self._error = reply
            raise TurningToolError(f"{self.description}: {command!r} refused: {reply}")
        self._error = ""
        return reply

    def _ok(self, command: str) -> None:
        reply = self._ask(command)
        if reply != "OK":
            raise TurningToolError(f"{self.description}: {command!r}: expected OK, got {reply!r}")

    # ----- TurningTool
    def start(self) -> None:
        self._ok("RUN " + ("F" if self._dir is Direction.FORWARD else "R"))

    def stop(self) -> None:
        self._ok("STOP")

    def set_speed(self, rpm: float) -> None:
        rpm = check_rpm(rpm)
        self._ok(f"SPD {rpm:.3f}")
        self._rpm = rpm

    def set_direction(self, direction: Direction) -> None:
        self._dir = Direction(direction)  # applies at the next RUN

    def turn_by(self, degrees: float) -> None:
        if not math.isfinite(degrees) or abs(degrees) > 3600.0:
            raise TurningToolError(f"turn by {degrees!r} deg: allowed finite, |deg| <= 3600")
        self._ok(f"MOV {degrees:.4f}")

    def index(self, blades: int, blade_count: int) -> None:
        self.turn_by(index_degrees(blades, blade_count))

    def state(self) -> ToolState:
        if self._ser is None:
            return ToolState(False, False, self._rpm, self._dir, None, error=self._error)
        try:
            sta = self._ask("STA?").split()
            pos = self._ask("POS?").split()
        except TurningToolError as exc:
            return ToolState(True, False, self._rpm, self._dir, None, error=str(exc))
        if len(sta) != 4 or sta[0] != "STA" or sta[1] not in ("RUN", "MOV", "STOP"):
            return ToolState(True, False, self._rpm, self._dir, None, error=f"bad STA {sta}")
        if len(pos) != 2 or pos[0] != "POS":
            return ToolState(True, False, self._rpm, self._dir, None, error=f"bad POS {pos}")
        try:
            rpm = float(sta[3])
            position = None if pos[1] == "NA" else float(pos[1])
        except ValueError:
            return ToolState(True, False, self._rpm, self._dir, None, error="bad number")
        direction = Direction.FORWARD if sta[2] == "F" else Direction.REVERSE
        return ToolState(True, sta[1] != "STOP", rpm, direction, position, indexing=sta[1] == "MOV")
