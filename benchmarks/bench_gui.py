"""Console speed with the simulator, camera and every plot live (offscreen).

    .venv/bin/python benchmarks/bench_gui.py [--seconds 60] [--camera test:1280x720@30]

Phase 1 (baseline, same process): simulator + control worker + camera thread, snapshots
drained by a bare timer, no window. Phase 2: the full console window. Prints medians of frames
shown per second, snapshot-to-paint latency, plot refresh rate, the control loop's own rate and
p99 jitter (from its snapshots), process CPU and RSS drift, and the GUI/baseline ratios.
Targets: video 30 frames/s at 1280x720, latency < 50 ms, plots >= 30 Hz, loop 500 Hz with
p99 jitter < 1 ms, CPU < 1 core, RSS flat.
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

from PySide6.QtCore import QEvent, QObject, QTimer
from PySide6.QtWidgets import QApplication

from ppcm_gui.app import Console, ConsoleOptions, Session
from ppcm_gui.bridge import WorkerBridge
from ppcm_gui.config import load_config
from ppcm_gui.devices.camera import CameraThread, open_camera
from ppcm_gui.widgets.theme import apply_theme


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def pct(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def run_for(app: QApplication, seconds: float) -> None:
    QTimer.singleShot(int(seconds * 1000), lambda: app.exit(0))  # quit() would close windows
    app.exec()


class LoopProbe:
    """Collects the worker's own loop statistics from every snapshot."""

    def __init__(self) -> None:
        self.rate: list[float] = []
        self.p99: list[float] = []
        self.overruns: list[int] = []
        self.safe_stops: set[str] = set()

    def add(self, snaps) -> None:
        for s in snaps:
            self.rate.append(s.loop.rate_hz)
            self.p99.append(s.loop.jitter_p99_ms)
            self.overruns.append(s.loop.overruns)
            if s.safe_stop is not None:
                self.safe_stops.add(f"{s.safe_stop.cause.value}: {s.safe_stop.detail}")


def baseline(app, config, camera_spec: str, seconds: float) -> dict:
    bridge = WorkerBridge()
    session = Session(config, ConsoleOptions(), bridge)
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


class PaintProbe(QObject):
    """Snapshot-to-paint latency: newest snapshot's worker time to the plot's paint event."""

    def __init__(self, bridge: WorkerBridge) -> None:
        super().__init__()
        self.bridge = bridge
        self.latency: list[float] = []
        self._seen = -1

    def eventFilter(self, obj, event) -> bool:
        if event.type() == QEvent.Type.Paint:
            snap = self.bridge.latest
            if snap is not None and snap.seq != self._seen:
                self._seen = snap.seq
                self.latency.append(time.perf_counter() - snap.t)
        return False


def console_run(app, config, camera_spec: str, seconds: float) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="bench_gui_"))
    console = Console(
        config,
        ConsoleOptions(camera=camera_spec, settings_path=tmp / "s.ini", capture_dir=tmp),
    )
    w = console.window
    w.resize(1600, 1000)
    w.show()
    probe = LoopProbe()
    console.bridge.safeStopChanged.connect(
        lambda s: s is not None and probe.safe_stops.add(f"{s.cause.value}: {s.detail}")
    )
    paint = PaintProbe(console.bridge)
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
    frames0, plots0 = w.video.frames_shown, w.tensions.updates
    rss = [rss_mb()]
    c0, w0 = time.process_time(), time.perf_counter()
    fps, plot_hz = [], []
    end = w0 + seconds
    while time.perf_counter() < end:
        f0, p0, t0 = w.video.frames_shown, w.tensions.updates, time.perf_counter()
        run_for(app, min(5.0, max(0.5, end - time.perf_counter())))
        dt = time.perf_counter() - t0
        fps.append((w.video.frames_shown - f0) / dt)
        plot_hz.append((w.tensions.updates - p0) / dt)
        rss.append(rss_mb())
    wall = time.perf_counter() - w0
    sampler.stop()
    cpu = (time.process_time() - c0) / wall
    out = {
        "probe": probe,
        "cpu": cpu,
        "fps": fps,
        "plot_hz": plot_hz,
        "latency": paint.latency,
        "rss": rss,
        "frames": w.video.frames_shown - frames0,
        "plots": w.tensions.updates - plots0,
        "wall": wall,
    }
    w.close()
    console.shutdown()
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--camera", default="test:1280x720@30")
    args = p.parse_args()
    if not 5 <= args.seconds <= 3600:
        print(f"--seconds {args.seconds}: out of range, allowed [5, 3600]", file=sys.stderr)
        return 2
    app = QApplication.instance() or QApplication([])
    apply_theme(app)
    config = load_config(use_user_file=False)
    print(f"cpus: {os.cpu_count()}, load average: {os.getloadavg()[0]:.2f}")
    base = baseline(app, config, args.camera, max(5.0, args.seconds / 4))
    gui = console_run(app, config, args.camera, args.seconds)
    bp, gp = base["probe"], gui["probe"]
    lat = [x * 1000 for x in gui["latency"]]
    b99, g99 = statistics.median(bp.p99), statistics.median(gp.p99)
    print(f"video frames shown/s   median {statistics.median(gui['fps']):6.1f}  (target 30)")
    print(f"plot refresh Hz        median {statistics.median(gui['plot_hz']):6.1f}  (target >= 30)")
    print(
        f"snapshot-to-paint ms   median {statistics.median(lat):6.1f}  p95 {pct(lat, 0.95):.1f}"
        f"  p99 {pct(lat, 0.99):.1f}  (target < 50)"
    )
    print(
        f"loop rate Hz           median {statistics.median(gp.rate):6.1f}  baseline "
        f"{statistics.median(bp.rate):.1f}  (target 500)"
    )
    print(
        f"loop jitter p99 ms     median {g99:6.2f}  baseline {b99:.2f}  ratio {g99 / b99:.2f}"
        "  (target < 1)"
    )
    print(
        f"loop overruns          gui {gp.overruns[-1] - gp.overruns[0]}"
        f"  baseline {bp.overruns[-1] - bp.overruns[0]}"
    )
    print(
        f"process CPU cores      gui {gui['cpu']:.2f}  baseline {base['cpu']:.2f}"
        f"  ratio {gui['cpu'] / base['cpu']:.2f}  (target < 1)"
    )
    rss = gui["rss"]
    print(
        f"RSS MB                 start {rss[0]:.0f}  end {rss[-1]:.0f}"
        f"  drift {rss[-1] - rss[0]:+.1f}"
    )
    if bp.safe_stops or gp.safe_stops:
        print(f"safe stops: baseline {sorted(bp.safe_stops)}  gui {sorted(gp.safe_stops)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
