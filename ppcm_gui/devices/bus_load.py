"""Bus load: worst-case bits of a classical CAN frame, and a meter over the last second."""

from __future__ import annotations

import threading
import time
from collections import deque


def frame_bits_worst_case(dlc: int) -> int:
    """Bits on the wire of a classical 11-bit data frame with worst-case stuffing.

    44 + 8n frame bits, of which 34 + 8n (SOF to CRC) are stuffable, at worst one stuff bit
    after every 4 (the first stuff bit needs 5 equal bits), plus 3 bits of interframe space.
    """
    if not 0 <= dlc <= 8:
        raise ValueError(f"dlc = {dlc}: out of range, allowed 0..8 (classical CAN)")
    return 44 + 8 * dlc + (34 + 8 * dlc - 1) // 4 + 3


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
            ev = self._events
            if ev[0][0] < now - self.window_s:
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
