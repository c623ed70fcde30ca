"""Real-time measures for the control loop thread, each best effort and each reported.

On a busy workstation a normal-priority Python thread waits behind every other runnable task
for a whole scheduler slice (several ms), and a garbage collection of a large heap can take
longer than a control period. Where the OS permits (root, CAP_SYS_NICE or RLIMIT_RTPRIO), the
loop thread therefore runs under SCHED_FIFO, the process locks its memory (no page faults in
the loop), and the garbage collector is frozen after start-up and run by the loop itself only
in the slack of a period. Anything refused falls back cleanly and is said in the status.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import logging
import os
from dataclasses import dataclass

log = logging.getLogger(__name__)

RT_PRIORITY = 50  # SCHED_FIFO priority of the loop thread (1..99; kernel IRQ threads are 50)
SUPPORT_PRIORITY = 40  # the control process's other threads: CAN reception, pipes, simulator
_MCL_CURRENT, _MCL_FUTURE = 1, 2
GEN0_EVERY_TICKS = 50  # young objects collected at most this often, in slack only
GEN1_EVERY_TICKS = 2500
GEN2_EVERY_TICKS = 30000  # ~60 s at 500 Hz


@dataclass(frozen=True, slots=True)
class RealtimeStatus:
    """What the loop thread runs with; ``summary`` goes into the status bar and the log."""

    policy: str  # "SCHED_FIFO 50", or "normal" when refused / off
    memory_locked: bool
    gc_managed: bool  # collector frozen and run in slack by the loop
    notes: tuple[str, ...] = ()  # why something is not active

    @property
    def summary(self) -> str:
        parts = [self.policy]
        parts.append("memory locked" if self.memory_locked else "memory not locked")
        parts.append("GC in slack" if self.gc_managed else "GC normal")
        text = ", ".join(parts)
        return text + (f" ({'; '.join(self.notes)})" if self.notes else "")

    @classmethod
    def off(cls, why: str = "real-time off in the configuration") -> RealtimeStatus:
        return cls("normal", False, False, (why,))


def enter_realtime(priority: int = RT_PRIORITY, *, lock_memory: bool = True) -> RealtimeStatus:
    """Call from the loop thread once, after start-up allocations: applies what is permitted."""
    notes: list[str] = []
    policy = "normal"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))  # this thread only
        policy = f"SCHED_FIFO {priority}"
    except (AttributeError, OSError) as exc:
        notes.append(f"SCHED_FIFO refused: {_reason(exc)}")
    locked = False
    if lock_memory:
        locked, why = _mlockall()
        if not locked:
            notes.append(f"mlockall refused: {why}")
    gc.collect()
    gc.freeze()  # start-up objects move to a permanent generation the collector never scans
    gc.disable()  # the loop collects in its slack (GarbageScheduler)
    status = RealtimeStatus(policy, locked, True, tuple(notes))
    log.info("control loop real-time: %s", status.summary)
    return status


def raise_process_threads(priority: int = SUPPORT_PRIORITY) -> str:
    """SCHED_FIFO for the calling thread, before it starts the others: threads inherit it, so
    the driver's receive thread and the snapshot pipe are not starved by a busy desktop either.
    Returns "" or why it was refused."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError) as exc:
        return f"SCHED_FIFO refused for the control process: {_reason(exc)}"
    return ""


def leave_realtime() -> None:
    """Give the collector back (the loop has ended)."""
    gc.unfreeze()
    gc.enable()


class GarbageScheduler:
    """Runs the collector generation by generation, only when the period has slack for it; a
    collection that falls due in a busy period waits for the next period with slack."""

    _EVERY = ((2, GEN2_EVERY_TICKS), (1, GEN1_EVERY_TICKS), (0, GEN0_EVERY_TICKS))

    def __init__(self) -> None:
        self._since = [0, 0, 0]  # ticks since each generation was last collected

    def maybe_collect(self, slack_s: float, period_s: float) -> int | None:
        """Collect one generation if due and ``slack_s`` allows; returns the generation run."""
        self._since = [n + 1 for n in self._since]
        if slack_s < 0.5 * period_s:
            return None
        for gen, every in self._EVERY:
            if self._since[gen] >= every:
                gc.collect(gen)
                for g in range(gen + 1):  # collecting a generation collects the younger ones
                    self._since[g] = 0
                return gen
        return None


def _mlockall() -> tuple[bool, str]:
    name = ctypes.util.find_library("c")
    if name is None:
        return False, "no C library"
    try:
        libc = ctypes.CDLL(name, use_errno=True)
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
            return True, ""
        return False, os.strerror(ctypes.get_errno())
    except (OSError, AttributeError) as exc:
        return False, _reason(exc)


def _reason(exc: BaseException) -> str:
    return exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
