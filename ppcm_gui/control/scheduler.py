"""The worker's loop scheduler: deadline timing, deadline misses, and the 250 Hz fallback.

One thread runs :meth:`LoopScheduler.run`: ``next += period``, sleep to just before it, spin
the rest (``sleep(0)`` hands the GIL over), call the tick, and resynchronise after an overrun
instead of bursting. It counts consecutive late ticks (the supervisor latches on too many) and
keeps the last second of periods and compute times for the snapshot's loop statistics.

Headroom probe, over every ``PROBE_S`` window of the loop: if the host cannot hold the
configured rate (more than ``PROBE_LATE_SHARE`` of the ticks late, or a tick compute p90 longer
than ``PROBE_COMPUTE_SHARE`` of the period, i.e. no slack left at all), the loop goes down to
``FALLBACK_RATE_HZ`` with every period-based figure scaled, and says so; it does not go back up
by itself (a host that was too slow once is likely to be again; reconnecting starts afresh).
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable

import numpy as np

from ppcm_gui.control.realtime import (
    GarbageScheduler,
    RealtimeStatus,
    enter_realtime,
    leave_realtime,
)

PROBE_S = 0.5
PROBE_COMPUTE_SHARE = 1.0
PROBE_LATE_SHARE = 0.1
FALLBACK_RATE_HZ = 250.0
# Consecutive windows the host must fail before the rate goes down: one is a transient (the
# first clearance evaluations and contact solves of a scene at start-up failed one window and
# lowered the rate for good on a quiet host).
PROBE_BAD_WINDOWS = 2
SPIN_S = 0.0003  # sleep until this close to the deadline, then spin
# Under SCHED_FIFO the kernel wakes the loop thread with no timer slack and ahead of every
# normal thread, so a shorter spin holds the same jitter; each spun 0.1 ms is CPU the GUI and
# the simulator on a 2-core host do not get (0.3 ms of 2 ms: 15 % of a core).
SPIN_RT_S = 0.0001
_SWITCH_INTERVAL_S = 0.0005  # GIL hand-over interval while the loop runs (default 5 ms)

_switch_lock = threading.Lock()
_switch_users = 0
_switch_saved = 0.005


def fast_gil_switching(on: bool) -> None:
    """Lower the GIL switch interval while any control loop runs; restore after the last."""
    global _switch_users, _switch_saved
    with _switch_lock:
        if on:
            if _switch_users == 0:
                _switch_saved = sys.getswitchinterval()
                sys.setswitchinterval(min(_switch_saved, _SWITCH_INTERVAL_S))
            _switch_users += 1
        else:
            _switch_users -= 1
            if _switch_users == 0:
                sys.setswitchinterval(_switch_saved)


class Ring:
    """Fixed-size float ring buffer (loop statistics over the last second)."""

    def __init__(self, size: int) -> None:
        self.data = np.zeros(max(size, 1))
        self.n = 0
        self.i = 0

    def push(self, x: float) -> None:
        self.data[self.i] = x
        self.i = (self.i + 1) % len(self.data)
        self.n = min(self.n + 1, len(self.data))

    def values(self) -> np.ndarray:
        return self.data[: self.n]


class LoopScheduler:
    """Timing of the control loop; see the module docstring.

    ``lower_rate(hz)`` asks the worker to run at ``hz`` (controller parameters, snapshot
    decimation); ``say`` queues a message for the next snapshot.
    """

    def __init__(
        self,
        rate_hz: float,
        *,
        realtime: bool,
        clock: Callable[[], float],
        lower_rate: Callable[[float], None],
        say: Callable[[str], None],
    ) -> None:
        self._realtime = realtime
        self._clock = clock
        self._lower_rate = lower_rate
        self._say = say
        self.rt_status = RealtimeStatus.off(
            "real-time off in the configuration" if not realtime else "loop not started"
        )
        self.rate_note = ""
        self.stop_event = threading.Event()
        self.thread: threading.Thread | None = None
        self._switch_restored = False
        self.late_run = 0  # consecutive ticks late by more than half a period
        self._bad_windows = 0  # consecutive probe windows the host could not hold
        self.overruns = 0
        self.configure(rate_hz)
        self.periods = Ring(int(rate_hz))
        self.computes = Ring(int(rate_hz))

    def configure(self, rate_hz: float) -> None:
        self.rate_hz = rate_hz
        self.period = 1.0 / rate_hz

    # ------------------------------------------------------------------ thread
    def start(self, tick: Callable[[float], None], on_exit: Callable[[], None]) -> None:
        if self.thread is not None:
            raise RuntimeError("ControlWorker already started")
        fast_gil_switching(True)
        self.thread = threading.Thread(
            target=self.run, args=(tick, on_exit), name="ppcm-control", daemon=True
        )
        self.thread.start()

    def join(self, timeout: float) -> None:
        """Ask the loop to end and wait for it (no-op when it never started)."""
        self.stop_event.set()
        if self.thread is not None:
            self.thread.join(timeout)
            if self.thread.is_alive():
                raise RuntimeError(f"control thread did not stop within {timeout} s")
            if not self._switch_restored:
                self._switch_restored = True
                fast_gil_switching(False)

    def is_alive(self) -> bool:
        return self.thread is not None and self.thread.is_alive()

    def run(self, tick: Callable[[float], None], on_exit: Callable[[], None]) -> None:
        """Deadline scheduling: next += period; sleep to just before it, then spin."""
        if self._realtime:
            self.rt_status = enter_realtime()
        spin_s = SPIN_RT_S if self._realtime and self.rt_status.policy != "normal" else SPIN_S
        garbage = GarbageScheduler() if self._realtime else None
        clock = self._clock
        stop = self.stop_event
        next_t = clock()
        probe_end: float | None = next_t + PROBE_S
        probe: list[tuple[float, bool]] = []  # (compute s, late) over the probe window
        try:
            while not stop.is_set():
                remaining = next_t - clock()
                if remaining > spin_s:
                    time.sleep(remaining - spin_s)
                while clock() < next_t:  # brief spin; sleep(0) hands the GIL to other threads
                    time.sleep(0)
                start = clock()
                late = start - next_t > 0.5 * self.period
                tick(start)
                next_t += self.period
                end = clock()
                behind = end - next_t > 0.5 * self.period
                if behind:  # the tick overran its period: resynchronise, never burst
                    next_t = end
                if late or behind:
                    self.overruns += 1
                    self.late_run += 1
                else:
                    self.late_run = 0
                if probe_end is not None:
                    probe.append((end - start, late or behind))
                    if end >= probe_end:
                        lowered = self.probe_headroom(probe)
                        probe = []
                        probe_end = None if lowered else end + PROBE_S
                if garbage is not None:
                    garbage.maybe_collect(next_t - clock(), self.period)
        finally:
            if self._realtime:
                leave_realtime()
        on_exit()

    def probe_headroom(self, probe: list[tuple[float, bool]]) -> bool:
        """Go down to FALLBACK_RATE_HZ if the host could not hold the configured rate over
        PROBE_BAD_WINDOWS windows in a row; True once the rate is as low as it goes (the probe
        stops)."""
        rate = self.rate_hz
        if rate <= FALLBACK_RATE_HZ:
            return True
        if len(probe) < 10:
            return False
        compute = np.array([c for c, _ in probe])
        p90 = float(np.percentile(compute, 90))
        late = sum(lt for _, lt in probe) / len(probe)
        if p90 <= PROBE_COMPUTE_SHARE * self.period and late <= PROBE_LATE_SHARE:
            self._bad_windows = 0
            return False
        self._bad_windows += 1
        if self._bad_windows < PROBE_BAD_WINDOWS:
            return False
        self._lower_rate(FALLBACK_RATE_HZ)
        self.periods = Ring(int(FALLBACK_RATE_HZ))
        self.computes = Ring(int(FALLBACK_RATE_HZ))
        self.late_run = 0
        self.rate_note = (
            f"host too slow for {rate:g} Hz (tick p90 {p90 * 1e3:.2f} ms, {100 * late:.0f} % "
            f"late): running at {FALLBACK_RATE_HZ:g} Hz"
        )
        self._say(self.rate_note)
        return True
