"""The control worker's lifecycle: named phases and the transitions allowed between them.

In the spirit of ros2_control's managed nodes, the worker is in exactly one :class:`Phase`
at a time instead of a set of booleans whose combinations nobody wrote down. The phase is
changed only through :func:`check_transition` (``ControlWorker._enter``), so a transition
that the table below does not list is a bug that raises instead of a silent odd state.

Which phase allows what (``control/worker.py``):

- ``UNCONFIGURED``: built, no tick has run yet; nothing is commanded.
- ``INACTIVE``: ticking and holding the robot (motors stopped, grippers closed) because the
  model is not calibrated; calibration and non-motion commands are accepted.
- ``CALIBRATING``: the calibration routine owns the tendons and grippers.
- ``ACTIVE``: calibrated; motion commands are accepted and Algorithm 1 runs every tick.
- ``SAFE_HOLD``: a safe stop is latched (``SafeStop``): the robot is held until the operator
  acknowledges and the cause has cleared; then back to ``ACTIVE`` or ``INACTIVE``.
- ``FINALIZED``: a ``Shutdown`` command or ``stop()``: the loop ends and holds the robot;
  terminal (a later tick only holds).
"""

from __future__ import annotations

from enum import Enum


class Phase(Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    CALIBRATING = "calibrating"
    ACTIVE = "active"
    SAFE_HOLD = "safe hold"
    FINALIZED = "finalized"


_ANY_RUNNING = frozenset({Phase.INACTIVE, Phase.CALIBRATING, Phase.ACTIVE, Phase.SAFE_HOLD})

#: phase -> the phases it may go to (staying in the same phase is always allowed)
TRANSITIONS: dict[Phase, frozenset[Phase]] = {
    Phase.UNCONFIGURED: _ANY_RUNNING | {Phase.FINALIZED},
    Phase.INACTIVE: frozenset({Phase.ACTIVE, Phase.CALIBRATING, Phase.SAFE_HOLD, Phase.FINALIZED}),
    Phase.CALIBRATING: frozenset({Phase.ACTIVE, Phase.INACTIVE, Phase.SAFE_HOLD, Phase.FINALIZED}),
    Phase.ACTIVE: frozenset({Phase.INACTIVE, Phase.CALIBRATING, Phase.SAFE_HOLD, Phase.FINALIZED}),
    Phase.SAFE_HOLD: frozenset({Phase.ACTIVE, Phase.INACTIVE, Phase.FINALIZED}),
    Phase.FINALIZED: frozenset(),
}


class LifecycleError(RuntimeError):
    """A phase change the table does not allow (a bug in the worker, never operator input)."""


def check_transition(old: Phase, new: Phase) -> Phase:
    """``new`` if ``old -> new`` is allowed; raises :class:`LifecycleError` otherwise."""
    if new is not old and new not in TRANSITIONS[old]:
        raise LifecycleError(f"control worker: no transition from {old.name} to {new.name}")
    return new
