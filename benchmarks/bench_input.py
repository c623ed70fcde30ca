"""Input-to-command latency: stick moved -> command where the control worker receives it.

Chain: ``FakeInputDevice.set_axis`` at t0 -> ``InputPoller`` (100 Hz thread) -> ``TeleopMapper``
-> command in a ``queue.SimpleQueue`` (as ``ControlWorker.send`` queues it), taken by a blocking
consumer thread; then the same chain into a running ``ControlWorker`` (500 Hz, ``tests/fakes.py``
kinematic station), timed at the worker's own dequeue. Events alternate stick-full / release
(a motion command, then ``StopMotion``) at a random phase to the poll clock.

Baseline, in the same process: the poller handing the raw state to the queue, no mapper. Also
the mapper's cost per update in each mode against "section". Target: latency < 20 ms.
Run: ``.venv/bin/python benchmarks/bench_input.py``.
"""

from __future__ import annotations

import queue
import random
import statistics
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ppcm_gui.console.mapping import load_mappings
from ppcm_gui.console.teleop import TeleopMapper
from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.core import commands as cmd
from ppcm_gui.core.config import load_config
from ppcm_gui.devices.joystick import FakeInputDevice, InputPoller, InputState

EVENTS = 200
POLL_HZ = 100.0
TARGET_MS = 20.0
DEADMAN, BEND_AXIS = 4, 1  # Xbox mapping: LB, left stick up/down
CONFIG = load_config(use_user_file=False)
MODEL = ManipulatorModel(CONFIG)
POSE = np.array([[0.005, 0.3, 80.0], [0.008, -1.0, 90.0], [0.006, 2.0, 110.0]])


class StampedQueue:
    """Stands in for the worker's command queue: stamps the moment each item is taken."""

    def __init__(self) -> None:
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self.taken: queue.SimpleQueue = queue.SimpleQueue()

    def put(self, item: object) -> None:
        self._q.put(item)

    def get_nowait(self) -> object:
        item = self._q.get_nowait()
        self.taken.put((time.perf_counter(), item))
        return item

    def empty(self) -> bool:
        return self._q.empty()

    def qsize(self) -> int:
        return self._q.qsize()


def _consumer(source: queue.SimpleQueue, taken: queue.SimpleQueue, stop: threading.Event) -> None:
    """A blocking reader, like a worker that waits on its queue."""
    while not stop.is_set():
        try:
            item = source.get(timeout=0.05)
        except queue.Empty:
            continue
        taken.put((time.perf_counter(), item))


def _mapper(send: Callable[[object], None], mode: str) -> TeleopMapper:
    mappings, _ = load_mappings(user_dir=None)
    mapper = TeleopMapper(
        mappings,
        CONFIG.control,
        send,
        configuration_provider=lambda: POSE,
        model=MODEL,
        camera_sections=(1, 2),
    )
    mapper.set_mode(mode)
    return mapper


def _is_motion(item: object) -> bool:
    if isinstance(item, InputState):
        return bool(item.axes[BEND_AXIS])
    return isinstance(item, cmd.SetSectionVelocity | cmd.SetConfigurationVelocity)


def _is_stop(item: object) -> bool:
    if isinstance(item, InputState):
        return not item.axes[BEND_AXIS]
    return isinstance(item, cmd.StopMotion)


def measure(sink_for: Callable[[FakeInputDevice], tuple[Callable, queue.SimpleQueue, Callable]]):
    """Latencies (ms) of EVENTS stick events through the chain ``sink_for`` builds."""
    device = FakeInputDevice("Xbox 360 Controller", n_axes=4, n_buttons=11)
    device.set_button(DEADMAN, True)
    sink, taken, close = sink_for(device)
    poller = InputPoller(lambda: device, sink, rate_hz=POLL_HZ)
    poller.start()
    rng = random.Random(1)
    out: list[float] = []
    try:
        time.sleep(0.1)
        for i in range(EVENTS):
            press = i % 2 == 0
            wanted = _is_motion if press else _is_stop
            time.sleep(0.02 + rng.uniform(0.0, 1.0 / POLL_HZ))
            while True:  # drain what the previous event left (repeats while held)
                try:
                    taken.get_nowait()
                except queue.Empty:
                    break
            t0 = time.perf_counter()
            device.set_axis(BEND_AXIS, -1.0 if press else 0.0)
            while True:
                t1, item = taken.get(timeout=2.0)
                if t1 >= t0 and wanted(item):
                    out.append((t1 - t0) * 1e3)
                    break
    finally:
        poller.stop()
        close()
    return out


def raw_chain(device: FakeInputDevice):
    q: queue.SimpleQueue = queue.SimpleQueue()
    taken: queue.SimpleQueue = queue.SimpleQueue()
    stop = threading.Event()
    thread = threading.Thread(target=_consumer, args=(q, taken, stop), daemon=True)
    thread.start()
    return q.put, taken, lambda: (stop.set(), thread.join())


def mapper_chain(mode: str):
    def build(device: FakeInputDevice):
        q: queue.SimpleQueue = queue.SimpleQueue()
        taken: queue.SimpleQueue = queue.SimpleQueue()
        stop = threading.Event()
        thread = threading.Thread(target=_consumer, args=(q, taken, stop), daemon=True)
        thread.start()
        return _mapper(q.put, mode).update, taken, lambda: (stop.set(), thread.join())

    return build


def worker_chain(device: FakeInputDevice):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from fakes import FakeStation

    from ppcm_gui.control.worker import ControlWorker

    station = FakeStation(CONFIG)
    worker = ControlWorker(CONFIG, station, backend="fake", model=station.model)
    stamped = StampedQueue()
    worker._commands = stamped  # benchmark only: time the worker's own dequeue
    worker.start()
    mapper = _mapper(worker.send, "section")
    return mapper.update, stamped.taken, worker.stop


def update_cost_us(mode: str, calls: int = 300) -> float:
    """Median cost of one mapper update with the stick held, in microseconds."""
    mapper = _mapper(lambda c: None, mode)
    buttons = [False] * 11
    buttons[DEADMAN] = True
    axes = {"platform": (0.3, -0.8, 0.0, 0.5), "retract": (0.0, 0.0, 0.0, 1.0)}.get(
        mode, (0.3, -0.8, 0.0, 0.0)
    )
    if mode == "retract":  # a path to retract along: straight at s_min, far from POSE
        start = np.column_stack([np.zeros(3), np.zeros(3), MODEL.s_min])
        mapper.recorder.add(start)
        mapper.recorder.add(start + 0.5 * (POSE - start))
    state = InputState("Xbox 360 Controller", True, axes, tuple(buttons), 0.0)
    mapper.update(state)
    samples = []
    for _ in range(calls):
        t0 = time.perf_counter()
        mapper.update(state)
        samples.append((time.perf_counter() - t0) * 1e6)
    return statistics.median(samples)


def _summary(name: str, ms: list[float], base: float) -> str:
    arr = np.array(ms)
    med = float(np.median(arr))
    return (
        f"{name:<34} median {med:6.2f}  p95 {np.percentile(arr, 95):6.2f}  "
        f"max {arr.max():6.2f} ms  x baseline {med / base:5.2f}"
    )


def main() -> None:
    print(f"{EVENTS} events per chain, poller at {POLL_HZ:g} Hz, target < {TARGET_MS:g} ms")
    base_ms = measure(raw_chain)
    base = float(np.median(base_ms))
    rows = [("baseline: poller -> queue (no mapper)", base_ms)]
    for mode in ("section", "camera"):
        rows.append((f"mapper ({mode}) -> queue", measure(mapper_chain(mode))))
    rows.append(("mapper (section) -> worker dequeue", measure(worker_chain)))
    worst = 0.0
    for name, ms in rows:
        print(_summary(name, ms, base))
        worst = max(worst, float(np.percentile(ms, 95)))
    print()
    section = update_cost_us("section")
    for mode in ("section", "camera", "platform", "retract"):
        us = update_cost_us(mode)
        print(f"mapper.update ({mode:<8})  median {us:8.1f} us   x section {us / section:6.1f}")
    verdict = "meets" if worst < TARGET_MS else "MISSES"
    print(f"\nworst p95 {worst:.2f} ms: {verdict} the {TARGET_MS:g} ms target")


if __name__ == "__main__":
    main()
