"""Operational events into the log: safe stops, station faults, refusals, (dis)connects.

Fed with snapshots (headless) or the bridge's edges (GUI); writes one line per change, so the
log file reads as the incident record. A refusal repeated many times a second (a held key
against a limit) is written once, then counted, so the log stays readable and bounded.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ppcm_gui.core.snapshot import SafeStop, Snapshot
    from ppcm_gui.core.station import StationFault

log = logging.getLogger("ppcm_gui.events")

REPEAT_WINDOW_S = 5.0


class EventLog:
    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._safe_stop: SafeStop | None = None
        self._faults: StationFault | None = None
        self._last_message = ""
        self._last_t = -1e9
        self._repeats = 0

    def connected(self, description: str, source: str = "") -> None:
        log.info("connected: %s%s", description, f" ({source})" if source else "")

    def disconnected(self, reason: str) -> None:
        log.info("disconnected: %s", reason)

    def connect_failed(self, reason: str) -> None:
        log.error("connect failed: %s", reason)

    def safe_stop(self, safe_stop: SafeStop | None) -> None:
        if safe_stop == self._safe_stop:
            return
        self._safe_stop = safe_stop
        if safe_stop is None:
            log.info("safe stop cleared (acknowledged)")
        else:
            log.warning("SAFE STOP: %s: %s", safe_stop.cause.value, safe_stop.detail)

    def station_faults(self, faults: StationFault) -> None:
        if faults == self._faults:
            return
        first, self._faults = self._faults is None, faults
        if faults:
            log.warning("station faults: %s", getattr(faults, "name", None) or int(faults))
        elif not first:
            log.info("station faults cleared")

    def messages(self, messages: Iterable[str]) -> None:
        for text in messages:
            now = self._clock()
            if text == self._last_message and now - self._last_t < REPEAT_WINDOW_S:
                self._repeats += 1
                continue
            self._flush_repeats()
            self._last_message, self._last_t = text, now
            log.warning("refused/warning: %s", text)

    def worker_died(self, reason: str = "") -> None:
        log.error("control loop stopped%s", f": {reason}" if reason else "")

    def snapshot(self, snap: Snapshot) -> None:
        """Everything one snapshot says (headless loop)."""
        self.safe_stop(snap.safe_stop)
        self.station_faults(snap.station_faults)
        self.messages(snap.messages)

    def _flush_repeats(self) -> None:
        if self._repeats:
            log.warning(
                "refused/warning: %s (repeated %d times)", self._last_message, self._repeats
            )
            self._repeats = 0

    def close(self) -> None:
        self._flush_repeats()
