"""The ``ppcm-ipc`` interface: the back-to-back contract of any python-can bus, plus its own.

The contract tests run on python-can's ``virtual`` bus too, so they state python-can's
behaviour and not this plugin's. No test measures time: waits are on conditions, timeouts are
only upper bounds for something that must happen.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import os
import shutil
import socket
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Iterator

import can
import pytest

from ppcm_gui.devices import ipc_bus, ipc_wire
from ppcm_gui.devices.ipc_bus import IpcBus, IpcHub


@pytest.fixture
def short_dir() -> Iterator[str]:
    """A short directory (a unix socket path has at most 107 bytes)."""
    d = tempfile.mkdtemp(prefix="ppcm-ipc-")
    yield d
    shutil.rmtree(d, ignore_errors=True)


@pytest.fixture(params=["virtual", "ppcm-ipc"])
def wire(request, short_dir) -> Iterator[Callable[..., can.BusABC]]:
    """``wire(**kw)`` opens one more node on one channel of the interface under test."""
    iface = request.param
    channel = (
        os.path.join(short_dir, "wire.sock") if iface == "ppcm-ipc" else f"t-{uuid.uuid4().hex}"
    )
    buses: list[can.BusABC] = []

    def node(**kw) -> can.BusABC:
        bus = can.Bus(interface=iface, channel=channel, **kw)
        buses.append(bus)
        return bus

    node.interface = iface  # type: ignore[attr-defined]
    yield node
    for bus in reversed(buses):  # the hub's owner (the first) last
        bus.shutdown()


def _wait(cond: Callable[[], bool], timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError("condition not reached")
        time.sleep(0.001)


FRAMES = [
    can.Message(arbitration_id=0x123, data=b"\x01\x02\x03", is_extended_id=False),
    can.Message(arbitration_id=0x1ABCDEF0, data=bytes(range(8)), is_extended_id=True),
    can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False),
    can.Message(arbitration_id=0x55, is_extended_id=False, is_remote_frame=True, dlc=6),
    can.Message(arbitration_id=0x0, is_error_frame=True, data=b"\x00" * 8),
    can.Message(
        arbitration_id=0x321,
        is_extended_id=False,
        is_fd=True,
        bitrate_switch=True,
        error_state_indicator=True,
        data=bytes(range(64)),
    ),
]


def _same_frame(a: can.Message, b: can.Message) -> None:
    assert (a.arbitration_id, bytes(a.data), a.dlc) == (b.arbitration_id, bytes(b.data), b.dlc)
    assert (a.is_extended_id, a.is_remote_frame, a.is_error_frame) == (
        b.is_extended_id,
        b.is_remote_frame,
        b.is_error_frame,
    )
    assert (a.is_fd, a.bitrate_switch, a.error_state_indicator) == (
        b.is_fd,
        b.bitrate_switch,
        b.error_state_indicator,
    )


# --- the contract (virtual and ppcm-ipc) -------------------------------------------------


def test_a_frame_arrives_whole_with_a_timestamp_of_its_send(wire) -> None:
    a, b = wire(), wire()
    for sent in FRAMES:
        before = time.time()
        a.send(sent)
        after = time.time()
        got = b.recv(5.0)
        assert got is not None
        _same_frame(got, sent)
        assert got.is_rx
        assert before <= got.timestamp <= after
    assert b.recv(0) is None


def test_frames_arrive_in_the_order_sent(wire) -> None:
    a, b = wire(), wire()
    n = 3000
    for i in range(n):
        a.send(can.Message(arbitration_id=i % 0x800, data=i.to_bytes(4, "little")))
    got = [b.recv(5.0) for _ in range(n)]
    assert [int.from_bytes(m.data, "little") for m in got] == list(range(n))
    assert b.recv(0) is None


def test_recv_timeout_semantics(wire) -> None:
    a, b = wire(), wire()
    assert b.recv(0) is None  # non-blocking poll, nothing there
    assert b.recv(0.01) is None  # timeout without a frame: None, no exception
    a.send(FRAMES[0])
    _wait(lambda: (m := b.recv(0)) is not None and m.arbitration_id == 0x123)
    # recv(None) blocks until a frame comes
    got: list[can.Message] = []
    t = threading.Thread(target=lambda: got.append(b.recv(None)))
    t.start()
    a.send(FRAMES[1])
    t.join(10.0)
    assert not t.is_alive()
    assert got[0].arbitration_id == FRAMES[1].arbitration_id


def test_every_node_hears_every_other_but_not_itself(wire) -> None:
    nodes = [wire() for _ in range(3)]
    echo = wire(receive_own_messages=True)
    nodes.append(echo)
    for k, sender in enumerate(nodes):
        sender.send(can.Message(arbitration_id=0x100 + k, data=bytes([k])))
    for j, receiver in enumerate(nodes):
        ids = []
        while (m := receiver.recv(0.2 if len(ids) < 4 else 0)) is not None:
            ids.append((m.arbitration_id, m.is_rx))
        expected = [(0x100 + k, True) for k in range(4) if k != j]
        if receiver is echo:
            expected = [(0x100 + k, k != j) for k in range(4)]
        assert sorted(ids) == sorted(expected)


def test_concurrent_senders_each_arrive_in_order_everywhere(wire) -> None:
    """Two senders interleaving: every receiver gets all frames, each sender's in order.

    (How the two interleave may differ per receiver, on ``virtual`` as on ``ppcm-ipc``.)
    """
    s1, s2, r1, r2 = wire(), wire(), wire(), wire()
    n = 500

    def blast(bus, base):
        for i in range(n):
            bus.send(can.Message(arbitration_id=base, data=i.to_bytes(2, "little")))

    threads = [threading.Thread(target=blast, args=(s, b)) for s, b in ((s1, 1), (s2, 2))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30.0)
    for r in (r1, r2):
        got = [r.recv(5.0) for _ in range(2 * n)]
        for base in (1, 2):
            mine = [int.from_bytes(m.data, "little") for m in got if m.arbitration_id == base]
            assert mine == list(range(n))
        assert r.recv(0) is None


def test_filters_apply(wire) -> None:
    a = wire()
    b = wire(can_filters=[{"can_id": 0x200, "can_mask": 0x7F0, "extended": False}])
    for i in (0x100, 0x205, 0x300, 0x20F):
        a.send(can.Message(arbitration_id=i, is_extended_id=False))
    got = [b.recv(2.0).arbitration_id for _ in range(2)]
    assert got == [0x205, 0x20F]
    assert b.recv(0.01) is None


def test_works_with_a_threaded_notifier(wire) -> None:
    a, b = wire(), wire()
    reader = can.BufferedReader()
    notifier = can.Notifier(b, [reader], timeout=0.01)
    try:
        for i in range(200):
            a.send(can.Message(arbitration_id=i, data=bytes([i & 0xFF])))
        got: list[can.Message] = []

        def all_in() -> bool:
            while (m := reader.get_message(0)) is not None:
                got.append(m)
            return len(got) == 200

        _wait(all_in)
    finally:
        notifier.stop()
    assert [m.arbitration_id for m in got] == list(range(200))


def test_shutdown_is_idempotent_and_final(wire) -> None:
    a, b = wire(), wire()
    b.shutdown()
    b.shutdown()
    with pytest.raises(can.CanOperationError):
        b.recv(0)
    with pytest.raises(can.CanOperationError):
        b.send(FRAMES[0])
    a.send(FRAMES[0])  # the others carry on without it
    c = wire()
    a.send(FRAMES[1])
    assert c.recv(5.0).arbitration_id == FRAMES[1].arbitration_id


# --- ppcm-ipc only -----------------------------------------------------------------------


@pytest.fixture
def path(short_dir) -> str:
    return os.path.join(short_dir, "w.sock")


@pytest.fixture
def small_buffers(monkeypatch) -> None:
    """Small kernel buffers and backlog, so a full wire takes few frames to reach."""
    monkeypatch.setattr(ipc_wire, "SOCKET_BUFFER", 32 << 10)  # the registry tunes the links
    monkeypatch.setattr(ipc_bus, "BACKLOG", 300)


def test_the_entry_point_opens_it(path) -> None:
    with can.Bus(interface="ppcm-ipc", channel=path) as bus:
        assert isinstance(bus, IpcBus)
        assert bus.owns_hub
        assert os.path.exists(path)
        with can.Bus(interface="ppcm-ipc", channel=path) as other:
            assert not other.owns_hub
    assert not os.path.exists(path)  # the owner removed its socket


def test_asyncio_notifier_uses_fileno(path) -> None:
    """fileno() is readable exactly while a whole frame waits (one frame per packet)."""

    async def main() -> list[int]:
        got: list[int] = []
        done = asyncio.Event()
        with IpcBus(path) as a, IpcBus(path) as b:

            def on_msg(m: can.Message) -> None:
                got.append(m.arbitration_id)
                if len(got) == 100:
                    done.set()

            notifier = can.Notifier(b, [on_msg], loop=asyncio.get_running_loop())
            try:
                assert notifier._readers == [b.fileno()]  # the fd path, not a thread
                for i in range(100):
                    a.send(can.Message(arbitration_id=i))
                await asyncio.wait_for(done.wait(), 10.0)
            finally:
                notifier.stop()
        return got

    assert asyncio.run(main()) == list(range(100))


def test_back_pressure_blocks_the_sender_and_loses_nothing(path, small_buffers) -> None:
    """A receiver that does not read: the sender queues, then its send() blocks; no loss."""
    n = 5_000  # well beyond the sender's backlog plus the kernel buffers
    with IpcBus(path) as a, IpcBus(path) as b:
        sent = [0]

        def blast() -> None:
            for i in range(n):
                a.send(can.Message(arbitration_id=1, data=i.to_bytes(4, "little")))
                sent[0] += 1

        t = threading.Thread(target=blast, daemon=True)
        t.start()
        _wait(lambda: a.backlog() >= ipc_bus.BACKLOG)  # the receiver's link is full
        assert t.is_alive() and sent[0] < n
        got = [int.from_bytes(b.recv(10.0).data, "little") for _ in range(n)]
        t.join(10.0)
        assert got == list(range(n))
        assert b.recv(0) is None
        assert a.backlog() == 0


def test_the_backlog_drains_by_itself(path, small_buffers) -> None:
    """Frames queued for a lagging node go out without any further call on the sender."""
    with IpcBus(path) as a, IpcBus(path) as b:
        i = 0
        while a.backlog() < 100:  # fill the kernel buffers until the sender must queue
            a.send(can.Message(arbitration_id=3, data=i.to_bytes(4, "little")))
            i += 1
        got = [int.from_bytes(b.recv(10.0).data, "little") for _ in range(i)]
        assert got == list(range(i))
        _wait(lambda: a.backlog() == 0 and a._flusher is None)  # and the flusher is gone


def test_a_send_that_cannot_complete_raises_and_every_accepted_frame_arrives(
    path, small_buffers
) -> None:
    with IpcBus(path) as a, IpcBus(path) as b:
        accepted = 0
        with pytest.raises(can.CanOperationError, match="buffer full"):
            for i in range(1_000_000):
                a.send(can.Message(arbitration_id=2, data=i.to_bytes(4, "little")), timeout=0.05)
                accepted += 1
        assert accepted >= ipc_bus.BACKLOG
        got = [int.from_bytes(b.recv(10.0).data, "little") for _ in range(accepted)]
        assert got == list(range(accepted))
        assert b.recv(0.05) is None  # and the refused frame never arrives


def test_a_stale_socket_file_is_replaced(path) -> None:
    stale = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    stale.bind(path)
    stale.close()  # the file stays, nobody listens: a crashed hub
    with IpcBus(path) as a, IpcBus(path) as b:
        assert a.owns_hub
        a.send(FRAMES[0])
        assert b.recv(5.0).arbitration_id == FRAMES[0].arbitration_id


def test_without_create_hub_a_missing_hub_is_an_error(path) -> None:
    with pytest.raises(can.CanInitializationError):
        IpcBus(path, create_hub=False)


def test_a_node_that_leaves_is_just_gone(path) -> None:
    """Like a real wire: the others carry on, also when the registry's owner leaves."""
    owner, b, c = IpcBus(path), IpcBus(path), IpcBus(path)
    try:
        owner.send(FRAMES[0])
        assert b.recv(5.0) is not None and c.recv(5.0) is not None
        owner.shutdown()
        assert not os.path.exists(path)  # nobody new can join this wire ...
        with pytest.raises(can.CanInitializationError):
            IpcBus(path, create_hub=False)
        b.send(FRAMES[1])  # ... but the links made stay up
        assert c.recv(5.0).arbitration_id == FRAMES[1].arbitration_id
        _wait(lambda: (b.recv(0), b.peers == 1)[1])  # b notices the owner's link is closed
        c.shutdown()
        _wait(lambda: (b.recv(0), b.peers == 0)[1])
        b.send(FRAMES[2])  # alone on the wire: like virtual, a send to nobody succeeds
    finally:
        for bus in (c, b, owner):
            bus.shutdown()


def test_shutdown_wakes_a_blocked_recv(path) -> None:
    """recv(None) in another thread ends with CanOperationError instead of hanging."""
    with IpcBus(path) as a:
        got: list[object] = []

        def blocked() -> None:
            try:
                got.append(a.recv(None))
            except can.CanOperationError as exc:
                got.append(exc)

        t = threading.Thread(target=blocked)
        t.start()
        _wait(lambda: a._in_recv == 1)
        a.shutdown()
        t.join(10.0)
        assert not t.is_alive()
        assert isinstance(got[0], can.CanOperationError)


def test_abstract_socket_channel_leaves_no_file() -> None:
    name = f"@ppcm-ipc-test-{uuid.uuid4().hex}"
    with IpcBus(name) as a, IpcBus(name) as b:
        a.send(FRAMES[1])
        assert b.recv(5.0).arbitration_id == FRAMES[1].arbitration_id


def test_a_standalone_hub(path) -> None:
    with IpcHub(path) as hub, IpcBus(path) as a, IpcBus(path) as b:
        assert not a.owns_hub
        _wait(lambda: hub.nodes == 2)
        a.send(FRAMES[0])
        assert a.peers == 1 and b.peers == 1
        assert b.recv(5.0) is not None
    assert not os.path.exists(path)


def test_a_non_ppcm_peer_is_refused(path) -> None:
    with IpcHub(path) as hub, IpcBus(path):
        rogue = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        rogue.connect(path)
        rogue.send(b"hello there")
        rogue.settimeout(5.0)
        assert rogue.recv(64) == b""  # closed by the hub
        rogue.close()
        assert hub.nodes == 1 and hub.joined == 1


def _echo_node(path: str, ready) -> None:
    """Child process: answer every frame with id + 1, until id 0x7FF."""
    with IpcBus(path, create_hub=False) as bus:
        ready.set()
        while True:
            m = bus.recv(10.0)
            if m is None or m.arbitration_id == 0x7FF:
                return
            bus.send(can.Message(arbitration_id=m.arbitration_id + 1, data=m.data))


def test_across_processes(path) -> None:
    ctx = multiprocessing.get_context("spawn")
    with IpcBus(path) as bus:
        ready = ctx.Event()
        child = ctx.Process(target=_echo_node, args=(path, ready), daemon=True)
        child.start()
        try:
            assert ready.wait(60.0)
            for i in range(500):
                bus.send(can.Message(arbitration_id=2 * i, data=i.to_bytes(2, "little")))
            got = [bus.recv(10.0) for _ in range(500)]
            assert [(m.arbitration_id, bytes(m.data)) for m in got] == [
                (2 * i + 1, i.to_bytes(2, "little")) for i in range(500)
            ]
            bus.send(can.Message(arbitration_id=0x7FF))
            child.join(30.0)
            assert child.exitcode == 0
        finally:
            if child.is_alive():
                child.kill()
                child.join()


def test_frame_codec_round_trip() -> None:
    for m in FRAMES:
        back = ipc_bus.decode(ipc_bus.encode(m, 12.5))
        _same_frame(back, m)
        assert back.timestamp == 12.5
    with pytest.raises(ValueError):
        ipc_bus.encode(can.Message(data=bytes(65), is_fd=True, check=False), 0.0)
