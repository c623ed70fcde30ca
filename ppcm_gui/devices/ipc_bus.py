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

import array
import collections
import contextlib
import errno
import fcntl
import logging
import os
import select
import selectors
import socket
import struct
import sys
import threading
import time
from typing import Any

import can
from can import CanInitializationError, CanOperationError

log = logging.getLogger(__name__)

FRAME = struct.Struct("<dIBB")  # timestamp, arbitration id, flags, dlc; data follows
MAX_DATA = 64
MAX_PACKET = FRAME.size + MAX_DATA
F_EXTENDED = 0x01
F_REMOTE = 0x02
F_ERROR = 0x04
F_FD = 0x08
F_BRS = 0x10
F_ESI = 0x20
HELLO = b"ppcm-ipc/2"  # node -> hub: HELLO; hub -> node: PEER (one per link), then HELLO + OK
OK = b" ok"
PEER = b"peer"  # hub -> node, carries one link descriptor (SCM_RIGHTS)
BACKLOG = 8192  # frames a sender queues for one lagging receiver (~1.8 s at 4,500 frames/s)
SOCKET_BUFFER = 4 << 20  # asked of the kernel per link (clamped to wmem_max unprivileged)
CONNECT_TIMEOUT_S = 5.0
_SO_SNDBUFFORCE = getattr(socket, "SO_SNDBUFFORCE", 32 if sys.platform == "linux" else None)
_SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33 if sys.platform == "linux" else None)
_SEND_FLAGS = socket.MSG_DONTWAIT | getattr(socket, "MSG_NOSIGNAL", 0)
_CMSG_FDS = socket.CMSG_SPACE(struct.calcsize("i"))


def _address(channel: str) -> str:
    return "\0" + channel[1:] if channel.startswith("@") else channel


def _tune(sock: socket.socket) -> None:
    """Large kernel buffers (root may force them past wmem_max; else the kernel clamps)."""
    for force, plain in ((_SO_SNDBUFFORCE, socket.SO_SNDBUF), (_SO_RCVBUFFORCE, socket.SO_RCVBUF)):
        try:
            if force is None:
                raise OSError
            sock.setsockopt(socket.SOL_SOCKET, force, SOCKET_BUFFER)
        except OSError:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, plain, SOCKET_BUFFER)


def encode(msg: can.Message, timestamp: float) -> bytes:
    flags = (
        (F_EXTENDED if msg.is_extended_id else 0)
        | (F_REMOTE if msg.is_remote_frame else 0)
        | (F_ERROR if msg.is_error_frame else 0)
        | (F_FD if msg.is_fd else 0)
        | (F_BRS if msg.bitrate_switch else 0)
        | (F_ESI if msg.error_state_indicator else 0)
    )
    data = bytes(msg.data or b"")
    if len(data) > MAX_DATA:
        raise ValueError(f"{len(data)} data bytes: more than a CAN FD frame holds ({MAX_DATA})")
    return FRAME.pack(timestamp, msg.arbitration_id, flags, msg.dlc) + data


def decode(packet: bytes, channel: Any = None, *, is_rx: bool = True) -> can.Message:
    ts, arb_id, flags, dlc = FRAME.unpack_from(packet)
    return can.Message(
        timestamp=ts,
        arbitration_id=arb_id,
        is_extended_id=bool(flags & F_EXTENDED),
        is_remote_frame=bool(flags & F_REMOTE),
        is_error_frame=bool(flags & F_ERROR),
        is_fd=bool(flags & F_FD),
        bitrate_switch=bool(flags & F_BRS),
        error_state_indicator=bool(flags & F_ESI),
        is_rx=is_rx,
        dlc=dlc,
        data=packet[FRAME.size :],
        channel=channel,
        check=False,
    )


def _send_fd(sock: socket.socket, tag: bytes, fd: int) -> None:
    sock.sendmsg([tag], [(socket.SOL_SOCKET, socket.SCM_RIGHTS, array.array("i", [fd]))])


def _recv_fds(sock: socket.socket, flags: int = 0) -> tuple[bytes, list[int]]:
    data, ancdata, _, _ = sock.recvmsg(64, _CMSG_FDS * 4, flags)
    fds: list[int] = []
    for level, kind, payload in ancdata:
        if level == socket.SOL_SOCKET and kind == socket.SCM_RIGHTS:
            arr = array.array("i")
            arr.frombytes(payload[: len(payload) - len(payload) % arr.itemsize])
            fds.extend(arr)
    return data, fds


# --- the registry ------------------------------------------------------------------------


class IpcHub:
    """Introduces the nodes of a channel to each other; no frame passes through it."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = os.fspath(path)
        self._listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            self._listener.bind(_address(self.path))
            self._listener.listen(64)
            self._listener.setblocking(False)
        except BaseException:
            self._listener.close()
            raise
        self._inode = None if self.path.startswith("@") else os.stat(self.path).st_ino
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        self._sel = selectors.DefaultSelector()
        self._members: list[socket.socket] = []  # control connections, in joining order
        self._pending: set[socket.socket] = set()  # accepted, hello not yet read
        self._stop = False
        self._closed = False
        self.joined = 0  # nodes introduced so far (statistics)
        self._thread = threading.Thread(target=self._run, name="ppcm-ipc-hub", daemon=True)
        self._thread.start()

    @property
    def nodes(self) -> int:
        return len(self._members)

    def close(self) -> None:
        """Stop introducing nodes and remove the socket file; idempotent. Links stay up."""
        if self._closed:
            return
        self._closed = True
        self._stop = True
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        if self._inode is not None:  # only our own file, not one a later hub bound
            with contextlib.suppress(OSError):
                if os.stat(self.path).st_ino == self._inode:
                    os.unlink(self.path)
        os.close(self._wake_r)
        os.close(self._wake_w)

    def __enter__(self) -> IpcHub:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _run(self) -> None:
        sel = self._sel
        sel.register(self._listener, selectors.EVENT_READ, "listen")
        sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        try:
            while not self._stop:
                for key, _ in sel.select():
                    if key.data == "listen":
                        self._accept()
                    elif key.data == "wake":
                        with contextlib.suppress(OSError):
                            os.read(self._wake_r, 64)
                    elif key.data == "hello":
                        self._greet(key.fileobj)  # type: ignore[arg-type]
                    else:
                        self._member_readable(key.fileobj)  # type: ignore[arg-type]
        except Exception:  # pragma: no cover - a bug here must still release the sockets
            log.exception("ppcm-ipc hub failed")
        finally:
            for sock in [*self._members, *self._pending]:
                sock.close()
            self._members.clear()
            sel.close()
            self._listener.close()

    def _accept(self) -> None:
        while True:
            try:
                sock, _ = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # e.g. EMFILE: leave it in the backlog
                log.warning("ppcm-ipc hub: accept failed: %s", exc)
                return
            sock.setblocking(False)
            self._pending.add(sock)
            self._sel.register(sock, selectors.EVENT_READ, "hello")

    def _greet(self, sock: socket.socket) -> None:
        """Link the new node to every member, then tell it it is on the wire."""
        try:
            hello = sock.recv(64)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            hello = b""
        self._sel.unregister(sock)
        self._pending.discard(sock)
        if hello != HELLO:
            if hello:
                log.warning("ppcm-ipc hub: refused a node (hello %r)", hello[:16])
            sock.close()
            return
        links: list[socket.socket] = []
        try:
            for member in list(self._members):
                a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
                try:
                    _tune(a)
                    _tune(b)
                    try:
                        _send_fd(member, PEER, b.fileno())
                    except OSError as exc:  # not reading its control link: take it off
                        log.warning("ppcm-ipc hub: dropped an unresponsive node: %s", exc)
                        self._remove(member)
                        a.close()
                        continue
                finally:
                    b.close()
                links.append(a)
            sock.setblocking(True)
            sock.settimeout(CONNECT_TIMEOUT_S)
            for a in links:
                _send_fd(sock, PEER, a.fileno())
            sock.send(HELLO + OK)
            sock.setblocking(False)
        except OSError as exc:
            log.warning("ppcm-ipc hub: a node left while joining: %s", exc)
            sock.close()
            return
        finally:
            for a in links:
                a.close()
        self._members.append(sock)
        self._sel.register(sock, selectors.EVENT_READ, "member")
        self.joined += 1

    def _member_readable(self, sock: socket.socket) -> None:
        try:
            data = sock.recv(64)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:  # the node left
            self._remove(sock)

    def _remove(self, sock: socket.socket) -> None:
        if sock in self._members:
            self._members.remove(sock)
            with contextlib.suppress(KeyError, ValueError):
                self._sel.unregister(sock)
        sock.close()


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
        self._hub: IpcHub | None = None
        wake_r, self._wake_w = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._add(wake_r, _WAKE)
        try:
            ctrl, peers, self._hub = _open(path, bool(create_hub), float(connect_timeout))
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
            self._rr += 1
            k = self._rr % len(events)
            for fd, ev in events[k:] + events[:k]:  # fair among the links ready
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
                self._service_control()  # a node that has joined must get this frame
                targets = [lk for lk in self._links.values() if lk.kind in (_PEER, _OWN_TX)]
                for link in targets:
                    if link.backlog:
                        self._flush(link)
                full = [lk for lk in targets if len(lk.backlog) >= BACKLOG]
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

    def _live(self, link: _Link) -> bool:
        """Still in the table (by identity: a closed link's fd number may be reused)."""
        return self._links.get(link.fd) is link

    def _drop(self, link: _Link) -> None:
        if not self._live(link):
            return
        del self._links[link.fd]
        with contextlib.suppress(OSError, ValueError):
            self._ep.unregister(link.fd)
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


def _open(
    path: str, create_hub: bool, timeout: float
) -> tuple[socket.socket, list[socket.socket], IpcHub | None]:
    """Join the registry on ``path``; start one when none listens (and ``create_hub``)."""
    try:
        return (*_connect(path, timeout), None)
    except (FileNotFoundError, ConnectionRefusedError):
        if not create_hub:
            raise
    with _dir_lock(path):  # one process at a time decides who starts the registry
        try:
            return (*_connect(path, timeout), None)
        except (FileNotFoundError, ConnectionRefusedError):
            pass
        if not path.startswith("@"):
            with contextlib.suppress(FileNotFoundError):
                os.unlink(path)  # a stale file: its registry is gone (connect was refused)
        hub = IpcHub(path)
    try:
        return (*_connect(path, timeout), hub)
    except BaseException:
        hub.close()
        raise


@contextlib.contextmanager
def _dir_lock(path: str):
    if path.startswith("@"):
        yield
        return
    fd = os.open(os.path.dirname(os.path.abspath(path)), os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def _connect(path: str, timeout: float) -> tuple[socket.socket, list[socket.socket]]:
    """The control connection and one link per node already on the wire."""
    ctrl = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    peers: list[socket.socket] = []
    try:
        ctrl.settimeout(timeout)
        ctrl.connect(_address(path))
        ctrl.sendall(HELLO)
        while True:
            data, fds = _recv_fds(ctrl)
            socks = [socket.socket(fileno=fd) for fd in fds]
            if data == PEER:
                peers.extend(socks)
                continue
            for s in socks:
                s.close()
            if data == HELLO + OK:
                return ctrl, peers
            raise OSError(errno.EPROTO, f"unexpected answer {data[:16]!r} from the registry")
    except BaseException:
        for s in peers:
            s.close()
        ctrl.close()
        raise


def main(argv: list[str] | None = None) -> int:
    """``python -m ppcm_gui.devices.ipc_bus PATH``: run a registry until interrupted."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m ppcm_gui.devices.ipc_bus SOCKET_PATH|@NAME", file=sys.stderr)
        return 2
    hub = IpcHub(args[0])
    print(f"ppcm-ipc hub on {hub.path}", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        hub.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
