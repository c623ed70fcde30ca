"""Planning off the GUI thread: one background job per request, the newest request wins.

The planner takes up to its 1.8 s budget (more on a loaded machine); run in a slot it would
freeze the console, video and telemetry included. A ``PlanningJob`` runs ``Planner.plan`` in a
daemon thread and keeps the outcome (the plan, or the refusal reason) for the caller to collect
without blocking; ``PlanningSlot`` holds the current job, cancels the one it supersedes (the
planner polls the flag between search rounds, so an old job stops early) and drops any result
that is not the current request's. Qt-free: the GUI polls ``PlanningSlot.poll`` from its own
timer (``widgets/view3d_dock.py``); a script may call ``PlanningJob.wait``.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ppcm_gui.planning.planner import Plan, PlanCancelled
from ppcm_gui.planning.views import PlanRefused, ViewTarget


class PlannerLike(Protocol):
    def plan(
        self,
        target: ViewTarget,
        start: np.ndarray,
        *,
        budget_s: float = ...,
        seed: int = ...,
        cancelled: Callable[[], bool] | None = ...,
    ) -> Plan: ...


@dataclass(frozen=True)
class PlanOutcome:
    """What a finished request produced: a plan, or the reason there is none."""

    request: int
    plan: Plan | None
    refusal: str = ""  # the planner's PlanRefused text, or the unexpected error


class PlanningJob:
    """``planner.plan(target, start)`` in a background thread; never blocks its caller."""

    def __init__(
        self,
        planner: PlannerLike,
        target: ViewTarget,
        start: np.ndarray,
        *,
        request: int = 0,
        budget_s: float = 1.8,
        seed: int = 0,
    ) -> None:
        self.request = request
        self.target = target
        self._cancel = threading.Event()
        self._done = threading.Event()
        self._outcome: PlanOutcome | None = None
        start = np.array(start, dtype=float)  # a copy: the caller's snapshot may change
        self._thread = threading.Thread(
            target=self._run,
            args=(planner, target, start, budget_s, seed),
            name=f"planning-{request}",
            daemon=True,  # a plan is never worth keeping the console alive for
        )
        self._thread.start()

    def _run(
        self, planner: PlannerLike, target: ViewTarget, start: np.ndarray, budget: float, seed: int
    ) -> None:
        try:
            plan = planner.plan(
                target, start, budget_s=budget, seed=seed, cancelled=self._cancel.is_set
            )
            outcome = PlanOutcome(self.request, plan)
        except PlanCancelled as exc:
            outcome = PlanOutcome(self.request, None, str(exc))
        except PlanRefused as exc:
            outcome = PlanOutcome(self.request, None, f"refused: {exc}")
        except Exception as exc:  # a planner bug costs the plan, never the console
            outcome = PlanOutcome(self.request, None, f"planner error: {type(exc).__name__}: {exc}")
        self._outcome = outcome
        self._done.set()

    def cancel(self) -> None:
        """Ask the planner to stop at its next check; the outcome is then a cancellation."""
        self._cancel.set()

    @property
    def cancelled(self) -> bool:
        return self._cancel.is_set()

    def done(self) -> bool:
        return self._done.is_set()

    def outcome(self) -> PlanOutcome | None:
        """The outcome when finished, else None (never waits)."""
        return self._outcome if self._done.is_set() else None

    def wait(self, timeout_s: float | None = None) -> PlanOutcome | None:
        """Block up to ``timeout_s`` for the outcome (scripts and tests, never the GUI)."""
        self._done.wait(timeout_s)
        return self.outcome()


class PlanningSlot:
    """The console's one current planning request: submit supersedes, poll collects once."""

    def __init__(self) -> None:
        self._job: PlanningJob | None = None
        self._next = 0
        self.superseded: list[PlanningJob] = []  # cancelled jobs, kept for inspection (tests)

    @property
    def busy(self) -> bool:
        return self._job is not None and not self._job.done()

    @property
    def job(self) -> PlanningJob | None:
        return self._job

    def submit(
        self,
        planner: PlannerLike,
        target: ViewTarget,
        start: np.ndarray,
        *,
        budget_s: float = 1.8,
        seed: int = 0,
    ) -> PlanningJob:
        """Start a new request; the previous one, if still pending, is cancelled and dropped."""
        self.cancel()
        self._next += 1
        self._job = PlanningJob(
            planner, target, start, request=self._next, budget_s=budget_s, seed=seed
        )
        return self._job

    def cancel(self) -> None:
        """Withdraw the current request (its result will never be delivered)."""
        if self._job is not None:
            if not self._job.done():
                self._job.cancel()
            self.superseded.append(self._job)
            self.superseded = self.superseded[-8:]
            self._job = None

    def poll(self) -> PlanOutcome | None:
        """The current request's outcome once it is finished (then the slot is empty)."""
        job = self._job
        if job is None or not job.done():
            return None
        self._job = None
        return job.outcome()
