"""``ppcm-ipc``: a python-can interface that joins processes on one machine like one CAN wire.

``can.Bus(interface="ppcm-ipc", channel="/tmp/x/station.sock")`` (registered through the
``can.interface`` entry point in pyproject.toml). Every bus on a channel is a node on the same
wire: a frame sent on one reaches every other node, and the sender only when it asked for
``receive_own_messages``. See docs/protocol.md ("Cross-process transport") for the guarantees
and docs/performance.md for the measured latency.

Topology: a full mesh of direct links, set up by a registry. The channel is a unix-domain
``SOCK_SEQPACKET`` socket served by an :class:`IpcHub` (a thread that only introduces nodes;
no frame passes through it). A joining node gets one ``socketpair`` link to each node already
there, handed over with ``SCM_RIGHTS``; a frame goes straight from the sender's process to each
receiver's, in one kernel hop (a relaying hub costs a second wake-up, and under CPU load that
hop was the slowest part: docs/performance.md). The first bus opened on a channel with no
registry listening starts one in its own process; when that bus shuts down no new node can
join, but the links already made keep working. A hub can also run on its own (``IpcHub(path)``
or ``python -m ppcm_gui.devices.ipc_bus PATH``). A channel starting with ``@`` is a Linux
abstract socket (no file at all).

Wire format: one frame per packet (the kernel keeps packet boundaries), little-endian
``<dIBB`` = timestamp (``time.time()`` at send, or the message's own with
``preserve_timestamps``), arbitration id, flags, dlc; then the data bytes (0-64).
``fileno()`` is an epoll descriptor that is readable while a frame (or link news) waits, so an
asyncio ``can.Notifier`` works too.

Guarantees: every frame of one sender reaches every other node in the order sent; the frames
of two senders may interleave differently at two receivers (as on python-can's ``virtual``
bus). Loss-free: unix sockets never drop; when a receiver lags, the sender queues up to
``BACKLOG`` frames for it (a flusher thread, alive only meanwhile, sends them as the receiver
makes room), past that ``send`` blocks and, past its timeout, raises, and then no node got the
frame. A node that leaves (or dies) is
simply gone, as on a real wire: the others carry on and stop hearing it.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import os
import select
import socket
import sys
import threading
import time
from typing import Any

import can
from can import CanInitializationError, CanOperationError

from ppcm_gui.devices.ipc_hub import IpcHub, join, main
from ppcm_gui.devices.ipc_wire import (
    CONNECT_TIMEOUT_S,
    F_BRS,
    F_ERROR,
    F_ESI,
    F_EXTENDED,
    F_FD,
    F_REMOTE,
    FRAME,
    MAX_DATA,
    MAX_PACKET,
    PEER,
    SOCKET_BUFFER,
    _recv_fds,
    _tune,
    decode,
    encode,
)

__all__ = [  # the wire format and the registry stay importable from here
    "FRAME",
    "F_BRS",
    "F_ERROR",
    "F_ESI",
    "F_EXTENDED",
    "F_FD",
    "F_REMOTE",
    "MAX_DATA",
    "SOCKET_BUFFER",
    "IpcBus",
    "IpcHub",
    "decode",
    "encode",
    "main",
]

log = logging.getLogger(__name__)

BACKLOG = 8192  # frames a sender queues for one lagging receiver (~1.8 s at 4,500 frames/s)
_SEND_FLAGS = socket.MSG_DONTWAIT | getattr(socket, "MSG_NOSIGNAL", 0)


# --- a node ------------------------------------------------------------------------------

_PEER, _OWN_TX, _OWN_RX, _CTRL, _WAKE = range(5)


class _Link:
    __slots__ = ("backlog", "fd", "kind", "sock")

    def __init__(self, sock: socket.socket, kind: int) -> None:
        self.sock = sock
        self.fd = sock.fileno()
        self.kind = kind
        self.backlog: collections.deque[bytes] = collections.deque()


class IpcBus(can.BusABC):
    """A node on a ``ppcm-ipc`` channel (see the module docstring).

    :param channel: the socket path (or ``@name`` for an abstract socket).
    :param receive_own_messages: also receive the frames this bus sends (``is_rx`` False).
    :param preserve_timestamps: send the message's own timestamp instead of ``time.time()``.
    :param create_hub: start a registry in this process when none listens on ``channel``.
    :param connect_timeout: how long to wait for the registry to link this node.
    """

    def __init__(
        self,
        channel: Any,
        can_filters: can.typechecking.CanFilters | None = None,
        receive_own_messages: bool = False,
        preserve_timestamps: bool = False,
        create_hub: bool = True,
        connect_timeout: float = CONNECT_TIMEOUT_S,
        **kwargs: Any,
    ) -> None:
        if channel is None or not str(channel):
            raise CanInitializationError("ppcm-ipc needs a channel: a socket path or @name")
        path = channel if isinstance(channel, str) else os.fspath(channel)
        self.preserve_timestamps = bool(preserve_timestamps)
        self.receive_own_messages = bool(receive_own_messages)
        self._lock = threading.RLock()  # the link table (short holds only)
        self._send_lock = threading.Lock()  # one send at a time
        self._links: dict[int, _Link] = {}
        self._closed = False
        self._in_recv = 0  # threads inside _recv_internal (shutdown waits for them)
        self._rr = 0
        self._flusher: threading.Thread | None = None  # runs only while a backlog waits
        self._ep = select.epoll()
        self._ctrl_poll = select.poll()  # readable: the registry has news (checked per send)
        self._targets: tuple[_Link, ...] = ()  # the links a sent frame goes to
        self._hub: IpcHub | None = None
        wake_r, self._wake_w = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._add(wake_r, _WAKE)
        try:
            ctrl, peers, self._hub = join(path, bool(create_hub), float(connect_timeout))
        except OSError as exc:
            self._teardown()
            raise CanInitializationError(f"ppcm-ipc: cannot join {path!r}: {exc}") from exc
        self._add(ctrl, _CTRL)
        for sock in peers:
            self._add(sock, _PEER)
        if self.receive_own_messages:
            own_tx, own_rx = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
            _tune(own_tx)
            self._add(own_tx, _OWN_TX)
            self._add(own_rx, _OWN_RX)
        self.channel = path
        self.channel_info = f"ppcm-ipc {path}" + (" (hub)" if self._hub else "")
        super().__init__(channel=path, can_filters=can_filters, **kwargs)

    @property
    def owns_hub(self) -> bool:
        return self._hub is not None

    @property
    def peers(self) -> int:
        """Other nodes this bus is linked to now."""
        with self._lock:
            return sum(1 for link in self._links.values() if link.kind == _PEER)

    def backlog(self) -> int:
        """Frames queued here for the most lagging receiver (0 when every node keeps up)."""
        with self._lock:
            return max((len(lk.backlog) for lk in self._links.values()), default=0)

    def fileno(self) -> int:
        if self._closed:
            raise CanOperationError("ppcm-ipc: the bus is shut down")
        return self._ep.fileno()

    # --- receiving -----------------------------------------------------------------------

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self._in_recv += 1  # (a race on this count only shortens shutdown's grace wait)
        try:
            return self._receive(timeout)
        finally:
            self._in_recv -= 1

    def _receive(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = None if timeout is None else time.monotonic() + max(0.0, timeout)
        while True:
            if self._closed:
                raise CanOperationError("ppcm-ipc: the bus is shut down")
            left = -1.0 if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                events = self._ep.poll(left)
            except (OSError, ValueError) as exc:
                if self._closed:
                    return None, False
                raise CanOperationError(f"ppcm-ipc: receive failed: {exc}") from exc
            if not events:
                return None, False
            if len(events) > 1:  # fair among the links ready
                self._rr += 1
                k = self._rr % len(events)
                events = events[k:] + events[:k]
            for fd, ev in events:
                link = self._links.get(fd)
                if link is None:
                    continue
                if link.kind == _WAKE:
                    return None, False  # shutdown() from another thread
                if link.kind == _CTRL:
                    with self._lock:
                        self._service_control()
                    continue
                if not ev & (select.EPOLLIN | select.EPOLLHUP | select.EPOLLERR):
                    continue
                try:
                    packet = link.sock.recv(MAX_PACKET, socket.MSG_DONTWAIT)
                except (BlockingIOError, InterruptedError):
                    continue
                except OSError:
                    packet = b""
                if not packet:  # that node left the wire
                    with self._lock:
                        self._drop(link)
                    continue
                return decode(packet, self.channel, is_rx=link.kind != _OWN_RX), False
            if deadline is not None and time.monotonic() >= deadline:
                return None, False

    # --- sending -------------------------------------------------------------------------

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Put ``msg`` on the wire: to every other node, or (past ``timeout``) to none."""
        packet = encode(msg, msg.timestamp if self.preserve_timestamps else time.time())
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._send_lock:  # one sender at a time; the link table only in short holds
            with self._lock:
                if self._closed:
                    raise CanOperationError("ppcm-ipc: the bus is shut down")
                if self._ctrl_poll.poll(0):  # a node that has joined must get this frame
                    self._service_control()
                targets = self._targets
                full = []
                for link in targets:
                    if link.backlog:
                        self._flush(link)
                        if len(link.backlog) >= BACKLOG:
                            full.append(link)
            while full:  # all or nothing: wait (without the table lock) until all have room
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    raise CanOperationError(
                        f"ppcm-ipc: transmit buffer full ({len(full)} node(s) not reading; "
                        "the frame was not sent)"
                    )
                poller = select.poll()
                for link in full:
                    poller.register(link.fd, select.POLLOUT)
                wait_ms = 100 if left is None else max(1, min(100, int(left * 1000.0 + 0.999)))
                poller.poll(wait_ms)  # bounded, so a shutdown meanwhile is seen
                with self._lock:
                    if self._closed:
                        raise CanOperationError("ppcm-ipc: the bus is shut down")
                    for link in full:
                        if self._live(link):
                            self._flush(link)
                    full = [lk for lk in full if self._live(lk) and len(lk.backlog) >= BACKLOG]
            with self._lock:
                for link in targets:
                    if not self._live(link):
                        continue
                    if not link.backlog:
                        try:
                            link.sock.send(packet, _SEND_FLAGS)
                            continue
                        except (BlockingIOError, InterruptedError):
                            pass
                        except OSError:  # that node left the wire
                            self._drop(link)
                            continue
                    link.backlog.append(packet)
                    if self._flusher is None:
                        self._flusher = threading.Thread(
                            target=self._flush_backlogs, name="ppcm-ipc-flush", daemon=True
                        )
                        self._flusher.start()

    def _flush(self, link: _Link) -> None:
        """Send what is queued for a lagging node, as far as it takes it (lock held)."""
        q = link.backlog
        try:
            while q:
                link.sock.send(q[0], _SEND_FLAGS)
                q.popleft()
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._drop(link)

    def _flush_backlogs(self) -> None:
        """Thread, only while some backlog waits: sends it as the receivers make room."""
        while True:
            with self._lock:
                waiting = [lk for lk in self._links.values() if lk.backlog]
                if self._closed or not waiting:
                    self._flusher = None
                    return
            poller = select.poll()
            for link in waiting:
                poller.register(link.fd, select.POLLOUT)
            with contextlib.suppress(OSError, ValueError):
                poller.poll(100)  # bounded, so a shutdown meanwhile is seen
            with self._lock:
                for link in waiting:
                    if self._live(link):
                        self._flush(link)

    # --- the link table (lock held) ------------------------------------------------------

    def _add(self, sock: socket.socket, kind: int) -> None:
        sock.setblocking(False)
        link = _Link(sock, kind)
        self._links[link.fd] = link
        if kind != _OWN_TX:
            self._ep.register(link.fd, select.EPOLLIN)
        if kind == _CTRL:
            self._ctrl_poll.register(link.fd, select.POLLIN)
        self._retarget()

    def _retarget(self) -> None:
        self._targets = tuple(lk for lk in self._links.values() if lk.kind in (_PEER, _OWN_TX))

    def _live(self, link: _Link) -> bool:
        """Still in the table (by identity: a closed link's fd number may be reused)."""
        return self._links.get(link.fd) is link

    def _drop(self, link: _Link) -> None:
        if not self._live(link):
            return
        del self._links[link.fd]
        with contextlib.suppress(OSError, ValueError):
            self._ep.unregister(link.fd)
        if link.kind == _CTRL:
            with contextlib.suppress(OSError, ValueError, KeyError):
                self._ctrl_poll.unregister(link.fd)
        self._retarget()
        link.backlog.clear()
        link.sock.close()

    def _service_control(self) -> None:
        """New links from the registry; its end means only that no one else can join."""
        ctrl = next((lk for lk in self._links.values() if lk.kind == _CTRL), None)
        while ctrl is not None:
            try:
                data, fds = _recv_fds(ctrl.sock, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                data, fds = b"", []
            if not data:
                self._drop(ctrl)
                return
            for fd in fds:
                sock = socket.socket(fileno=fd)
                if data == PEER:
                    self._add(sock, _PEER)
                else:
                    sock.close()

    # --- lifecycle -----------------------------------------------------------------------

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        with self._lock:
            self._closed = True
            with contextlib.suppress(OSError):
                self._wake_w.send(b"x")  # a thread blocked in recv returns ...
        deadline = time.monotonic() + 1.0
        while self._in_recv > 0 and time.monotonic() < deadline:
            time.sleep(0.001)  # ... before its epoll set is closed under it
        flusher = self._flusher
        if flusher is not None:
            flusher.join(1.0)
        with self._lock:
            self._teardown()

    def _teardown(self) -> None:
        for link in list(self._links.values()):
            self._drop(link)
        self._wake_w.close()
        self._ep.close()
        if self._hub is not None:
            self._hub.close()


if __name__ == "__main__":
    sys.exit(main())
