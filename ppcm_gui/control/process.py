"""``WorkerProcess``: the control loop and the station in a child process, behind a proxy.

PySide6 holds the GIL through its C++ calls, so in one interpreter every paint delays the 500 Hz
loop (measured: jitter p99 4.5 ms with the console vs 1.1 ms without). Here the child process
owns the station (CAN driver + embedded simulator, or the real bus) and the ``ControlWorker``;
the GUI process keeps a proxy with the ``WorkerLike`` surface of :mod:`ppcm_gui.widgets.bridge`.

Channels (``multiprocessing`` "spawn" context: a process that has Qt loaded is never forked):

* parent -> child, one pipe: commands, simulator calls and the stop request, written by a
  sender thread from an unbounded queue, so ``send()`` never blocks the GUI thread and no
  command is ever dropped (commands are a few per second of tiny frozen dataclasses; the queue
  can only grow while the child is alive but not reading, which the parent sees as its death);
* child -> parent, one pipe: snapshots in batches, call replies, the exit reason; a feeder
  thread unpickles them into a bounded deque, so ``drain_snapshots()`` never blocks either.

Safety: the child stops the worker (which holds the grippers and stops the motors) when its
command pipe reaches EOF or its parent pid changes, i.e. when the GUI process dies; on
hardware the station's watchdog fires as well when heartbeats stop. When the child dies the
feeder sees EOF at once and ``is_alive()`` turns False, which the bridge reports.
Pipes need no semaphores, so there is nothing for ``resource_tracker`` to leak.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import itertools
import logging
import multiprocessing
import os
import queue
import signal
import sys
import threading
import time
import traceback
from multiprocessing.connection import Connection
from typing import TYPE_CHECKING, Any

from ppcm_gui.control.messages import (
    Bye,
    CallReply,
    Ready,
    ReplySlot,
    SendCommand,
    SimulatorCall,
    Snapshots,
    StopRequest,
    ToChild,
)
from ppcm_gui.core.commands import Command
from ppcm_gui.core.config import Config
from ppcm_gui.core.pipes import picklable, send_quiet
from ppcm_gui.core.snapshot import Snapshot
from ppcm_gui.core.station import SIMULATOR_CALLS

if TYPE_CHECKING:
    from ppcm_gui.control.startup import StationSpec
    from ppcm_gui.control.worker import ControlWorker

log = logging.getLogger(__name__)


SNAPSHOT_QUEUE = 256  # as the worker's own queue: ~5 s at 50 Hz
STARTUP_TIMEOUT_S = 60.0  # spawn + imports + opening the bus; seconds on a loaded 2-core box
CALL_TIMEOUT_S = 5.0
# Niceness change of the child. Off: on a loaded 2-core box nice -10 gave no reproducible gain
# in loop rate or jitter with the console open and cost the GUI frames (docs/console.md).
CHILD_NICE = 0
_STOPPED = "stopped by the console"
_PUMP_S = 0.005  # child: wait this long for commands, then forward pending snapshots


class WorkerProcessError(RuntimeError):
    """The child could not start, died, or a call to it failed in transport."""


def check_simulator_call(name: str) -> None:
    """Refuse anything but the allow-listed StationNode methods (fault injection, truth)."""
    if name not in SIMULATOR_CALLS:
        raise ValueError(
            f"simulator call {name!r}: not allowed, allowed: {', '.join(sorted(SIMULATOR_CALLS))}"
        )


# ---------------------------------------------------------------------------- the proxy


class WorkerProcess:
    """GUI-side proxy of a ``ControlWorker`` running with its station in a child process."""

    def __init__(
        self,
        config: Config,
        spec: StationSpec | None = None,
        *,
        sim_process: bool = True,
        nice: int = CHILD_NICE,
        startup_timeout: float = STARTUP_TIMEOUT_S,
    ) -> None:
        """The child opens ``spec``'s station by the one start-up path (its calibration rule).

        ``sim_process``: the embedded simulator runs in a third process (its own interpreter),
        so the control loop's interpreter holds only the loop, the driver and the pipes; the
        loop always drains the bus itself (no receive thread beside it).

        ``nice`` is added to the child's niceness (negative = higher priority; needs
        CAP_SYS_NICE or RLIMIT_NICE, otherwise the child logs it and runs at normal priority).
        """
        if not (isinstance(nice, int) and -20 <= nice <= 19):
            raise ValueError(f"nice = {nice!r}: out of range, allowed [-20, 19]")
        self._nice = nice
        if not 0.1 <= startup_timeout <= 600.0:
            raise ValueError(
                f"startup_timeout = {startup_timeout!r}: out of range, allowed [0.1, 600] s"
            )
        from ppcm_gui.control.startup import StationSpec

        self._spec = dataclasses.replace(
            spec or StationSpec(), sim_process=sim_process, receive_in_loop=True
        )
        self._config = config
        self._startup_timeout = startup_timeout
        self._ctx = multiprocessing.get_context("spawn")
        self._process: multiprocessing.process.BaseProcess | None = None
        self._cmd_w: Connection | None = None
        self._evt_r: Connection | None = None
        self._outbox: queue.SimpleQueue[ToChild | None] = queue.SimpleQueue()  # None: wake, end
        self._snaps: collections.deque[Snapshot] = collections.deque(maxlen=SNAPSHOT_QUEUE)
        self._lock = threading.Lock()
        self._latest: Snapshot | None = None
        self._replies: dict[int, ReplySlot] = {}
        self._call_ids = itertools.count(1)
        self._ready = threading.Event()
        self._gone = threading.Event()  # the child's event pipe reached EOF (or it said bye)
        self._startup: Ready | BaseException | None = None
        self._threads: list[threading.Thread] = []
        self._stopped = False
        self._released = False
        self.exit_reason = ""
        self.pid: int | None = None
        self.snapshots_received = 0
        self.snapshots_dropped = 0  # deque overflow: nobody drained for ~5 s

    # --- WorkerLike --------------------------------------------------------------------

    def start(self) -> None:
        """Spawn the child and wait until its loop runs; raises what opening the station raised."""
        if self._process is not None:
            raise RuntimeError("WorkerProcess already started")
        cmd_r, cmd_w = self._ctx.Pipe(duplex=False)
        evt_r, evt_w = self._ctx.Pipe(duplex=False)
        self._process = self._ctx.Process(
            target=_child_main,
            args=(
                self._config,
                self._spec,
                self._nice,
                os.getpid(),
                cmd_r,
                evt_w,
            ),
            name="ppcm-control",
            daemon=True,  # last resort at interpreter exit; the child stops gracefully on TERM
        )
        self._process.start()
        cmd_r.close()  # only the child holds these ends now: its death is our EOF and v.v.
        evt_w.close()
        self._cmd_w, self._evt_r = cmd_w, evt_r
        self._threads = [
            threading.Thread(target=self._feed, name="ppcm-proc-feeder", daemon=True),
            threading.Thread(target=self._sender, name="ppcm-proc-sender", daemon=True),
        ]
        for t in self._threads:
            t.start()
        if not self._ready.wait(self._startup_timeout):
            self._abort(grace=0.0)
            raise WorkerProcessError(
                f"control process did not start within {self._startup_timeout} s"
            )
        started = self._startup
        if not isinstance(started, Ready):
            self._abort(grace=2.0)  # it said bye and is exiting on its own
            if isinstance(started, BaseException):
                raise started
            raise WorkerProcessError(f"control process ended during start-up: {self.exit_reason}")
        self.pid = started.pid

    def stop(self, timeout: float = 2.0) -> None:
        """Shutdown (child holds the robot, closes the station), join; terminate as a last resort.

        Idempotent; leaves no zombie and no thread behind."""
        if not (isinstance(timeout, int | float) and 0.1 <= timeout <= 60.0):
            raise ValueError(f"timeout = {timeout!r}: out of range, allowed [0.1, 60] s")
        if self._stopped or self._process is None:
            self._stopped = True
            return
        self._stopped = True
        if not self._gone.is_set():
            self._outbox.put(StopRequest(float(timeout)))
        self._abort(grace=timeout + 1.0)  # the child's own stop is bounded by ``timeout``

    def send(self, command: Command) -> None:
        """Queue ``command`` for the child; never blocks, raises only when the child is gone."""
        if not self.is_alive():
            raise WorkerProcessError(f"control process is not running ({self.exit_reason})")
        self._outbox.put(SendCommand(command))

    def drain_snapshots(self) -> list[Snapshot]:
        with self._lock:
            out = list(self._snaps)
            self._snaps.clear()
        return out

    def latest_snapshot(self) -> Snapshot | None:
        return self._latest

    def is_alive(self) -> bool:
        return (
            self._process is not None
            and self._ready.is_set()
            and not self._gone.is_set()
            and not self._stopped
        )

    # --- the station, across the process boundary --------------------------------------

    @property
    def description(self) -> str:
        return self._startup.description if isinstance(self._startup, Ready) else ""

    @property
    def has_simulator(self) -> bool:
        return isinstance(self._startup, Ready) and self._startup.has_simulator

    def simulator_call(
        self, name: str, *args: Any, timeout: float = CALL_TIMEOUT_S, **kwargs: Any
    ) -> Any:
        """Call an allow-listed ``StationNode`` method in the child; its exception re-raised here.

        Blocks the caller until the reply (milliseconds; a menu action may afford it)."""
        check_simulator_call(name)
        if not self.has_simulator:
            raise WorkerProcessError("no simulator: the station is hardware")
        if not self.is_alive():
            raise WorkerProcessError(f"control process is not running ({self.exit_reason})")
        call_id = next(self._call_ids)
        slot = ReplySlot(threading.Event())
        with self._lock:
            self._replies[call_id] = slot
        self._outbox.put(SimulatorCall(call_id, name, args, kwargs))
        try:
            deadline = time.monotonic() + timeout
            while not slot.done.wait(0.05):
                if self._gone.is_set():
                    raise WorkerProcessError(f"control process ended: {self.exit_reason}")
                if time.monotonic() > deadline:
                    raise WorkerProcessError(f"simulator call {name!r}: no reply in {timeout} s")
        finally:
            with self._lock:
                self._replies.pop(call_id, None)
        if slot.error is not None:
            raise slot.error
        return slot.value

    # --- internals -----------------------------------------------------------------------

    def _feed(self) -> None:
        """Receive everything the child sends; EOF means it is gone."""
        conn = self._evt_r
        assert conn is not None
        try:
            while True:
                msg = conn.recv()
                if isinstance(msg, Snapshots):
                    self._take(msg.snapshots)
                elif isinstance(msg, CallReply):
                    with self._lock:
                        slot = self._replies.get(msg.call_id)
                    if slot is not None:
                        slot.value, slot.error = msg.value, msg.error
                        slot.done.set()
                elif isinstance(msg, Ready):
                    self._startup = msg
                    self._ready.set()
                elif isinstance(msg, Bye):
                    self.exit_reason = msg.reason
                    if not self._ready.is_set():
                        self._startup = msg.error
                    break
                else:
                    raise TypeError(f"unknown message {type(msg).__name__}")
        except (EOFError, OSError):
            if not self.exit_reason:
                self.exit_reason = self._death()
        except Exception as exc:  # an unpicklable message: report, never hang the GUI
            self.exit_reason = f"bad message from the control process: {exc!r}"
        finally:
            self._gone.set()
            self._ready.set()
            self._outbox.put(None)  # wake the sender so it ends too

    def _death(self) -> str:
        """What ended the child that closed its pipe without saying why (a kill, a crash)."""
        proc = self._process
        code = None
        if proc is not None:
            with contextlib.suppress(Exception):
                proc.join(0.5)
                code = proc.exitcode
        pid = f" (pid {proc.pid})" if proc is not None else ""
        if code is not None and code < 0:
            try:
                name = signal.Signals(-code).name
            except ValueError:
                name = f"signal {-code}"
            return f"control process{pid} killed by {name}"
        if code is not None:
            return f"control process{pid} exited with code {code}"
        return f"control process{pid} died"

    def _take(self, snaps: list[Snapshot]) -> None:
        with self._lock:
            overflow = len(self._snaps) + len(snaps) - SNAPSHOT_QUEUE
            if overflow > 0:
                self.snapshots_dropped += overflow
            self._snaps.extend(snaps)
            self.snapshots_received += len(snaps)
            self._latest = snaps[-1]

    def _sender(self) -> None:
        conn = self._cmd_w
        assert conn is not None
        while True:
            item = self._outbox.get()
            if item is None:
                return
            try:
                conn.send(item)
            except (OSError, ValueError):  # child gone: the feeder reports it
                return
            if isinstance(item, StopRequest):
                return

    def _abort(self, grace: float = 0.0) -> None:
        """Wait ``grace``, SIGTERM (the child still holds the robot), then SIGKILL; always reap."""
        proc = self._process
        self._stopped = True
        if proc is None or self._released:
            return
        proc.join(grace)
        if proc.is_alive():
            log.warning("control process %s still running: terminating", proc.pid)
            proc.terminate()
            proc.join(1.0)
        if proc.is_alive():
            proc.kill()
            proc.join(1.0)
        self._release()

    def _release(self) -> None:
        """Join our threads (the child is gone, so the feeder has EOF), close pipes and process."""
        self._released = True
        self._outbox.put(None)
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(2.0)
        for conn in (self._cmd_w, self._evt_r):
            if conn is not None:
                with contextlib.suppress(OSError):
                    conn.close()
        proc = self._process
        if proc is not None and proc.exitcode is not None:
            proc.close()


# ---------------------------------------------------------------------------- the child


def _child_main(
    config: Config,
    spec: StationSpec,
    nice: int,
    parent_pid: int,
    cmd_r: Connection,
    evt_w: Connection,
) -> None:
    """Entry point of the child: open the station, run the worker, pump until told or orphaned."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl+C is the console's to handle
    signal.signal(signal.SIGTERM, _raise_exit)  # terminate() still stops the loop in order
    from ppcm_gui.control.startup import start_station

    _raise_priority(nice)
    if config.control.realtime:
        from ppcm_gui.control.realtime import raise_process_threads

        refused = raise_process_threads()
        if refused:
            log.info("%s", refused)

    handle = worker = None
    reason, stop_timeout = "stopped", 2.0
    try:
        try:
            running = start_station(config, spec, realtime=config.control.realtime)
            handle, worker = running.handle, running.worker
            on_sim = running.on_simulator
        except BaseException as exc:
            reason = f"start-up failed: {type(exc).__name__}: {exc}"
            send_quiet(evt_w, Bye(reason, picklable(exc, WorkerProcessError)))
            return
        evt_w.send(Ready(handle.description, on_sim, os.getpid()))
        reason, stop_timeout = _pump(worker, handle.simulator, parent_pid, cmd_r, evt_w)
    except SystemExit:
        reason = "terminated"
    except BaseException as exc:
        reason = f"control process failed: {type(exc).__name__}: {exc}"
        traceback.print_exc()
    finally:
        try:
            if worker is not None:
                worker.stop(stop_timeout)  # holds the grippers, stops the motors
        except BaseException as exc:
            reason += f"; worker stop failed: {exc}"
        finally:
            if handle is not None:
                handle.close()
            if worker is not None and reason != _STOPPED:  # nobody may be left to tell
                print(f"ppcm control process: {reason}; loop stopped, robot held", file=sys.stderr)
            if worker is not None:
                send_quiet(evt_w, Bye(reason))
            evt_w.close()
            cmd_r.close()


def _raise_priority(increment: int) -> None:
    """Best effort: an unprivileged console simply keeps the normal priority."""
    if increment == 0:
        return
    try:
        target = max(-20, min(19, os.getpriority(os.PRIO_PROCESS, 0) + increment))
        os.setpriority(os.PRIO_PROCESS, 0, target)
    except OSError as exc:
        log.info("control process keeps its priority (nice %+d refused: %s)", increment, exc)


def _pump(
    worker: ControlWorker, simulator: Any, parent_pid: int, cmd_r: Connection, evt_w: Connection
) -> tuple[str, float]:
    """Commands in, snapshots out, until a stop request, parent death or the loop's end.

    Returns the reason and the time the worker may take to stop."""
    while True:
        try:
            while cmd_r.poll(_PUMP_S):
                msg = cmd_r.recv()
                if isinstance(msg, SendCommand):
                    worker.send(msg.command)
                elif isinstance(msg, SimulatorCall):
                    evt_w.send(_call(simulator, msg))
                elif isinstance(msg, StopRequest):
                    _forward(worker, evt_w)
                    return _STOPPED, max(0.1, 0.75 * msg.timeout_s)
                else:
                    raise TypeError(f"unknown message {type(msg).__name__}")
        except (EOFError, OSError):
            return "console process gone (command pipe closed)", 2.0
        try:
            _forward(worker, evt_w)
        except OSError:
            return "console process gone (snapshot pipe closed)", 2.0
        if os.getppid() != parent_pid:
            return "console process gone (reparented)", 2.0
        if not worker.is_alive():
            return "control loop ended", 2.0


def _forward(worker: ControlWorker, evt_w: Connection) -> None:
    snaps = worker.drain_snapshots()
    if snaps:
        evt_w.send(Snapshots(snaps))


def _call(simulator: Any, call: SimulatorCall) -> CallReply:
    try:
        check_simulator_call(call.name)
        if simulator is None:
            raise WorkerProcessError("no simulator: the station is hardware")
        return CallReply(call.call_id, getattr(simulator, call.name)(*call.args, **call.kwargs))
    except Exception as exc:
        return CallReply(call.call_id, error=picklable(exc, WorkerProcessError))


def _raise_exit(_signum: int, _frame: object) -> None:
    sys.exit(0)
