"""``ppcm-ipc`` wire format and socket helpers (see ``ipc_bus.py`` for the transport).

One frame per ``SOCK_SEQPACKET`` packet (the kernel keeps packet boundaries), little-endian
``<dIBB`` = timestamp, arbitration id, flags, dlc; then the data bytes (0-64). Link
descriptors travel between registry and nodes with ``SCM_RIGHTS``.
"""

from __future__ import annotations

import array
import contextlib
import socket
import struct
import sys
from typing import Any

import can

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
SOCKET_BUFFER = 4 << 20  # asked of the kernel per link (clamped to wmem_max unprivileged)
CONNECT_TIMEOUT_S = 5.0
_SO_SNDBUFFORCE = getattr(socket, "SO_SNDBUFFORCE", 32 if sys.platform == "linux" else None)
_SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33 if sys.platform == "linux" else None)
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
