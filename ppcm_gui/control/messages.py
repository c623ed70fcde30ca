"""The typed messages on the two pipes between the console and the control process.

Each is a frozen dataclass (pickled by ``multiprocessing``); the receiver dispatches on the
type, so an unknown or malformed message is a ``TypeError`` rather than a silent misread of a
tuple position.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any

from ppcm_gui.core.commands import Command
from ppcm_gui.core.snapshot import Snapshot

# --- console -> control process ------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class SendCommand:
    """A worker command, forwarded to ``ControlWorker.send``."""

    command: Command


@dataclass(frozen=True, slots=True)
class SimulatorCall:
    """An allow-listed simulator method call; answered by a :class:`CallReply`."""

    call_id: int
    name: str
    args: tuple[Any, ...] = ()
    kwargs: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class StopRequest:
    """Stop the worker (holding the robot) within ``timeout_s`` and exit."""

    timeout_s: float


ToChild = SendCommand | SimulatorCall | StopRequest

# --- control process -> console ------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Ready:
    """The loop runs: the station's description, whether it is the simulator, the child pid."""

    description: str
    has_simulator: bool
    pid: int


@dataclass(frozen=True, slots=True)
class Snapshots:
    """The snapshots published since the previous batch, oldest first."""

    snapshots: list[Snapshot]


@dataclass(frozen=True, slots=True)
class CallReply:
    """The value or the (picklable) exception of one :class:`SimulatorCall`."""

    call_id: int
    value: Any = None
    error: BaseException | None = None


@dataclass(frozen=True, slots=True)
class Bye:
    """The child is ending: why, and the start-up error if it never became ready."""

    reason: str
    error: BaseException | None = None


ToConsole = Ready | Snapshots | CallReply | Bye


@dataclass
class ReplySlot:
    """Console side: where the receiver thread puts a simulator call's :class:`CallReply`."""

    done: threading.Event
    value: Any = None  # whatever the allow-listed StationNode method returned
    error: BaseException | None = None
