"""``ppcm-ipc``: a python-can interface that joins processes on one machine like one CAN wire.

``can.Bus(interface="ppcm-ipc", channel="/tmp/x/station.sock")`` (registered through the
``can.interface`` entry point in pyproject.toml). Every bus on a channel is a node on the same
wire: a frame sent on one reaches every other, in one order for all of them, and the sender
only when it asked for ``receive_own_messages``. See docs/protocol.md ("Cross-process
transport") for the guarantees and docs/performance.md for measured latency.

Topology: a star. The channel is a unix-domain ``SOCK_SEQPACKET`` socket served by an
:class:`IpcHub` (a broker thread). The first bus opened on a channel with no hub listening
starts one in its own process and owns it: the hub lives until that bus shuts down, then
every other node sees the wire cut (``recv``/``send`` raise ``CanOperationError``). A hub can
also be run on its own (``IpcHub(path)`` or ``python -m ppcm_gui.devices.ipc_bus PATH``).
A channel starting with ``@`` is a Linux abstract socket (no file at all).

Wire format: one frame per packet (the kernel keeps packet boundaries, so a readable
``fileno()`` always means a whole frame, as an asyncio ``can.Notifier`` needs), little-endian
``<dIBB`` = timestamp (``time.time()`` at send, or the message's own with
``preserve_timestamps``), arbitration id, flags, dlc; then the data bytes (0-64).

Guarantees: ordered (one broker serialises the wire), loss-free (unix sockets do not drop; the
hub queues per receiver and, when a receiver falls ``HIGH_WATER`` frames behind, stops reading
from the senders, whose ``send`` then blocks and, past its timeout, raises; a frame is never
dropped silently). A node that disconnects loses only the frames addressed to it.
"""

from __future__ import annotations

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
F_ECHO = 0x80  # set by the hub on the copy it returns to the sender (is_rx False)
_FLAGS_AT = 12  # byte offset of the flags in FRAME
HELLO = b"ppcm-ipc/1"  # client -> hub: HELLO + one option byte; hub -> client: HELLO + b" ok"
_OPT_OWN = 0x01  # the client wants its own frames back
HIGH_WATER = 8192  # frames queued for one receiver before the hub stops reading senders
LOW_WATER = 2048  # ... and resumes below this
SOCKET_BUFFER = 4 << 20  # asked of the kernel per socket (it clamps without privileges)
CONNECT_TIMEOUT_S = 5.0


def _address(channel: str) -> str:
    return "\0" + channel[1:] if channel.startswith("@") else channel


def _tune(sock: socket.socket) -> None:
    """Large kernel buffers: a receiver may lag a burst of thousands of frames."""
    for force, plain in (
        (getattr(socket, "SO_SNDBUFFORCE", None), socket.SO_SNDBUF),
        (getattr(socket, "SO_RCVBUFFORCE", None), socket.SO_RCVBUF),
    ):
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


def decode(packet: bytes, channel: Any = None) -> can.Message:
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
        is_rx=not flags & F_ECHO,
        dlc=dlc,
        data=packet[FRAME.size :],
        channel=channel,
        check=False,
    )


class _Client:
    __slots__ = ("echo", "out", "reading", "registered", "sock", "writing")

    def __init__(self, sock: socket.socket, echo: bool) -> None:
        self.sock = sock
        self.echo = echo
        self.out: collections.deque[bytes] = collections.deque()
        self.reading = True
        self.writing = False
        self.registered = False


class IpcHub:
    """The wire: accepts nodes on ``path`` and relays every frame to every other node.

    One thread, non-blocking sockets, one queue per receiver; never drops a frame of a
    connected receiver (see the module docstring for back-pressure).
    """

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
        self._clients: dict[socket.socket, _Client] = {}
        self._pending: set[socket.socket] = set()  # accepted, greeting not yet read
        self._stop = False
        self._closed = False
        self.frames = 0  # relayed (statistics; read without a lock)
        self.paused = 0  # times the hub stopped reading because a receiver lagged
        self._thread = threading.Thread(target=self._run, name="ppcm-ipc-hub", daemon=True)
        self._thread.start()

    # --- lifecycle -----------------------------------------------------------------------

    def close(self) -> None:
        """Stop relaying, disconnect every node, remove the socket file; idempotent."""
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

    @property
    def nodes(self) -> int:
        return len(self._clients)

    def __enter__(self) -> IpcHub:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- the loop ------------------------------------------------------------------------

    def _run(self) -> None:
        sel = self._sel
        sel.register(self._listener, selectors.EVENT_READ, None)
        sel.register(self._wake_r, selectors.EVENT_READ, None)
        try:
            while not self._stop:
                for key, events in sel.select():
                    if key.fileobj is self._listener:
                        self._accept()
                    elif key.fileobj == self._wake_r:
                        with contextlib.suppress(OSError):
                            os.read(self._wake_r, 64)
                    elif isinstance(key.data, socket.socket):
                        self._greet(key.data)
                    else:
                        client = key.data
                        if client.sock not in self._clients:
                            continue  # dropped earlier in this round
                        if events & selectors.EVENT_WRITE:
                            self._flush(client)
                        if events & selectors.EVENT_READ and client.sock in self._clients:
                            self._read(client)
                self._pace()
        except Exception:  # pragma: no cover - a bug here must still release the nodes
            log.exception("ppcm-ipc hub failed")
        finally:
            for client in list(self._clients.values()):
                self._drop(client)
            for sock in self._pending:
                sock.close()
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
            self._sel.register(sock, selectors.EVENT_READ, sock)  # greeting pending

    def _greet(self, sock: socket.socket) -> None:
        """The node's hello: from now on it is on the wire, and told so before any frame."""
        try:
            hello = sock.recv(64)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            hello = b""
        self._sel.unregister(sock)
        self._pending.discard(sock)
        try:
            if not (len(hello) == len(HELLO) + 1 and hello.startswith(HELLO)):
                raise OSError(f"not a ppcm-ipc node (hello {hello[:16]!r})")
            _tune(sock)
            sock.send(HELLO + b" ok")
        except OSError as exc:
            log.warning("ppcm-ipc hub: refused a connection: %s", exc)
            sock.close()
            return
        client = _Client(sock, echo=bool(hello[-1] & _OPT_OWN))
        self._clients[sock] = client
        self._sel.register(sock, selectors.EVENT_READ, client)
        client.registered = True

    def _read(self, src: _Client) -> None:
        receivers = [c for c in self._clients.values() if c is not src]
        for _ in range(256):  # bounded, so one busy sender cannot starve the others
            try:
                packet = src.sock.recv(MAX_PACKET + 1)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                packet = b""
            if not packet:
                self._drop(src)
                break
            if len(packet) < FRAME.size or len(packet) > MAX_PACKET:
                log.warning("ppcm-ipc hub: dropped a malformed packet (%d bytes)", len(packet))
                continue
            self.frames += 1
            for c in receivers:
                c.out.append(packet)
            if src.echo:
                flags = packet[_FLAGS_AT] | F_ECHO
                src.out.append(packet[:_FLAGS_AT] + bytes((flags,)) + packet[_FLAGS_AT + 1 :])
        for c in list(self._clients.values()):
            if c.out and not c.writing:
                self._flush(c)

    def _flush(self, client: _Client) -> None:
        out, sock = client.out, client.sock
        try:
            while out:
                sock.send(out[0])
                out.popleft()
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            self._drop(client)
            return
        want = bool(out)
        if want != client.writing:
            client.writing = want
            self._update(client)

    def _pace(self) -> None:
        """Back-pressure: read a node only while every *other* node's queue has room."""
        lagging = [c for c in self._clients.values() if len(c.out) >= HIGH_WATER]
        if not lagging and all(c.reading for c in self._clients.values()):
            return
        full = {c for c in self._clients.values() if len(c.out) > LOW_WATER}
        for c in list(self._clients.values()):
            reading = not (full - {c})
            if reading != c.reading:
                if not reading and c.reading:
                    self.paused += 1
                c.reading = reading
                self._update(c)

    def _update(self, client: _Client) -> None:
        events = (selectors.EVENT_READ if client.reading else 0) | (
            selectors.EVENT_WRITE if client.writing else 0
        )
        if events and client.registered:
            self._sel.modify(client.sock, events, client)
        elif events:
            self._sel.register(client.sock, events, client)
            client.registered = True
        elif client.registered:  # selectors refuses an empty mask
            self._sel.unregister(client.sock)
            client.registered = False

    def _drop(self, client: _Client) -> None:
        self._clients.pop(client.sock, None)
        if client.registered:
            with contextlib.suppress(KeyError, ValueError):
                self._sel.unregister(client.sock)
            client.registered = False
        client.out.clear()
        client.sock.close()


class IpcBus(can.BusABC):
    """A node on a ``ppcm-ipc`` channel (see the module docstring).

    :param channel: the socket path (or ``@name`` for an abstract socket).
    :param receive_own_messages: get the frames this bus sends back, in wire order.
    :param preserve_timestamps: send the message's own timestamp instead of ``time.time()``.
    :param create_hub: start a hub in this process when none listens on ``channel``.
    :param connect_timeout: how long to wait for the hub's greeting.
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
        path = os.fspath(channel) if not isinstance(channel, str) else channel
        self._hub: IpcHub | None = None
        self._sock: socket.socket | None = None
        self.preserve_timestamps = bool(preserve_timestamps)
        self.receive_own_messages = bool(receive_own_messages)
        opts = _OPT_OWN if self.receive_own_messages else 0
        try:
            self._sock, self._hub = _open(path, bool(create_hub), opts, float(connect_timeout))
        except OSError as exc:
            raise CanInitializationError(f"ppcm-ipc: cannot join {path!r}: {exc}") from exc
        self._rpoll = select.poll()
        self._rpoll.register(self._sock, select.POLLIN)
        self._wpoll = select.poll()
        self._wpoll.register(self._sock, select.POLLOUT)
        self._send_lock = threading.Lock()
        self.channel = path
        self.channel_info = f"ppcm-ipc {path}" + (" (hub)" if self._hub else "")
        super().__init__(channel=path, can_filters=can_filters, **kwargs)

    @property
    def owns_hub(self) -> bool:
        return self._hub is not None

    def fileno(self) -> int:
        if self._sock is None:
            raise CanOperationError("ppcm-ipc: the bus is shut down")
        return self._sock.fileno()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        sock = self._sock
        if sock is None:
            raise CanOperationError("ppcm-ipc: the bus is shut down")
        try:
            try:
                packet = sock.recv(MAX_PACKET, socket.MSG_DONTWAIT)
            except BlockingIOError:
                if timeout is not None and timeout <= 0:
                    return None, False
                ms = None if timeout is None else max(1, int(timeout * 1000.0 + 0.999))
                if not self._rpoll.poll(ms):
                    return None, False
                try:
                    packet = sock.recv(MAX_PACKET, socket.MSG_DONTWAIT)
                except BlockingIOError:
                    return None, False
        except OSError as exc:
            raise CanOperationError(f"ppcm-ipc: receive failed: {exc}") from exc
        if not packet:
            if self._is_shutdown:
                return None, False
            raise CanOperationError(f"ppcm-ipc: the hub at {self.channel!r} is gone")
        return decode(packet, self.channel), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Put ``msg`` on the wire; blocks while the wire is full, raises past ``timeout``."""
        sock = self._sock
        if sock is None:
            raise CanOperationError("ppcm-ipc: the bus is shut down")
        packet = encode(msg, msg.timestamp if self.preserve_timestamps else time.time())
        deadline = None if timeout is None else time.monotonic() + timeout
        flags = socket.MSG_DONTWAIT | getattr(socket, "MSG_NOSIGNAL", 0)
        with self._send_lock:
            while True:
                try:
                    sock.send(packet, flags)
                    return
                except BlockingIOError:
                    pass
                except OSError as exc:
                    raise CanOperationError(f"ppcm-ipc: send failed: {exc}") from exc
                if deadline is None:
                    ms = None
                else:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        raise CanOperationError(
                            "ppcm-ipc: transmit buffer full (a receiver is not keeping up)"
                        )
                    ms = max(1, int(left * 1000.0 + 0.999))
                self._wpoll.poll(ms)

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        sock, self._sock = self._sock, None
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)  # wakes a thread blocked in recv
            sock.close()
        if self._hub is not None:
            self._hub.close()


def _open(
    path: str, create_hub: bool, opts: int, timeout: float
) -> tuple[socket.socket, IpcHub | None]:
    """Join the hub on ``path``; start one when none listens (and ``create_hub``)."""
    try:
        return _connect(path, opts, timeout), None
    except (FileNotFoundError, ConnectionRefusedError):
        if not create_hub:
            raise
    with _dir_lock(path):  # one process at a time decides who starts the hub
        try:
            return _connect(path, opts, timeout), None
        except (FileNotFoundError, ConnectionRefusedError):
            pass
        if not path.startswith("@"):
            with contextlib.suppress(FileNotFoundError):
                os.unlink(path)  # a stale file: its hub is gone (connect was refused)
        hub = IpcHub(path)
    try:
        return _connect(path, opts, timeout), hub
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


def _connect(path: str, opts: int, timeout: float) -> socket.socket:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    try:
        sock.settimeout(timeout)
        sock.connect(_address(path))
        _tune(sock)
        sock.sendall(HELLO + bytes((opts,)))
        reply = sock.recv(64)  # the hub greets once the node is on the wire
        if reply != HELLO + b" ok":
            raise OSError(errno.EPROTO, f"unexpected greeting {reply[:16]!r}")
        sock.settimeout(None)
        return sock
    except BaseException:
        sock.close()
        raise


def main(argv: list[str] | None = None) -> int:
    """``python -m ppcm_gui.devices.ipc_bus PATH``: run a hub until interrupted."""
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
