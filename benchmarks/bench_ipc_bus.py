"""One-way latency and jitter of cross-process CAN transports, against python-can's ``virtual``.

Run: ``.venv/bin/python benchmarks/bench_ipc_bus.py [--seconds 10] [--rate 4500]``
(loaded: ``/work/shared/tools/with-hogs -- .venv/bin/python benchmarks/bench_ipc_bus.py``)

Traffic: the station's pattern, a burst of ``--burst`` frames every tick at ``rate / burst``
ticks per second (default 9 frames at 500 Hz = 4,500 frames/s), deadline-scheduled. Each
frame carries a sequence number and its send time (CLOCK_MONOTONIC, one clock for every
process on the host); the receiver takes latency = arrival - send, counts lost and
out-of-order frames. Jitter = p99 - median of that latency. CPU = user + system time of every
process of the transport (sender, receiver, relay server), per second of run.

Transports, each in its own fresh processes, in one run:

* ``virtual`` (baseline): python-can's in-process bus, sender and receiver threads in this
  process (virtual cannot cross processes; this is today's embedded simulator).
* ``ppcm-ipc``: this project's plugin; the sender in a spawned child that owns the channel's
  registry (as the station process does), the receiver in this process; frames go direct.
* ``remote``: python-can-remote (``pip install python-can-remote``): a RemoteServer on
  127.0.0.1 (websocket over TCP, wrapping a virtual bus) in a spawned process, sender and
  receiver each a client.
* ``canhub``: python-can-hub needs a running can-hub hub and agent exporting a kernel CAN
  interface; tried, and reported as unavailable when it cannot open.
"""

from __future__ import annotations

import argparse
import contextlib
import multiprocessing
import os
import shutil
import socket
import statistics
import sys
import tempfile
import threading
import time

import can

TICK_HZ_DEFAULT = 500.0
SEQ_MOD = 1 << 24
T_MOD = 1 << 40  # send time in ns, low 40 bits (wraps every ~18 min; handled modulo)
_CLK_TCK = os.sysconf("SC_CLK_TCK")


def _frame(seq: int) -> can.Message:
    t = time.perf_counter_ns() % T_MOD
    data = (seq % SEQ_MOD).to_bytes(3, "little") + t.to_bytes(5, "little")
    return can.Message(arbitration_id=0x100 + seq % 9, data=data, is_extended_id=False)


def _cpu_s(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / _CLK_TCK
    except (OSError, IndexError, ValueError):
        return float("nan")


def send_loop(bus: can.BusABC, seconds: float, rate: float, burst: int) -> int:
    """Deadline-scheduled bursts; returns the number of frames sent."""
    period = burst / rate
    n = 0
    t_end = time.perf_counter() + seconds
    next_t = time.perf_counter()
    while next_t < t_end:
        delay = next_t - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        for _ in range(burst):
            bus.send(_frame(n))
            n += 1
        next_t += period
        late = time.perf_counter() - next_t
        if late > period:  # skip missed ticks, as the station does, instead of bursting
            next_t += period * int(late / period)
    return n


class Receiver:
    """Receives on ``bus`` in a thread until told to stop; records latency per frame."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.lat_ns: list[int] = []
        self.out_of_order = 0
        self.last_seq = -1
        self.errors = 0
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        lat, bus = self.lat_ns, self.bus
        while not self._stop.is_set():
            try:
                m = bus.recv(0.05)
            except can.CanError:
                self.errors += 1
                time.sleep(0.01)
                continue
            if m is None or len(m.data) != 8:
                continue
            now = time.perf_counter_ns() % T_MOD
            d = bytes(m.data)
            seq = int.from_bytes(d[:3], "little")
            lat.append((now - int.from_bytes(d[3:], "little")) % T_MOD)
            if seq != (self.last_seq + 1) % SEQ_MOD:
                self.out_of_order += 1
            self.last_seq = seq

    def wait_quiet(self, expected: int, timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        while len(self.lat_ns) < expected and time.monotonic() < deadline:
            time.sleep(0.05)
        self._stop.set()
        self._t.join(2.0)


# --- child processes ---------------------------------------------------------------------


def _ipc_sender(path: str, seconds: float, rate: float, burst: int, conn) -> None:
    with can.Bus(interface="ppcm-ipc", channel=path) as bus:  # owns the registry, like the station
        conn.send(("ready", os.getpid()))
        if conn.recv() != "go":
            return
        n = send_loop(bus, seconds, rate, burst)
        conn.send(("sent", n))
        conn.recv()  # "done": keep the hub up until the receiver has everything


def _remote_server(port: int, conn) -> None:
    from can_remote import RemoteServer

    server = RemoteServer(host="127.0.0.1", port=port, interface="virtual", channel="bench")
    conn.send(("ready", os.getpid()))
    threading.Thread(target=server.serve_forever, daemon=True).start()
    conn.recv()
    server.shutdown()


def _remote_sender(url: str, seconds: float, rate: float, burst: int, conn) -> None:
    bus = can.Bus(interface="remote", channel=url)
    try:
        conn.send(("ready", os.getpid()))
        if conn.recv() != "go":
            return
        n = send_loop(bus, seconds, rate, burst)
        conn.send(("sent", n))
        conn.recv()
    finally:
        bus.shutdown()


# --- runs --------------------------------------------------------------------------------


def _summary(name: str, sent: int, rx: Receiver, cpu_s: float, seconds: float) -> dict:
    lat = sorted(rx.lat_ns)
    if not lat:
        return {"name": name, "error": f"nothing received ({rx.errors} errors)"}

    def q(p: float) -> float:
        return lat[min(len(lat) - 1, int(p * len(lat)))] / 1000.0  # us

    med = statistics.median(lat) / 1000.0
    return {
        "name": name,
        "sent": sent,
        "received": len(lat),
        "lost": sent - len(lat),
        "out_of_order": rx.out_of_order,
        "median_us": med,
        "p99_us": q(0.99),
        "max_us": lat[-1] / 1000.0,
        "jitter_us": q(0.99) - med,
        "cpu_pct": 100.0 * cpu_s / seconds,
    }


def run_virtual(seconds: float, rate: float, burst: int) -> dict:
    channel = f"bench-{os.getpid()}"
    with (
        can.Bus(interface="virtual", channel=channel) as tx,
        can.Bus(interface="virtual", channel=channel) as rxbus,
    ):
        rx = Receiver(rxbus)
        cpu0 = time.process_time()
        sent: list[int] = []
        t = threading.Thread(target=lambda: sent.append(send_loop(tx, seconds, rate, burst)))
        t.start()
        t.join()
        rx.wait_quiet(sent[0])
        cpu = time.process_time() - cpu0
    return _summary("virtual (in-process)", sent[0], rx, cpu, seconds)


def run_ipc(seconds: float, rate: float, burst: int) -> dict:
    ctx = multiprocessing.get_context("spawn")
    d = tempfile.mkdtemp(prefix="ppcm-bench-")
    path = os.path.join(d, "wire.sock")
    pids = [os.getpid()]
    here, there = ctx.Pipe()
    p = ctx.Process(target=_ipc_sender, args=(path, seconds, rate, burst, there), daemon=True)
    p.start()
    try:
        pids.append(here.recv()[1])
        with can.Bus(interface="ppcm-ipc", channel=path, create_hub=False) as bus:
            rx = Receiver(bus)
            cpu0 = sum(_cpu_s(x) for x in pids)
            here.send("go")
            _, sent = here.recv()
            rx.wait_quiet(sent)
            cpu = sum(_cpu_s(x) for x in pids) - cpu0
            here.send("done")
        p.join(10.0)
        return _summary("ppcm-ipc (direct unix seqpacket)", sent, rx, cpu, seconds)
    finally:
        p.join(5.0)
        if p.is_alive():
            p.kill()
        shutil.rmtree(d, ignore_errors=True)


def run_remote(seconds: float, rate: float, burst: int) -> dict:
    try:
        import can_remote  # noqa: F401
    except ImportError:
        return {"name": "remote (python-can-remote)", "error": "not installed"}
    ctx = multiprocessing.get_context("spawn")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    url = f"ws://127.0.0.1:{port}/"
    srv_here, srv_there = ctx.Pipe()
    server = ctx.Process(target=_remote_server, args=(port, srv_there), daemon=True)
    server.start()
    here, there = ctx.Pipe()
    sender = None
    try:
        _, spid = srv_here.recv()
        time.sleep(0.5)  # serve_forever starts in a thread of the server process
        sender = ctx.Process(
            target=_remote_sender, args=(url, seconds, rate, burst, there), daemon=True
        )
        sender.start()
        _, pid = here.recv()
        bus = can.Bus(interface="remote", channel=url)
        try:
            rx = Receiver(bus)
            pids = [os.getpid(), pid, spid]
            cpu0 = sum(_cpu_s(x) for x in pids)
            here.send("go")
            _, sent = here.recv()
            rx.wait_quiet(sent)
            cpu = sum(_cpu_s(x) for x in pids) - cpu0
        finally:
            here.send("done")
            bus.shutdown()
        return _summary("remote (python-can-remote, ws/TCP)", sent, rx, cpu, seconds)
    finally:
        srv_here.send("stop")
        for p in (sender, server):
            if p is not None:
                p.join(5.0)
                if p.is_alive():
                    p.kill()


def run_canhub(seconds: float, rate: float, burst: int) -> dict:
    name = "canhub (python-can-hub)"
    try:
        import canhub  # noqa: F401
    except ImportError:
        return {"name": name, "error": "not installed"}
    try:
        bus = can.Bus(interface="canhub", channel="bench/vcan0")
    except Exception as exc:
        return {"name": name, "error": f"cannot open: {exc}"}
    bus.shutdown()  # pragma: no cover - only with a hub and agent running
    return {"name": name, "error": "a hub is running, but this benchmark does not drive one"}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--rate", type=float, default=4500.0, help="frames/s")
    p.add_argument("--burst", type=int, default=9, help="frames per tick")
    p.add_argument(
        "--only",
        nargs="*",
        default=None,
        help="subset of: virtual ppcm-ipc remote canhub",
    )
    args = p.parse_args(argv)
    runs = {
        "virtual": run_virtual,
        "ppcm-ipc": run_ipc,
        "remote": run_remote,
        "canhub": run_canhub,
    }
    chosen = args.only or list(runs)
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = float("nan")
    print(
        f"python {sys.version.split()[0]}, python-can {can.__version__}, {os.cpu_count()} cores, "
        f"load {load:.2f}; {args.rate:.0f} frames/s in bursts of {args.burst}, "
        f"{args.seconds:.0f} s each"
    )
    results = []
    for key in chosen:
        print(f"  running {key} ...", flush=True)
        results.append(runs[key](args.seconds, args.rate, args.burst))
    base = next((r for r in results if r["name"].startswith("virtual") and "error" not in r), None)
    hdr = (
        f"{'transport':37s} {'sent':>7s} {'lost':>5s} {'ooo':>4s} {'median':>8s} {'p99':>8s}"
        f" {'max':>9s} {'jitter':>8s} {'cpu%':>6s}   ratios vs virtual (median/p99/max)"
    )
    print(hdr)
    for r in results:
        if "error" in r:
            print(f"{r['name']:37s} unavailable: {r['error']}")
            continue
        ratios = ""
        if base is not None and r is not base:
            ratios = "   " + " / ".join(
                f"{r[k] / base[k]:.1f}x" for k in ("median_us", "p99_us", "max_us")
            )
        print(
            f"{r['name']:37s} {r['sent']:7d} {r['lost']:5d} {r['out_of_order']:4d}"
            f" {r['median_us']:6.0f}us {r['p99_us']:6.0f}us {r['max_us']:7.0f}us"
            f" {r['jitter_us']:6.0f}us {r['cpu_pct']:6.1f}{ratios}"
        )
    with contextlib.suppress(OSError):
        print(f"load after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
