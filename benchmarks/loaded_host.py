"""The console on a quiet and on a loaded host, side by side (issue 12's acceptance figures).

    .venv/bin/python benchmarks/loaded_host.py [--seconds 600] [--hogs N] [--seed S]
                                               [--camera test:1280x720@30] [--only quiet|loaded]

Each phase runs the whole console (control process mode, offscreen window, the simulator, a
camera, every plot live) for ``--seconds`` under the soak's seeded random operator. The first
phase runs on the host as it is ("quiet"), the second with ``--hogs`` busy loops (default one per
core) at normal priority, as a busy workstation or CI box has. Figures per phase:

- uncaused safe stops (nothing is injected, so every stop is one);
- uncommanded motion: the plant's ground truth bend (kappa (s - n h), degrees) of every section
  at the start and end of each idle episode, where nothing is commanded; the largest change;
- loop rate and p99 jitter (the worker's own statistics, median of the per-snapshot values and
  the worst), tick compute, overruns, the real-time note (SCHED_FIFO, memory, GC) in force;
- video frames shown per second, tension-plot refresh rate, snapshot-to-paint latency.

Ratios loaded/quiet are printed for every figure. Targets (issue 12): 0 uncaused stops, no
section moves > 0.5 deg while nothing is commanded, loop >= 495 Hz, p99 jitter < 1 ms with the
GUI; quiet video >= 29 fps and plots >= 30 Hz. Exit status 1 if a safety target (stops,
uncommanded motion) is missed in any phase.
"""

from __future__ import annotations

import os

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

import argparse
import math
import random
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench_gui import make_paint_probe, med, pct, run_for
from soak import RandomOperator

SETTLE_S = 0.3  # an idle episode is judged from this long after its start (motion decays)


@dataclass
class Phase:
    name: str
    stops: list[str] = field(default_factory=list)
    idle_episodes: int = 0
    uncommanded_deg: list[float] = field(default_factory=list)  # per idle episode, worst section
    rate: list[float] = field(default_factory=list)
    p99: list[float] = field(default_factory=list)
    compute_us: list[float] = field(default_factory=list)
    overruns: int = 0
    note: str = ""
    fps: list[float] = field(default_factory=list)
    plot_hz: list[float] = field(default_factory=list)
    camera_fps: list[float] = field(default_factory=list)  # what the camera thread delivered
    tick_hz: list[float] = field(default_factory=list)  # GUI ticks run per second
    gui_cpu: list[float] = field(default_factory=list)  # GUI thread CPU, cores
    proc_cpu: list[float] = field(default_factory=list)  # console process CPU (all threads)
    child_cpu: dict[str, list[float]] = field(default_factory=dict)  # control / station, cores
    latency_ms: list[float] = field(default_factory=list)
    load: float = 0.0
    loads: list[float] = field(default_factory=list)  # 1-min load average, every ~5 s


def _bend_deg(config, c: np.ndarray) -> np.ndarray:
    """Bend angle per section from a (3, 3) configuration: kappa (s - n h), in degrees."""
    h = config.geometry.disk_height_mm
    n = np.array([s.n_segments for s in config.sections], dtype=float)
    return np.degrees(c[:, 0] * np.maximum(c[:, 2] - n * h, 0.0))


def run_phase(app, config, args, name: str) -> Phase:
    from PySide6.QtCore import QTimer

    from ppcm_gui.app import Console, ConsoleOptions

    out = Phase(name)
    tmp = Path(tempfile.mkdtemp(prefix=f"loaded_host_{name}_"))
    console = Console(
        config,
        ConsoleOptions(
            camera=args.camera,
            settings_path=tmp / "s.ini",
            capture_dir=tmp,
            seed=args.seed,
        ),
    )
    w = console.window
    w.resize(1366, 768)
    w.show()
    worker = console.session.worker
    bridge = console.bridge
    operator = RandomOperator(config, random.Random(args.seed))
    paint = make_paint_probe(bridge)
    w.tensions.graphics.viewport().installEventFilter(paint)
    state = {"seen_stop": None, "idle_ref": None, "idle_t": None, "kind": None, "seq": -1}

    def truth() -> np.ndarray | None:
        try:
            return np.asarray(worker.simulator_call("sim_configuration"), dtype=float)
        except Exception:
            return None

    def close_idle() -> None:
        ref = state["idle_ref"]
        if ref is None:
            return
        state["idle_ref"] = None
        now_c = truth()
        if now_c is not None:
            out.idle_episodes += 1
            out.uncommanded_deg.append(
                float(np.max(np.abs(_bend_deg(config, now_c) - _bend_deg(config, ref))))
            )

    def step() -> None:
        now = time.perf_counter()
        snap = bridge.latest
        if snap is None:
            return
        if snap.seq != state["seq"]:
            state["seq"] = snap.seq
            out.rate.append(snap.loop.rate_hz)
            out.p99.append(snap.loop.jitter_p99_ms)
            out.compute_us.append(snap.loop.tick_compute_us)
            out.overruns = snap.loop.overruns
            out.note = snap.loop.note
        if snap.safe_stop is not None and snap.safe_stop != state["seen_stop"]:
            state["seen_stop"] = snap.safe_stop
            out.stops.append(f"{snap.safe_stop.cause.value}: {snap.safe_stop.detail}")
            close_idle()
            w.acknowledge()
            return
        if snap.safe_stop is not None:
            return
        command = operator.next_command(now, snap)
        if operator.kind != state["kind"]:  # a new episode
            close_idle()
            state["kind"] = operator.kind
            state["idle_t"] = now if operator.kind == "idle" else None
        idle_t = state["idle_t"]
        if idle_t is not None and state["idle_ref"] is None and now - idle_t >= SETTLE_S:
            state["idle_ref"] = truth()
        if command is not None:
            bridge.send(command)

    timer = QTimer()
    timer.timeout.connect(step)
    timer.start(50)
    run_for(app, 3.0)  # warm-up: calibrated simulator, first samples
    for lst in (out.rate, out.p99, out.compute_us, paint.latency):
        lst.clear()
    out.stops.clear()
    end = time.perf_counter() + args.seconds
    while time.perf_counter() < end:
        f0, p0, t0 = w.video.frames_shown, w.tensions.updates, time.perf_counter()
        c0, k0, g0, q0 = _camera_frames(w), w.ticks, time.thread_time(), time.process_time()
        h0 = _children_cpu_s()
        run_for(app, min(5.0, max(0.5, end - time.perf_counter())))
        dt = time.perf_counter() - t0
        out.fps.append((w.video.frames_shown - f0) / dt)
        out.plot_hz.append((w.tensions.updates - p0) / dt)
        out.camera_fps.append((_camera_frames(w) - c0) / dt)
        out.tick_hz.append((w.ticks - k0) / dt)
        out.gui_cpu.append((time.thread_time() - g0) / dt)
        out.proc_cpu.append((time.process_time() - q0) / dt)
        for name, cpu_s in _children_cpu_s().items():
            if name in h0:
                out.child_cpu.setdefault(name, []).append((cpu_s - h0[name]) / dt)
        out.loads.append(os.getloadavg()[0])
    close_idle()
    timer.stop()
    out.latency_ms = [x * 1e3 for x in paint.latency]
    out.load = os.getloadavg()[0]
    w.close()
    console.shutdown()
    return out


def _children_cpu_s() -> dict[str, float]:
    """CPU seconds (user + system) of the console's descendant processes, by role.

    The control process is this process's child, the simulator station its child in turn
    (both "spawn" children, so only their depth tells them apart); the hogs are left out.
    """
    out: dict[str, float] = {}
    tick = os.sysconf("SC_CLK_TCK")

    def children(pid: int | str) -> list[int]:
        tasks = Path(f"/proc/{pid}/task")
        return [int(c) for t in tasks.iterdir() for c in (t / "children").read_text().split()]

    def walk(pid: int, depth: int) -> None:
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
        if b"while True" in cmd or b"resource_tracker" in cmd:
            return  # a hog, or multiprocessing's resource tracker
        stat = Path(f"/proc/{pid}/stat").read_text()
        fields = stat[stat.rindex(")") + 2 :].split()
        role = {1: "control", 2: "station"}.get(depth, f"depth {depth}")
        key = role if role not in out else f"{role} {pid}"
        out[key] = (int(fields[11]) + int(fields[12])) / tick
        for kid in children(pid):
            walk(kid, depth + 1)

    try:
        for kid in children("self"):
            walk(kid, 1)
    except OSError:
        pass  # no /proc (not Linux) or a child that just ended: leave it out
    return out


def _camera_frames(window) -> int:
    """Frames the console's camera thread has delivered so far (0 with no camera)."""
    frame = window.camera.latest()
    return 0 if frame is None else frame.seq


def _hogs(n: int) -> list[subprocess.Popen]:
    code = "while True: pass"
    return [subprocess.Popen([sys.executable, "-c", code]) for _ in range(n)]


def report(phases: list[Phase]) -> bool:
    names = [p.name for p in phases]
    print()
    print(
        f"{'figure':<36}"
        + "".join(f"{n:>12}" for n in names)
        + (f"{'ratio':>9}" * (len(phases) == 2))
    )

    def row(label: str, values: list[float], fmt: str = "{:12.2f}", target: str = "") -> None:
        ratio = ""
        if len(values) == 2:
            a, b = values
            ratio = (
                f"{b / a:9.2f}" if a and not math.isnan(a) and not math.isnan(b) else f"{'-':>9}"
            )
        print(f"{label:<36}" + "".join(fmt.format(v) for v in values) + ratio + f"  {target}")

    row("load average (1 min, at end)", [p.load for p in phases])
    row("load average, lowest seen", [min(p.loads, default=math.nan) for p in phases])
    row("load average, highest seen", [max(p.loads, default=math.nan) for p in phases])
    row("uncaused safe stops", [len(p.stops) for p in phases], "{:12.0f}", "(0)")
    row("idle episodes judged", [p.idle_episodes for p in phases], "{:12.0f}")
    row(
        "uncommanded bend, worst deg",
        [max(p.uncommanded_deg, default=0.0) for p in phases],
        "{:12.3f}",
        "(<= 0.5)",
    )
    row("loop rate Hz, median", [med(p.rate) for p in phases], "{:12.1f}", "(>= 495)")
    row("loop rate Hz, worst", [min(p.rate, default=math.nan) for p in phases], "{:12.1f}")
    row("loop jitter p99 ms, median", [med(p.p99) for p in phases], "{:12.3f}", "(< 1)")
    row("loop jitter p99 ms, worst", [max(p.p99, default=math.nan) for p in phases], "{:12.3f}")
    row("tick compute us, median", [med(p.compute_us) for p in phases], "{:12.0f}")
    row("overruns", [p.overruns for p in phases], "{:12.0f}")
    row("video frames shown/s, median", [med(p.fps) for p in phases], "{:12.1f}", "(quiet >= 29)")
    row("plot refresh Hz, median", [med(p.plot_hz) for p in phases], "{:12.1f}", "(quiet >= 30)")
    row("camera delivered fps, median", [med(p.camera_fps) for p in phases], "{:12.1f}")
    row("GUI ticks/s, median", [med(p.tick_hz) for p in phases], "{:12.1f}")
    row("GUI thread CPU (cores), median", [med(p.gui_cpu) for p in phases], "{:12.2f}")
    row("console process CPU, median", [med(p.proc_cpu) for p in phases], "{:12.2f}")
    for name in sorted({n for p in phases for n in p.child_cpu}):
        row(
            f"{name} process CPU, median",
            [med(p.child_cpu.get(name, [])) for p in phases],
            "{:12.2f}",
        )
    row("snapshot-to-paint ms, median", [med(p.latency_ms) for p in phases], "{:12.1f}")
    row("snapshot-to-paint ms, p99", [pct(p.latency_ms, 0.99) for p in phases], "{:12.1f}")
    ok = True
    for p in phases:
        print(f"{p.name}: real-time {p.note or '?'}")
        for s in p.stops[:10]:
            print(f"  stop: {s}")
        worst = max(p.uncommanded_deg, default=0.0)
        ok = ok and not p.stops and worst <= 0.5
    print("PASS (safety targets)" if ok else "FAIL (safety targets)")
    return ok


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--hogs", type=int, default=os.cpu_count() or 2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--camera", default="test:1280x720@30")
    ap.add_argument("--only", choices=("quiet", "loaded"))
    args = ap.parse_args(argv)
    if not 10 <= args.seconds <= 86400:
        ap.error(f"--seconds = {args.seconds:g}: out of range, allowed [10, 86400]")
    from PySide6.QtWidgets import QApplication

    from ppcm_gui.core.config import load_config
    from ppcm_gui.widgets.theme import apply_theme

    app = QApplication.instance() or QApplication([])
    apply_theme(app)
    config = load_config(use_user_file=False)
    print(f"cpus {os.cpu_count()}, load {os.getloadavg()[0]:.2f}, {args.seconds:g} s per phase")
    phases: list[Phase] = []
    if args.only in (None, "quiet"):
        phases.append(run_phase(app, config, args, "quiet"))
    if args.only in (None, "loaded"):
        hogs = _hogs(args.hogs)
        try:
            time.sleep(1.0)
            phases.append(run_phase(app, config, args, f"{args.hogs} hogs"))
        finally:
            for h in hogs:
                h.kill()
                h.wait()
    return 0 if report(phases) else 1


if __name__ == "__main__":
    sys.exit(main())
