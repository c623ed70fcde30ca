"""The GUI tick's pacing: a fixed cadence that a late wake-up does not slow down.

A ``QTimer`` re-armed after each timeout loses whatever the event loop was late: on a busy
host every tick starts a few milliseconds after its slot and a 30 ms timer ran at 20-22 Hz
with the GUI thread 27 % busy. The window instead polls often (it must anyway, to show each
camera frame as it arrives) and asks :class:`TickPacer` whether the next tick is due. Slots
stay on a fixed grid, so lateness of less than one period is made up by the next tick; a stall
longer than a period restarts the grid from now instead of firing a burst of catch-up ticks.
"""

from __future__ import annotations


class TickPacer:
    """Says when a periodic job is due; slots on a fixed grid of ``period_s``."""

    def __init__(self, period_s: float) -> None:
        if not period_s > 0.0:
            raise ValueError(f"tick period {period_s!r} s: must be > 0")
        self.period_s = float(period_s)
        self._next: float | None = None  # the next slot, None before the first tick
        self.restarts = 0  # stalls longer than a period (the grid restarted from now)

    def due(self, now: float) -> bool:
        """True if a tick is due at ``now``; the caller then runs exactly one tick."""
        if self._next is None:
            self._next = now + self.period_s
            return True
        if now < self._next:
            return False
        self._next += self.period_s
        if self._next <= now:  # behind by more than a period: no burst, restart the grid
            self._next = now + self.period_s
            self.restarts += 1
        return True
