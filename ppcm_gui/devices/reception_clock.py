"""Reception stamps on the host's ``perf_counter`` clock, from a frame's own timestamp."""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import can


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
