"""The emulated drive station in a process of its own, on the ``ppcm-ipc`` CAN transport.

``start_station_process(config)`` spawns a child (``multiprocessing`` "spawn" context, never
fork: the parent may have Qt loaded) that builds a ``Plant`` and a ``StationNode`` on an
``IpcBus``; the child owns the channel's registry (frames go straight between the two
processes, nothing relays them). The parent gets a :class:`StationProcess`: it has the public method
names of ``StationNode`` (fault injection, ``sim_*`` ground truth, ``stop``, ``running``), so
it can stand in for ``StationHandle.simulator``; each call is one request/response on a pipe
of small frozen dataclasses. The console opens its own bus on ``handle.channel``
(``handle.open_bus()``), or takes the whole thing from :func:`open_station_process`.

Lifecycle: ``close()`` (alias ``stop()``) asks the child to stop its node and its wire,
waits for it, and removes the private socket directory, also after a crash. The child stops
by itself when its parent goes (pipe EOF or re-parenting). A child that dies unasked is
reported: ``failure`` says how, ``on_exit`` is called from a watcher thread, a later call
raises :class:`StationProcessError`; on the wire the station simply falls silent, as a dead
node on a real bus does, so the console's link supervision reports it too.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import shutil
import signal
import tempfile
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from ppcm_gui.core.config import Config
from ppcm_gui.core.pipes import picklable, send_quiet
from ppcm_gui.core.station import SIMULATOR_CALLS, StationFault, StationState

if TYPE_CHECKING:
    import can

    from ppcm_gui.devices.factory import StationHandle

log = logging.getLogger(__name__)

INTERFACE = "ppcm-ipc"
STARTUP_TIMEOUT_S = 60.0  # spawn + numpy/cantools imports on a loaded 2-core box
CALL_TIMEOUT_S = 10.0
STOP_TIMEOUT_S = 10.0
_ORPHAN_POLL_S = 0.25  # child: how often it checks that its parent is still there
SOCKET_NAME = "can.sock"

STATION_CALLS = SIMULATOR_CALLS  # the StationNode methods a handle forwards


class StationProcessError(RuntimeError):
    """The station process could not start, has died, or did not answer."""


# --- the pipe's messages -----------------------------------------------------------------


@dataclass(frozen=True)
class Call:
    """parent -> child: call ``StationNode.<name>(*args, **kwargs)``."""

    seq: int
    name: str
    args: tuple[Any, ...] = ()
    kwargs: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Stop:
    """parent -> child: stop the node, close the wire, exit."""


@dataclass(frozen=True)
class Ready:
    """child -> parent: the node runs and the wire is up on ``channel``."""

    pid: int
    channel: str
    rate_hz: float


@dataclass(frozen=True)
class Reply:
    """child -> parent: the result of the :class:`Call` ``seq`` (``error`` set if it raised)."""

    seq: int
    value: Any = None
    error: BaseException | None = None


@dataclass(frozen=True)
class Failed:
    """child -> parent: start-up failed."""

    error: BaseException
    traceback: str


@dataclass(frozen=True)
class Stopped:
    """child -> parent: the node and the wire are down; last statistics."""

    stats: dict[str, float]


# --- the parent's handle -----------------------------------------------------------------


class StationProcess:
    """A running station process (see the module docstring). Thread-safe."""

    def __init__(
        self,
        process: multiprocessing.process.BaseProcess,
        conn: Connection,
        ready: Ready,
        directory: str | None,
        on_exit: Callable[[str], None] | None = None,
    ) -> None:
        self._proc = process
        self._conn = conn
        self._dir = directory
        self.pid = ready.pid
        self.channel = ready.channel
        self.rate_hz = ready.rate_hz
        self.final_stats: dict[str, float] | None = None
        self._on_exit = on_exit
        self._lock = threading.Lock()  # one request in flight
        self._seq = 0
        self._closing = False
        self._closed = False
        self._failure: str | None = None
        self._exited = threading.Event()
        self._exitcode: int | None = None
        self._watcher = threading.Thread(
            target=self._watch, name="ppcm-station-process-watch", daemon=True
        )
        self._watcher.start()

    # --- lifecycle -----------------------------------------------------------------------

    @property
    def running(self) -> bool:
        return not self._closed and self._failure is None and not self._exited.is_set()

    @property
    def exitcode(self) -> int | None:
        """The child's exit code once it has ended (negative: killed by that signal)."""
        return self._exitcode

    @property
    def failure(self) -> str | None:
        """Why the child ended unasked (``None`` while it runs or after a clean close)."""
        return self._failure

    def open_bus(self, **kwargs: Any) -> can.BusABC:
        """A new python-can bus on this station's wire (the caller shuts it down)."""
        import can

        return can.Bus(interface=INTERFACE, channel=self.channel, create_hub=False, **kwargs)

    def start(self) -> None:
        """For ``StationNode`` compatibility: the node runs from the start."""

    def stop(self) -> None:
        """``StationNode.stop``: here the same as :meth:`close`."""
        self.close()

    def close(self, timeout: float = STOP_TIMEOUT_S) -> None:
        """Stop the node and its wire, reap the child, remove the socket; idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closing = True
            try:
                if not self._exited.is_set():
                    with contextlib.suppress(OSError, ValueError, EOFError):
                        self._conn.send(Stop())
                        deadline = time.monotonic() + timeout
                        while self._conn.poll(max(0.0, deadline - time.monotonic())):
                            msg = self._conn.recv()  # skips a late reply to a timed-out call
                            if isinstance(msg, Stopped):
                                self.final_stats = msg.stats
                                break
                if not self._exited.wait(timeout):  # did not stop in time: end it
                    log.warning("station process %d did not stop; terminating it", self.pid)
                    self._proc.terminate()
                    if not self._exited.wait(2.0):
                        self._proc.kill()
                        self._exited.wait()
            finally:
                self._closed = True
                self._conn.close()
                if self._dir is not None:
                    shutil.rmtree(self._dir, ignore_errors=True)
        self._watcher.join(timeout=5.0)
        self._proc.close()

    def __enter__(self) -> StationProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _watch(self) -> None:
        """The only thread that reaps the child (so its exit code is always known)."""
        self._proc.join()
        self._exitcode = self._proc.exitcode
        self._exited.set()
        if self._closing:
            return
        self._failure = f"station process {self.pid} died (exit code {self._exitcode})"
        log.error("%s", self._failure)
        if self._on_exit is not None:
            try:
                self._on_exit(self._failure)
            except Exception:
                log.exception("station process on_exit callback failed")

    # --- forwarding ----------------------------------------------------------------------

    def call(self, name: str, *args: Any, timeout: float = CALL_TIMEOUT_S, **kwargs: Any) -> Any:
        """One request/response: ``StationNode.<name>(*args, **kwargs)`` in the child."""
        if name not in STATION_CALLS:
            raise ValueError(
                f"station call {name!r}: not allowed, allowed: {', '.join(sorted(STATION_CALLS))}"
            )
        with self._lock:
            if self._closed:
                raise StationProcessError("station process is closed")
            if self._failure is not None or self._exited.is_set():
                raise StationProcessError(
                    self._failure or f"station process {self.pid} is not running"
                )
            self._seq += 1
            try:
                self._conn.send(Call(self._seq, name, tuple(args), dict(kwargs)))
                deadline = time.monotonic() + timeout
                while True:  # a reply to an earlier call that timed out is skipped
                    if not self._conn.poll(max(0.0, deadline - time.monotonic())):
                        raise StationProcessError(f"station call {name!r}: no reply in {timeout} s")
                    reply = self._conn.recv()
                    if not (isinstance(reply, Reply) and reply.seq < self._seq):
                        break
            except (EOFError, OSError) as exc:
                raise StationProcessError(
                    f"station call {name!r}: the process is gone ({exc or type(exc).__name__})"
                ) from exc
        if not isinstance(reply, Reply):
            raise StationProcessError(f"station call {name!r}: unexpected reply {reply!r}")
        if reply.error is not None:
            raise reply.error
        return reply.value

    # StationNode's public API, one method each (so the handle is a drop-in simulator).

    def inject_plant_fault(self, fault: Any, tendon: int | None = None, **params: Any) -> None:
        self.call("inject_plant_fault", fault, tendon, **params)

    def clear_plant_fault(self, fault: Any, tendon: int | None = None) -> None:
        self.call("clear_plant_fault", fault, tendon)

    def inject_frame_loss(self, percent: float) -> None:
        self.call("inject_frame_loss", percent)

    def set_silent(self, silent: bool) -> None:
        self.call("set_silent", silent)

    def inject_bus_off(self, duration_s: float = 0.2) -> None:
        self.call("inject_bus_off", duration_s)

    def sim_configuration(self) -> np.ndarray:
        return cast("np.ndarray", self.call("sim_configuration"))

    def sim_tensions(self) -> np.ndarray:
        return cast("np.ndarray", self.call("sim_tensions"))

    def sim_section_lengths(self) -> np.ndarray:
        return cast("np.ndarray", self.call("sim_section_lengths"))

    def sim_free_lengths(self) -> np.ndarray:
        return cast("np.ndarray", self.call("sim_free_lengths"))

    def sim_energy(self) -> float:
        return cast("float", self.call("sim_energy"))

    def sim_contacts(self) -> list[dict[str, Any]]:  # metal14: true contacts, plain dicts
        return cast("list[dict[str, Any]]", self.call("sim_contacts"))

    def sim_clearance(self) -> Any:  # metal14: true minimum clearance (None: no scene)
        return self.call("sim_clearance")

    def sim_state(self) -> tuple[StationState, StationFault]:
        return cast("tuple[StationState, StationFault]", self.call("sim_state"))

    def sim_rejects(self) -> dict[str, int]:
        return cast("dict[str, int]", self.call("sim_rejects"))

    def sim_stats(self) -> dict[str, float]:
        return cast("dict[str, float]", self.call("sim_stats"))

    def sim_frames_per_second(self) -> float:
        return cast("float", self.call("sim_frames_per_second"))

    def sim_bus_load_percent(self) -> float:
        return cast("float", self.call("sim_bus_load_percent"))


def start_station_process(
    config: Config,
    *,
    seed: int = 0,
    calibrated: bool = True,
    rate_hz: float = 500.0,
    channel: str | None = None,
    startup_timeout: float = STARTUP_TIMEOUT_S,
    on_exit: Callable[[str], None] | None = None,
) -> StationProcess:
    """Spawn a StationNode + Plant on a ``ppcm-ipc`` wire; return once it runs.

    ``channel=None``: a socket in a new private directory, removed by ``close()``. A given
    channel (a path, or ``@name`` for an abstract socket) is left to the caller.
    """
    directory = None
    if channel is None:
        directory = tempfile.mkdtemp(prefix="ppcm-station-")
        channel = os.path.join(directory, SOCKET_NAME)
    ctx = multiprocessing.get_context("spawn")
    parent_conn, child_conn = ctx.Pipe(duplex=True)
    proc = ctx.Process(
        target=_child_main,
        args=(config, channel, directory, seed, calibrated, rate_hz, os.getpid(), child_conn),
        name="ppcm-station",
        daemon=True,
    )
    try:
        with _children_allowed():
            proc.start()
        child_conn.close()
        if not parent_conn.poll(startup_timeout):
            raise StationProcessError(f"station process: not ready in {startup_timeout} s")
        msg = parent_conn.recv()
        if isinstance(msg, Failed):
            raise StationProcessError(
                f"station process start-up failed: {type(msg.error).__name__}: {msg.error}\n"
                f"{msg.traceback}"
            ) from msg.error
        if not isinstance(msg, Ready):
            raise StationProcessError(f"station process: unexpected first message {msg!r}")
    except BaseException as exc:
        if proc.is_alive():
            proc.kill()
        if proc.pid is not None:
            proc.join()
        parent_conn.close()
        if directory is not None:
            shutil.rmtree(directory, ignore_errors=True)
        if isinstance(exc, EOFError):
            raise StationProcessError(
                f"station process died during start-up (exit code {proc.exitcode})"
            ) from exc
        raise
    return StationProcess(proc, parent_conn, msg, directory, on_exit)


def open_station_process(
    config: Config,
    *,
    seed: int = 0,
    sim_calibrated: bool = True,
    sim_rate_hz: float = 500.0,
    bitrate: int | None = None,
    notifier: bool = True,
) -> StationHandle:
    """Like ``factory.open_station`` for the simulator, with the station in its own process.

    Returns a ``factory.StationHandle`` whose ``simulator`` is the :class:`StationProcess`;
    its ``close()`` closes the driver, then the station process, then the console's bus.
    """
    from ppcm_gui.devices.can_station import CanDriveStation
    from ppcm_gui.devices.factory import StationHandle

    sim = start_station_process(config, seed=seed, calibrated=sim_calibrated, rate_hz=sim_rate_hz)
    bus = None
    try:
        bus = sim.open_bus(bitrate=bitrate or config.can.bitrate)
        description = f"{INTERFACE}:{sim.channel} (simulator process {sim.pid})"
        station = CanDriveStation(bus, config, description=description, notifier=notifier)
    except BaseException:
        if bus is not None:
            bus.shutdown()
        sim.close()
        raise
    return StationHandle(station, sim, description, [bus])


# --- the child ---------------------------------------------------------------------------


def _child_main(
    config: Config,
    channel: str,
    directory: str | None,
    seed: int,
    calibrated: bool,
    rate_hz: float,
    parent_pid: int,
    conn: Connection,
) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl+C is the console's to handle
    bus = node = None
    try:
        try:
            import can

            from ppcm_gui.devices.sim.plant import Plant
            from ppcm_gui.devices.sim.station_node import StationNode

            bus = can.Bus(interface=INTERFACE, channel=channel, bitrate=config.can.bitrate)
            plant = Plant(config, seed=seed, calibrated=calibrated)
            node = StationNode(bus, plant, config, rate_hz=rate_hz, seed=seed)
            node.start()
        except BaseException as exc:
            send_quiet(conn, Failed(picklable(exc, StationProcessError), traceback.format_exc()))
            return
        conn.send(Ready(os.getpid(), channel, node.rate_hz))
        _serve(node, parent_pid, conn)
    finally:
        if node is not None:
            node.stop()
        stats = node.sim_stats() if node is not None else {}
        if bus is not None:
            bus.shutdown()  # closes the wire (the hub) and removes its socket
        if directory is not None:  # also when orphaned: nobody else will
            shutil.rmtree(directory, ignore_errors=True)
        send_quiet(conn, Stopped(stats))
        conn.close()


def _serve(node: Any, parent_pid: int, conn: Connection) -> None:
    """Answer calls until Stop, the parent's death or the node's."""
    while True:
        try:
            if not conn.poll(_ORPHAN_POLL_S):
                if os.getppid() != parent_pid or not node.running:
                    return
                continue
            msg = conn.recv()
        except (EOFError, OSError):
            return  # the parent is gone
        if isinstance(msg, Stop):
            return
        if isinstance(msg, Call):
            try:
                if msg.name not in STATION_CALLS:
                    raise ValueError(f"station call {msg.name!r}: not allowed")
                reply = Reply(msg.seq, getattr(node, msg.name)(*msg.args, **msg.kwargs))
            except Exception as exc:
                reply = Reply(msg.seq, error=picklable(exc, StationProcessError))
        else:
            reply = Reply(-1, error=StationProcessError(f"unknown request {msg!r}"))
        try:
            conn.send(reply)
        except (OSError, ValueError):
            return


@contextlib.contextmanager
def _children_allowed() -> Iterator[None]:
    """Let a daemonic process (the console's control process is one) start the station.

    multiprocessing refuses children to daemonic processes because they would be orphaned
    when the daemon is ended at exit; this child ends itself when orphaned (pipe EOF,
    re-parenting), so that reason does not hold here. Only the flag is lifted, for the
    duration of ``start()``.
    """
    # BaseProcess._config is private, so typeshed does not declare it
    config = multiprocessing.current_process()._config  # type: ignore[attr-defined]
    daemonic = config.get("daemon")
    if daemonic:
        config["daemon"] = False
    try:
        yield
    finally:
        if daemonic:
            config["daemon"] = daemonic
