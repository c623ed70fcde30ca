"""Qt adapter around the control worker: commands out, snapshots in, edges as signals.

The GUI thread calls :meth:`WorkerBridge.poll` from its one timer; the bridge drains the
worker (never blocks: the worker's queues are lock-light and bounded) and emits signals only on
changes (safe stop latched/cleared, worker died, messages), so widgets stay simple views.
The worker is a ``ControlWorker`` in this process or, by default, the ``WorkerProcess`` proxy
of one in a child process (:mod:`ppcm_gui.control.process`); both satisfy ``WorkerLike``.
"""

from __future__ import annotations

import logging
from typing import Protocol

from PySide6.QtCore import QObject, Signal

from ppcm_gui.core.commands import Command
from ppcm_gui.core.snapshot import Snapshot

log = logging.getLogger(__name__)


class WorkerLike(Protocol):
    def start(self) -> None: ...
    def stop(self, timeout: float = 2.0) -> None: ...
    def send(self, command: Command) -> None: ...
    def drain_snapshots(self) -> list[Snapshot]: ...
    def latest_snapshot(self) -> Snapshot | None: ...
    def is_alive(self) -> bool: ...


class WorkerBridge(QObject):
    safeStopChanged = Signal(object)  # SafeStop | None
    messagesArrived = Signal(tuple)  # worker refusals and warnings
    workerDied = Signal()
    commandSent = Signal(object)
    attachedChanged = Signal(bool)

    def __init__(self, worker: WorkerLike | None = None, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self._worker: WorkerLike | None = None
        self.latest: Snapshot | None = None
        self._safe_stop = None
        self._dead_reported = False
        self.dropped_commands = 0
        if worker is not None:
            self.attach(worker)

    @property
    def worker(self) -> WorkerLike | None:
        return self._worker

    @property
    def attached(self) -> bool:
        return self._worker is not None

    def attach(self, worker: WorkerLike) -> None:
        self._worker = worker
        self.latest = None
        self._safe_stop = None
        self._dead_reported = False
        self.attachedChanged.emit(True)

    def detach(self) -> WorkerLike | None:
        worker, self._worker = self._worker, None
        self.latest = None
        if self._safe_stop is not None:
            self._safe_stop = None
            self.safeStopChanged.emit(None)
        self.attachedChanged.emit(False)
        return worker

    def send(self, command: Command) -> bool:
        """Queue ``command``; False (and counted) when no worker is attached or it refused."""
        worker = self._worker
        if worker is None:
            self.dropped_commands += 1
            return False
        if not worker.is_alive():  # reported once by poll() (workerDied), not per command
            self.dropped_commands += 1
            return False
        try:
            worker.send(command)
        except Exception as exc:  # the worker's queue never raises; a dying worker might
            self.dropped_commands += 1
            if self.dropped_commands == 1 or self.dropped_commands % 1000 == 0:
                log.warning(
                    "worker refused %r: %s (%d dropped)", command, exc, self.dropped_commands
                )
            return False
        self.commandSent.emit(command)
        return True

    def poll(self) -> list[Snapshot]:
        """Pending snapshots, oldest first; emits the edge signals. GUI thread only."""
        worker = self._worker
        if worker is None:
            return []
        snaps = worker.drain_snapshots()
        if snaps:
            self.latest = snaps[-1]
            messages = tuple(m for s in snaps for m in s.messages)
            if messages:
                self.messagesArrived.emit(messages)
            if self.latest.safe_stop != self._safe_stop:
                self._safe_stop = self.latest.safe_stop
                self.safeStopChanged.emit(self._safe_stop)
        if not self._dead_reported and not worker.is_alive():
            self._dead_reported = True
            self.workerDied.emit()
        return snaps

    def death_reason(self) -> str:
        """Why the attached worker ended ("" while it runs)."""
        worker = self._worker
        if worker is None or worker.is_alive():
            return ""
        return str(getattr(worker, "exit_reason", "") or "control loop stopped")
