"""What both child processes (control, simulator station) need on their pipes.

An exception raised in a child must reach the parent even when it cannot be pickled (it holds
a socket, a lock, a C object): it then travels as the given error type with its text. A send on
a pipe whose other end is gone is not an error for a process that is shutting down.
"""

from __future__ import annotations

import contextlib
import pickle
from multiprocessing.connection import Connection


def picklable(exc: BaseException, fallback: type[Exception]) -> BaseException:
    """``exc`` itself if it survives pickling, else ``fallback`` carrying its type and text."""
    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:
        return fallback(f"{type(exc).__name__}: {exc}")


def send_quiet(conn: Connection, msg: object) -> None:
    """Send, ignoring a pipe already closed at the other end (the peer is gone)."""
    with contextlib.suppress(OSError, ValueError):
        conn.send(msg)
