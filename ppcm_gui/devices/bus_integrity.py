"""Bus integrity: signs that a second node sends as the station (docs/protocol.md, threats).

The station sends each alive counter once, at no more than its DBC rate, and its positions
move no faster than its drives. Repeated or backward counters beyond the odd duplicate a CAN
controller may deliver, more frames than the rate allows, or a sample that jumps (a replay
across the counter resync gap carries old positions) are each a violation, reported for
``INTEGRITY_HOLD_S`` so the console stops. Called on every received frame: the checks are
plain float arithmetic on precomputed limits (no numpy on 9 values, no per-frame lookups).
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Mapping, Sequence

from ppcm_gui.devices.e2e import COUNTER_MODULO, DropReason

log = logging.getLogger(__name__)

INTEGRITY_COUNTER_EVENTS = 3  # repeated/backward counters tolerated within the window
INTEGRITY_WINDOW_S = 1.0
# More frames of one station ID than its DBC maximum rate allows (x margin, + slack for the
# station's immediate state announcements) within this window is a second sender too.
INTEGRITY_RATE_WINDOW_S = 0.2
INTEGRITY_RATE_MARGIN = 1.25
INTEGRITY_RATE_SLACK = 3
# A sample whose positions moved faster than the drives can (x margin, + slack) since the
# previous one is forged or replayed: dropped as "implausible_sample", and a violation.
INTEGRITY_SPEED_MARGIN = 2.0
INTEGRITY_JUMP_SLACK_MM = 0.1
INTEGRITY_HOLD_S = 1.0  # a violation is reported (``current``) for this long


class BusIntegrity:
    """Counter, rate and plausibility checks of the station's frames; not thread-safe (the
    driver calls it under its own lock)."""

    def __init__(
        self,
        rates_hz: Mapping[int, tuple[str, float]],
        *,
        sample_cycle_s: float,
        tendon_max_mm_s: float,
        ballscrew_max_mm_s: float,
    ) -> None:
        """``rates_hz``: per frame id, its name and DBC maximum rate."""
        self._names = {fid: name for fid, (name, _) in rates_hz.items()}
        self._rates = {fid: rate for fid, (_, rate) in rates_hz.items()}
        self._limit = {
            fid: rate * INTEGRITY_RATE_WINDOW_S * INTEGRITY_RATE_MARGIN + INTEGRITY_RATE_SLACK
            for fid, rate in self._rates.items()
        }
        self._seen: dict[int, deque[float]] = {fid: deque() for fid in rates_hz}
        self._counter_events: deque[float] = deque()
        self._cycle = sample_cycle_s
        self._tendon_rate = tendon_max_mm_s * INTEGRITY_SPEED_MARGIN
        self._ballscrew_rate = ballscrew_max_mm_s * INTEGRITY_SPEED_MARGIN
        self._last_sample: tuple[float, int, Sequence[float], float] | None = None
        self._detail = ""
        self._t = -math.inf
        self.events = 0  # violations since the driver opened (statistics)

    def current(self, now: float) -> str:
        """The violation of the last ``INTEGRITY_HOLD_S``, or ""."""
        return self._detail if now - self._t <= INTEGRITY_HOLD_S else ""

    def _violation(self, detail: str, now: float) -> None:
        if now - self._t > INTEGRITY_HOLD_S:
            log.warning("bus integrity: %s", detail)  # once per episode, not per frame
        self._detail, self._t = detail, now
        self.events += 1

    def counter_event(self, fid: int, reason: DropReason, now: float) -> None:
        """A repeated or backward alive counter on a station frame."""
        ev = self._counter_events
        ev.append(now)
        while ev and now - ev[0] > INTEGRITY_WINDOW_S:
            ev.popleft()
        if len(ev) > INTEGRITY_COUNTER_EVENTS:
            what = "repeated" if reason is DropReason.REPEATED_COUNTER else "backward"
            self._violation(
                f"{len(ev)} repeated or backward alive counters from the station within "
                f"{INTEGRITY_WINDOW_S:g} s (last: {what} on 0x{fid:03x}): a second node sends "
                "as the station",
                now,
            )

    def frame(self, fid: int, now: float) -> None:
        """A valid station frame arrived: more of them than the station sends is a violation."""
        seen = self._seen.get(fid)
        if seen is None:
            return
        seen.append(now)
        edge = now - INTEGRITY_RATE_WINDOW_S
        while seen[0] < edge:
            seen.popleft()
        if len(seen) > self._limit[fid]:
            self._violation(
                f"{len(seen)} frames 0x{fid:03x} ({self._names[fid]}) within "
                f"{INTEGRITY_RATE_WINDOW_S:g} s, the station sends at most "
                f"{self._rates[fid]:g}/s: a second node sends as the station",
                now,
            )

    def plausible(
        self, counter: int, positions: Sequence[float], ballscrew: float, now: float
    ) -> bool:
        """Positions moved no faster than the drives can since the previous sample."""
        last = self._last_sample
        self._last_sample = (now, counter, positions, ballscrew)
        if last is None:
            return True
        t0, c0, x0, bs0 = last
        steps = (counter - c0) % COUNTER_MODULO or COUNTER_MODULO
        cycle = self._cycle
        dt = max(steps * cycle, now - t0, cycle)
        worst, jump = 0, -1.0
        for i, (a, b) in enumerate(zip(positions, x0, strict=True)):
            d = abs(a - b)
            if d > jump:
                worst, jump = i, d
        allowed = self._tendon_rate * dt + INTEGRITY_JUMP_SLACK_MM
        bs_allowed = self._ballscrew_rate * dt + INTEGRITY_JUMP_SLACK_MM
        bs_jump = abs(ballscrew - bs0)
        if jump <= allowed and bs_jump <= bs_allowed:
            return True
        if jump > allowed:
            what = f"tendon {worst + 1} moved {jump:.2f} mm"
        else:
            what, allowed = f"the ballscrew moved {bs_jump:.2f} mm", bs_allowed
        self._violation(
            f"feedback sample {counter}: {what} in {dt * 1e3:.0f} ms, at most {allowed:.2f} mm "
            "possible: forged or replayed feedback",
            now,
        )
        return False
