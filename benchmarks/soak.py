"""Soak: the whole console (offscreen) on the simulator under randomized operation.

A seeded random operator bends, rotates and pushes/pulls sections through the console's
bridge (the path the teleoperation panel uses), straightens now and then, and captures an image
every ``--capture-every`` seconds. Nothing is injected, so any safe stop is a failure. Every
second the loop statistics are sampled from the snapshots; every 5 s the resident memory and
thread count of the GUI process (and of the control process, in the default process mode).

Criteria (exit 1 if any is violated): no exception (sys/threading hooks, ERROR log records),
no safe stop, control rate >= --min-rate of nominal (median over the run) and jitter p99 below
--max-jitter-ms (median of the per-second p99), memory drift below --max-drift-mb-min after
the first 20 % (least-squares slope), thread count flat, every capture readable (PNG decodes
to its sidecar's size, sidecar passes ``inspection.read_sidecar``).

    .venv/bin/python benchmarks/soak.py --seconds 600 [--in-process] [--seed N]
"""

from __future__ import annotations

import os

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

import argparse
import logging
import random
import statistics
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np


def _proc_status(pid: int) -> tuple[float, int]:
    """(resident MB, threads) of a process from /proc (Linux)."""
    rss_kb, threads = 0, 0
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                rss_kb = int(line.split()[1])
            elif line.startswith("Threads:"):
                threads = int(line.split()[1])
    return rss_kb / 1024.0, threads


def _slope_per_min(t: list[float], y: list[float]) -> float:
    if len(t) < 3:
        return 0.0
    return float(np.polyfit(np.asarray(t) / 60.0, np.asarray(y), 1)[0])


@dataclass
class Figures:
    exceptions: list[str] = field(default_factory=list)
    safe_stops: list[str] = field(default_factory=list)
    rate_hz: list[float] = field(default_factory=list)
    jitter_p99_ms: list[float] = field(default_factory=list)
    overruns: int = 0
    mem: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    threads: dict[str, list[tuple[float, int]]] = field(default_factory=dict)
    captures: int = 0
    bad_captures: list[str] = field(default_factory=list)
    commands: int = 0
    episodes: dict[str, int] = field(default_factory=dict)
    lowered_to_hz: float = 0.0  # the worker's declared fallback rate, if it went down
    lowered_note: str = ""


class _ErrorLog(logging.Handler):
    def __init__(self, figures: Figures) -> None:
        super().__init__(logging.ERROR)
        self.figures = figures

    def emit(self, record: logging.LogRecord) -> None:
        self.figures.exceptions.append(f"log {record.name}: {record.getMessage()}")


class RandomOperator:
    """Seeded episodes of teleoperation and push-pull, refreshed every 50 ms (dead-man)."""

    KINDS = ("bend", "rotate", "push_pull", "idle", "straighten")

    def __init__(self, config, rng: random.Random) -> None:
        self.config, self.rng = config, rng
        self.kind, self.until, self.command = "idle", 0.0, None
        self.episodes: dict[str, int] = dict.fromkeys(self.KINDS, 0)

    def next_command(self, now: float, snap) -> object | None:
        from ppcm_gui.core import commands as cmd

        if now >= self.until:
            self._new_episode(now, snap)
            if self.kind == "straighten":
                return cmd.Straighten()
        return self.command

    def _new_episode(self, now: float, snap) -> None:
        from ppcm_gui.core import commands as cmd

        r = self.rng
        self.kind = r.choices(self.KINDS, weights=(4, 3, 2, 2, 1))[0]
        self.episodes[self.kind] += 1
        self.until = now + r.uniform(0.5, 3.0)
        k = r.randrange(3)
        c = np.asarray(snap.configuration) if snap is not None else np.zeros((3, 3))
        sec = self.config.sections[k]
        if self.kind == "bend":
            toward_zero = c[k, 0] > 0.5 * sec.kappa_max_per_mm
            sign = -1.0 if toward_zero else r.choice((-1.0, 1.0)) if c[k, 0] > 1e-3 else 1.0
            self.command = cmd.SetSectionVelocity(k, kappa_dot=sign * r.uniform(0.001, 0.006))
        elif self.kind == "rotate":
            self.command = cmd.SetSectionVelocity(
                k, phi_dot=r.choice((-1, 1)) * r.uniform(0.2, 0.7)
            )
        elif self.kind == "push_pull":
            mid = 0.5 * (sec.s_min_mm + sec.s_max_mm)
            sign = 1.0 if c[k, 2] < mid else -1.0
            self.command = cmd.SetSectionVelocity(k, s_dot=sign * r.uniform(2.0, 8.0))
            self.until = now + r.uniform(2.0, 6.0)
        else:
            self.command = None
            if self.kind == "straighten":
                self.until = now + 2.0


def _check_capture(cap, figures: Figures) -> None:
    from ppcm_gui.inspection import InspectionError, read_sidecar

    try:
        side = read_sidecar(cap.sidecar_path)
        img = cv2.imread(str(cap.image_path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise ValueError("PNG does not decode")
        if (img.shape[1], img.shape[0]) != (side["image"]["width"], side["image"]["height"]):
            raise ValueError(f"PNG {img.shape} does not match the sidecar {side['image']}")
        figures.captures += 1
    except (InspectionError, OSError, ValueError) as exc:
        figures.bad_captures.append(f"{cap.image_path.name}: {exc}")


def run(args: argparse.Namespace) -> int:
    from PySide6.QtCore import QTimer
    from PySide6.QtWidgets import QApplication

    from ppcm_gui.app import Console, ConsoleOptions
    from ppcm_gui.core.config import load_config
    from ppcm_gui.devices.camera_pattern import TestPatternSource

    figures = Figures()
    sys.excepthook = lambda t, e, tb: figures.exceptions.append(f"{t.__name__}: {e}")
    threading.excepthook = lambda a: figures.exceptions.append(
        f"thread {a.thread.name if a.thread else '?'}: {a.exc_type.__name__}: {a.exc_value}"
    )
    logging.getLogger().addHandler(_ErrorLog(figures))
    app = QApplication.instance() or QApplication(sys.argv[:1])
    config = load_config(use_user_file=False)
    tmp = Path(tempfile.mkdtemp(prefix="ppcm-soak-"))
    console = Console(
        config,
        ConsoleOptions(
            settings_path=tmp / "settings.ini",
            capture_dir=tmp / "captures",
            in_process=args.in_process,
            seed=args.seed,
            scene=args.scene,
        ),
        camera_source=TestPatternSource(320, 180, 30),
    )
    console.window.show()
    bridge = console.bridge
    operator = RandomOperator(config, random.Random(args.seed))
    t0 = time.perf_counter()
    last = {"loop": t0, "mem": t0 - 10.0, "capture": t0, "print": t0}
    seen_stop = {"stop": None}
    child_pid = getattr(console.session.worker, "pid", None)
    started = {"ok": False}

    def sample_memory(now: float) -> None:
        pids = {"gui": os.getpid()}
        if child_pid:
            pids["control"] = child_pid
        for name, pid in pids.items():
            try:
                rss, threads = _proc_status(pid)
            except OSError:
                continue
            figures.mem.setdefault(name, []).append((now - t0, rss))
            figures.threads.setdefault(name, []).append((now - t0, threads))

    def step() -> None:
        now = time.perf_counter()
        snap = bridge.latest
        if snap is None:
            return
        started["ok"] = True
        if snap.safe_stop is not None and snap.safe_stop != seen_stop["stop"]:
            seen_stop["stop"] = snap.safe_stop
            figures.safe_stops.append(
                f"{now - t0:.1f} s: {snap.safe_stop.cause.value}: {snap.safe_stop.detail}"
            )
            console.window.acknowledge()  # go on soaking; the stop is already a failure
        if snap.safe_stop is None:
            command = operator.next_command(now, snap)
            if command is not None and bridge.send(command):
                figures.commands += 1
        if now - last["loop"] >= 1.0:
            last["loop"] = now
            if now - t0 > 3.0:  # after start-up
                figures.rate_hz.append(snap.loop.rate_hz)
                figures.jitter_p99_ms.append(snap.loop.jitter_p99_ms)
                figures.overruns = snap.loop.overruns
                if "running at" in snap.loop.note and not figures.lowered_to_hz:
                    from ppcm_gui.control.worker import FALLBACK_RATE_HZ

                    figures.lowered_to_hz = FALLBACK_RATE_HZ
                    figures.lowered_note = snap.loop.note.split(";")[0]
        if now - last["mem"] >= 5.0:
            last["mem"] = now
            sample_memory(now)
        if now - last["capture"] >= args.capture_every:
            last["capture"] = now
            before = console.window.last_capture
            console.window.capture()
            cap = console.window.last_capture
            if cap is not None and cap is not before:
                _check_capture(cap, figures)
            else:
                figures.bad_captures.append(f"{now - t0:.1f} s: capture not taken")
        if now - last["print"] >= args.report_every:
            last["print"] = now
            rss = figures.mem.get("gui", [(0, 0.0)])[-1][1]
            print(
                f"[{now - t0:6.0f} s] rate {snap.loop.rate_hz:6.1f} Hz, jitter p99 "
                f"{snap.loop.jitter_p99_ms:5.2f} ms, gui RSS {rss:6.1f} MB, "
                f"safe stops {len(figures.safe_stops)}, captures {figures.captures}",
                flush=True,
            )
        if now - t0 >= args.seconds:
            app.quit()

    timer = QTimer()
    timer.timeout.connect(step)
    timer.start(50)
    app.exec()
    timer.stop()
    figures.episodes = operator.episodes
    before_threads = threading.active_count()
    console.window.close()
    console.shutdown()
    time.sleep(0.3)
    leftover = [t.name for t in threading.enumerate() if t.name.startswith("ppcm")]
    return _summarise(args, config, figures, started["ok"], before_threads, leftover)


def _summarise(args, config, figures: Figures, started: bool, threads_at_end, leftover) -> int:
    nominal = config.control.rate_hz
    fails: list[str] = []
    print()
    print(
        f"soak: {args.seconds:g} s, seed {args.seed}, "
        f"{'in-process' if args.in_process else 'control process'} mode, world {args.scene}"
    )
    print(f"  operator: {figures.commands} commands, episodes {figures.episodes}")
    if not started:
        fails.append("the console never received a snapshot")
    if figures.exceptions:
        fails.append(f"{len(figures.exceptions)} exceptions, first: {figures.exceptions[0]}")
    print(f"  exceptions: {len(figures.exceptions)}")
    print(f"  safe stops (none was caused): {len(figures.safe_stops)}")
    for s in figures.safe_stops[:10]:
        print(f"    {s}")
    if len(figures.safe_stops) > args.max_uncaused_stops:
        fails.append(
            f"{len(figures.safe_stops)} uncaused safe stops > {args.max_uncaused_stops} allowed"
        )
    if figures.lowered_to_hz:  # the loop said the host could not hold it and went down
        print(f"  control rate lowered by the headroom probe: {figures.lowered_note}")
        nominal = figures.lowered_to_hz
    if figures.rate_hz:
        rate = statistics.median(figures.rate_hz)
        jit = statistics.median(figures.jitter_p99_ms)
        print(
            f"  control rate: median {rate:.1f} Hz (min {min(figures.rate_hz):.1f}) of "
            f"{nominal:g}; jitter p99 median {jit:.2f} ms (max {max(figures.jitter_p99_ms):.2f});"
            f" overruns {figures.overruns}"
        )
        if rate < args.min_rate * nominal:
            fails.append(f"control rate {rate:.1f} Hz < {args.min_rate:g} x {nominal:g} Hz")
        if jit > args.max_jitter_ms:
            fails.append(f"jitter p99 {jit:.2f} ms > {args.max_jitter_ms:g} ms")
    for name, series in figures.mem.items():
        warm = [(t, y) for t, y in series if t >= 0.2 * args.seconds]
        slope = _slope_per_min([t for t, _ in warm], [y for _, y in warm])
        thr = [n for t, n in figures.threads[name] if t >= 0.2 * args.seconds]
        print(
            f"  {name} process: RSS {series[0][1]:.1f} -> {series[-1][1]:.1f} MB, drift "
            f"{slope:+.3f} MB/min after warm-up; threads {min(thr, default=0)}.."
            f"{max(thr, default=0)}"
        )
        if slope > args.max_drift_mb_min:
            fails.append(f"{name} RSS drift {slope:+.3f} MB/min > {args.max_drift_mb_min:g}")
        if thr and max(thr) - min(thr) > 1:
            fails.append(f"{name} thread count not flat: {min(thr)}..{max(thr)}")
    print(f"  captures: {figures.captures} readable, {len(figures.bad_captures)} bad")
    for b in figures.bad_captures[:5]:
        print(f"    {b}")
    if figures.bad_captures:
        fails.append(f"{len(figures.bad_captures)} captures unreadable or not taken")
    if leftover:
        fails.append(f"threads left after shutdown: {leftover}")
    print(f"  threads left after shutdown: {leftover or 'none'}")
    print("PASS" if not fails else "FAIL:\n  " + "\n  ".join(fails))
    return 0 if not fails else 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--scene",
        default="none",
        help="the simulator's world (default none: free space, the control chain's soak; "
        "'compressor' / 'turbine': the plant touches the scene, the guard keeps clear of it)",
    )
    ap.add_argument("--in-process", action="store_true", help="worker in the GUI process")
    ap.add_argument("--capture-every", type=float, default=10.0, help="seconds")
    ap.add_argument("--report-every", type=float, default=60.0, help="seconds")
    ap.add_argument("--min-rate", type=float, default=0.9, help="fraction of the nominal rate")
    ap.add_argument("--max-jitter-ms", type=float, default=2.0)
    ap.add_argument("--max-drift-mb-min", type=float, default=1.0)
    ap.add_argument(
        "--max-uncaused-stops",
        type=int,
        default=0,
        help="uncaused safe stops tolerated (default 0; see docs/reliability.md, open finding)",
    )
    args = ap.parse_args(argv)
    if not 10.0 <= args.seconds <= 86400.0:
        ap.error(f"--seconds = {args.seconds:g}: out of range, allowed [10, 86400]")
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
