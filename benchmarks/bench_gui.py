"""Console speed with the simulator, camera and every plot live (offscreen), in both process models.

    .venv/bin/python benchmarks/bench_gui.py [--seconds 60] [--mode both|process|inprocess]
                                             [--camera test:1280x720@30]

Phase 1 (baseline, same process): simulator + control worker + camera thread in this
interpreter, snapshots drained by a bare timer, no window. Then the full console window for each
mode asked: ``inprocess`` (worker and simulator in the GUI interpreter, ``--in-process``) and
``process`` (worker and simulator in a child process, the default). Prints medians of the loop's
own rate and p99 jitter (from its snapshots), overruns, frames shown per second, plot refresh
rate, snapshot-to-paint latency (``Snapshot.t`` is the child's ``perf_counter``, i.e.
CLOCK_MONOTONIC, comparable across processes), CPU of the GUI and of the child process, RSS
drift of both, and the process/inprocess ratios.
Targets: loop 500 Hz with p99 jitter < 1 ms, video 30 frames/s at 1280x720, latency < 50 ms,
plots >= 30 Hz, CPU < 1 core per process, RSS flat.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# Qt is imported inside functions: the spawned control process re-imports this module as
# ``__mp_main__`` and must stay free of Qt.

_TICK = os.sysconf("SC_CLK_TCK")
_PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_mb(pid: int | None = None) -> float:
    with open(f"/proc/{pid or 'self'}/statm") as f:
        return int(f.read().split()[1]) * _PAGE / 2**20


def cpu_s(pid: int) -> float:
    """utime + stime of ``pid`` in seconds (all its threads)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _TICK


def pct(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def med(values: list[float]) -> float:
    return statistics.median(values) if values else float("nan")


def run_for(app, seconds: float) -> None:
    from PySide6.QtCore import QTimer

    QTimer.singleShot(int(seconds * 1000), lambda: app.exit(0))  # quit() would close windows
    app.exec()


class LoopProbe:
    """Collects the worker's own loop statistics from every snapshot."""

    def __init__(self) -> None:
        self.rate: list[float] = []
        self.p50: list[float] = []
        self.p99: list[float] = []
        self.overruns: list[int] = []
        self.safe_stops: set[str] = set()

    def add(self, snaps) -> None:
        for s in snaps:
            self.rate.append(s.loop.rate_hz)
            self.p50.append(s.loop.jitter_p50_ms)
            self.p99.append(s.loop.jitter_p99_ms)
            self.overruns.append(s.loop.overruns)
            if s.safe_stop is not None:
                self.safe_stops.add(f"{s.safe_stop.cause.value}: {s.safe_stop.detail}")

    def overrun_count(self) -> int:
        return self.overruns[-1] - self.overruns[0] if self.overruns else 0


def baseline(app, config, camera_spec: str, seconds: float) -> dict:
    from PySide6.QtCore import QTimer

    from ppcm_gui.app import ConsoleOptions, Session
    from ppcm_gui.devices.camera import CameraThread, open_camera
    from ppcm_gui.widgets.bridge import WorkerBridge

    bridge = WorkerBridge()
    session = Session(config, ConsoleOptions(in_process=True), bridge)
    cam = CameraThread(open_camera(camera_spec))
    cam.start()
    session.connect()
    probe = LoopProbe()
    timer = QTimer()
    timer.timeout.connect(lambda: probe.add(bridge.poll()))
    timer.start(30)
    run_for(app, 2.0)  # warm-up
    probe.__init__()
    c0, w0 = time.process_time(), time.perf_counter()
    run_for(app, seconds)
    cpu = (time.process_time() - c0) / (time.perf_counter() - w0)
    timer.stop()
    session.disconnect()
    cam.stop()
    return {"probe": probe, "cpu": cpu}


def make_paint_probe(bridge):
    """Snapshot-to-paint latency: newest snapshot's worker time to the plot's paint event."""
    from PySide6.QtCore import QEvent, QObject

    class PaintProbe(QObject):
        def __init__(self) -> None:
            super().__init__()
            self.latency: list[float] = []
            self._seen = -1

        def eventFilter(self, obj, event) -> bool:
            if event.type() == QEvent.Type.Paint:
                snap = bridge.latest
                if snap is not None and snap.seq != self._seen:
                    self._seen = snap.seq
                    self.latency.append(time.perf_counter() - snap.t)
            return False

    return PaintProbe()


def console_run(
    app, config, camera_spec: str, seconds: float, *, in_process: bool, child_nice: int
) -> dict:
    from PySide6.QtCore import QTimer

    from ppcm_gui.app import Console, ConsoleOptions

    tmp = Path(tempfile.mkdtemp(prefix="bench_gui_"))
    console = Console(
        config,
        ConsoleOptions(
            camera=camera_spec,
            settings_path=tmp / "s.ini",
            capture_dir=tmp,
            in_process=in_process,
            child_nice=child_nice,
        ),
    )
    child = None if in_process else console.session.worker.pid
    w = console.window
    w.resize(1600, 1000)
    w.show()
    probe = LoopProbe()
    console.bridge.safeStopChanged.connect(
        lambda s: s is not None and probe.safe_stops.add(f"{s.cause.value}: {s.detail}")
    )
    paint = make_paint_probe(console.bridge)
    w.tensions.graphics.viewport().installEventFilter(paint)
    last_seq = [-1]

    def sample() -> None:  # the worker's loop stats, once per new snapshot
        snap = console.bridge.latest
        if snap is not None and snap.seq != last_seq[0]:
            last_seq[0] = snap.seq
            probe.add([snap])

    sampler = QTimer()
    sampler.timeout.connect(sample)
    sampler.start(20)
    run_for(app, 3.0)  # warm-up
    probe.__init__()
    paint.latency.clear()
    rss = [rss_mb()]
    rss_child = [rss_mb(child)] if child else []
    c0, w0 = time.process_time(), time.perf_counter()
    cc0 = cpu_s(child) if child else 0.0
    fps, plot_hz = [], []
    end = w0 + seconds
    while time.perf_counter() < end:
        f0, p0, t0 = w.video.frames_shown, w.tensions.updates, time.perf_counter()
        run_for(app, min(5.0, max(0.5, end - time.perf_counter())))
        dt = time.perf_counter() - t0
        fps.append((w.video.frames_shown - f0) / dt)
        plot_hz.append((w.tensions.updates - p0) / dt)
        rss.append(rss_mb())
        if child:
            rss_child.append(rss_mb(child))
    wall = time.perf_counter() - w0
    sampler.stop()
    cpu = (time.process_time() - c0) / wall
    cpu_child = (cpu_s(child) - cc0) / wall if child else float("nan")
    w.close()
    console.shutdown()
    return {
        "probe": probe,
        "cpu": cpu,
        "cpu_child": cpu_child,
        "fps": fps,
        "plot_hz": plot_hz,
        "latency": [x * 1000 for x in paint.latency],
        "rss": rss,
        "rss_child": rss_child,
    }


def report(base: dict, runs: dict[str, dict]) -> None:
    modes = list(runs)
    both = len(modes) == 2

    def row(name: str, values: list[float], fmt: str = "{:9.2f}", target: str = "") -> None:
        cells = "".join(fmt.format(v) for v in values)
        ratio = ""
        if both:
            a, b = values[-2], values[-1]
            ok = a == a and b == b and a != 0  # not nan, no division by zero
            ratio = f"{b / a:11.2f}" if ok else f"{'-':>11}"
        print(f"{name:<26}{cells}{ratio}  {target}")

    bp = base["probe"]
    head = "".join(f"{m:>11}" for m in ["baseline", *modes])
    print(f"{'metric (median)':<24}{head}" + (f"{'proc/inpr':>11}" if both else ""))
    probes = [runs[m]["probe"] for m in modes]
    row("loop rate Hz", [med(bp.rate)] + [med(p.rate) for p in probes], "{:11.1f}", "(500)")
    row("loop jitter p50 ms", [med(bp.p50)] + [med(p.p50) for p in probes], "{:11.3f}")
    row(
        "loop jitter p99 ms",
        [med(bp.p99)] + [med(p.p99) for p in probes],
        "{:11.3f}",
        "(< 1)",
    )
    row(
        "loop jitter p99 ms, max",
        [max(bp.p99, default=float("nan"))] + [max(p.p99, default=float("nan")) for p in probes],
        "{:11.3f}",
    )
    row(
        "loop overruns",
        [bp.overrun_count()] + [p.overrun_count() for p in probes],
        "{:11.0f}",
    )
    nan = float("nan")
    row("video frames shown/s", [nan] + [med(runs[m]["fps"]) for m in modes], "{:11.1f}", "(30)")
    row("plot refresh Hz", [nan] + [med(runs[m]["plot_hz"]) for m in modes], "{:11.1f}", "(>=30)")
    row(
        "snapshot-to-paint ms",
        [nan] + [med(runs[m]["latency"]) for m in modes],
        "{:11.1f}",
        "(< 50)",
    )
    row(
        "snapshot-to-paint p99 ms",
        [nan] + [pct(runs[m]["latency"], 0.99) for m in modes],
        "{:11.1f}",
    )
    row(
        "CPU cores, GUI process",
        [base["cpu"]] + [runs[m]["cpu"] for m in modes],
        "{:11.2f}",
        "(< 1)",
    )
    row("CPU cores, child process", [nan] + [runs[m]["cpu_child"] for m in modes], "{:11.2f}")
    row(
        "CPU cores, total",
        [base["cpu"]]
        + [runs[m]["cpu"] + (runs[m]["cpu_child"] if m == "process" else 0.0) for m in modes],
        "{:11.2f}",
    )
    for m in modes:
        r = runs[m]
        line = f"RSS MB {m:<10} GUI {r['rss'][0]:.0f} -> {r['rss'][-1]:.0f}"
        line += f" ({r['rss'][-1] - r['rss'][0]:+.1f})"
        if r["rss_child"]:
            c = r["rss_child"]
            line += f"; child {c[0]:.0f} -> {c[-1]:.0f} ({c[-1] - c[0]:+.1f})"
        print(line)
    stops = {m: sorted(runs[m]["probe"].safe_stops) for m in modes if runs[m]["probe"].safe_stops}
    if bp.safe_stops or stops:
        print(f"safe stops: baseline {sorted(bp.safe_stops)}  {stops}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--camera", default="test:1280x720@30")
    p.add_argument("--mode", choices=("both", "process", "inprocess"), default="both")
    p.add_argument("--child-nice", type=int, default=0, help="niceness change of the child")
    args = p.parse_args()
    if not -20 <= args.child_nice <= 19:
        print(f"--child-nice {args.child_nice}: out of range, allowed [-20, 19]", file=sys.stderr)
        return 2
    if not 5 <= args.seconds <= 3600:
        print(f"--seconds {args.seconds}: out of range, allowed [5, 3600]", file=sys.stderr)
        return 2
    from PySide6.QtWidgets import QApplication

    from ppcm_gui.core.config import load_config
    from ppcm_gui.widgets.theme import apply_theme

    app = QApplication.instance() or QApplication([])
    apply_theme(app)
    config = load_config(use_user_file=False)
    print(
        f"cpus: {os.cpu_count()}, load average: {os.getloadavg()[0]:.2f}, {args.seconds:.0f} s,"
        f" child nice {args.child_nice:+d}"
    )
    base = baseline(app, config, args.camera, max(5.0, args.seconds / 4))
    modes = ["inprocess", "process"] if args.mode == "both" else [args.mode]
    runs = {
        m: console_run(
            app,
            config,
            args.camera,
            args.seconds,
            in_process=m == "inprocess",
            child_nice=args.child_nice,
        )
        for m in modes
    }
    report(base, runs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
