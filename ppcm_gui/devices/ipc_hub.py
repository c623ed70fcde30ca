"""The ``ppcm-ipc`` registry: introduces the nodes of a channel to each other.

A joining node gets one ``socketpair`` link to each node already on the channel, handed over
with ``SCM_RIGHTS``; no frame ever passes through the registry (see ``ipc_bus.py``).
``python -m ppcm_gui.devices.ipc_hub PATH`` (or ``... .ipc_bus PATH``) runs one alone.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import logging
import os
import selectors
import socket
import sys
import threading
import time
from collections.abc import Iterator

from ppcm_gui.devices.ipc_wire import (
    CONNECT_TIMEOUT_S,
    HELLO,
    OK,
    PEER,
    _address,
    _recv_fds,
    _send_fd,
    _tune,
)

log = logging.getLogger(__name__)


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
                    elif key.data == "hello" and isinstance(key.fileobj, socket.socket):
                        self._greet(key.fileobj)
                    elif isinstance(key.fileobj, socket.socket):
                        self._member_readable(key.fileobj)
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


def join(
    path: str, create_hub: bool, timeout: float
) -> tuple[socket.socket, list[socket.socket], IpcHub | None]:
    """Join the registry on ``path`` (start one when none listens and ``create_hub``): the
    control connection, one link per node already there, and the registry started, if any."""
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
def _dir_lock(path: str) -> Iterator[None]:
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
