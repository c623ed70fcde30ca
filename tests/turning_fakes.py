"""A fake serial port with a turning tool's firmware behind it (the command set of
``ppcm_gui/devices/serial_turning_tool.py``), on a clock the test advances."""

from __future__ import annotations


class FakeToolPort:
    """Implements ``write``/``readline``/``close``/``reset_input_buffer`` like pyserial."""

    def __init__(self, *, encoder: bool = True) -> None:
        self.encoder = encoder
        self.t = 0.0
        self.rpm = 0.35
        self.mode = "STOP"  # RUN, MOV, STOP
        self.forward = True
        self.pos = 0.0
        self._t_last = 0.0
        self._target = 0.0
        self._out: list[bytes] = []
        self.log: list[str] = []
        self.closed = False
        self.silent = False  # answer nothing (a cable pulled)
        self.garble = False

    def advance(self, dt: float) -> None:
        self.t += dt
        self._move()

    def _move(self) -> None:
        dt, self._t_last = self.t - self._t_last, self.t
        step = self.rpm * 6.0 * dt
        if self.mode == "RUN":
            self.pos += step if self.forward else -step
        elif self.mode == "MOV":
            left = self._target - self.pos
            if abs(left) <= step:
                self.pos, self.mode = self._target, "STOP"
            else:
                self.pos += step if left > 0 else -step

    def reset_input_buffer(self) -> None:
        self._out.clear()

    def write(self, data: bytes) -> int:
        if self.closed:
            raise OSError("port closed")
        for line in data.decode("ascii").splitlines():
            self.log.append(line)
            reply = self._handle(line.strip())
            if not self.silent:
                self._out.append(b"\xff\xfe\n" if self.garble else (reply + "\n").encode())
        return len(data)

    def readline(self) -> bytes:
        return self._out.pop(0) if self._out else b""  # b"" = the read timed out

    def close(self) -> None:
        self.closed = True

    def _handle(self, line: str) -> str:
        self._move()
        cmd, _, arg = line.partition(" ")
        if cmd == "ID?":
            return "ID FAKE-TT1 fw1.0"
        if cmd == "SPD":
            try:
                v = float(arg)
            except ValueError:
                return "ERR 2 bad number"
            if not 0.01 <= v <= 5.0:
                return "ERR 3 speed out of range"
            self.rpm = v
            return "OK"
        if cmd == "RUN" and arg in ("F", "R"):
            self.mode, self.forward = "RUN", arg == "F"
            return "OK"
        if cmd == "MOV":
            try:
                self._target = self.pos + float(arg)
            except ValueError:
                return "ERR 2 bad number"
            self.mode = "MOV"
            return "OK"
        if cmd == "STOP":
            self.mode = "STOP"
            return "OK"
        if cmd == "POS?":
            return f"POS {self.pos:.4f}" if self.encoder else "POS NA"
        if cmd == "STA?":
            return f"STA {self.mode} {'F' if self.forward else 'R'} {self.rpm:.3f}"
        return "ERR 1 unknown command"
