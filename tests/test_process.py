"""``WorkerProcess``: the control loop + simulator in a child process behind a proxy.

One child serves the round-trip tests (spawning costs about a second); the death, orphan and
start-up tests each spawn their own. Liveness checks read ``/proc`` so a zombie counts as dead
only once it has been reaped by us (our children) or exited (orphans, reaped by init).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from PySide6.QtCore import Qt

from ppcm_gui.control.process import SIMULATOR_CALLS, WorkerProcess, WorkerProcessError
from ppcm_gui.control.startup import StationSpec
from ppcm_gui.core import commands as cmd
from ppcm_gui.core.config import load_config
from ppcm_gui.core.snapshot import SafeStopCause
from ppcm_gui.core.station import StationFault
from ppcm_gui.devices.sim.plant import PlantFault

CONFIG = load_config(use_user_file=False)
WAIT_S = 20.0
ROOT = Path(__file__).resolve().parent.parent


def wait_for(pred, timeout: float = WAIT_S, step: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(step)
    return bool(pred())


def pid_state(pid: int) -> str:
    """'' when no such process, else the /proc state letter (Z = zombie)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return ""
    return stat.rsplit(")", 1)[1].split()[0]


def newest(worker: WorkerProcess):
    worker.drain_snapshots()
    assert wait_for(lambda: worker.latest_snapshot() is not None)
    return worker.latest_snapshot()


def clear_safe_stop(worker: WorkerProcess) -> None:
    """A loaded CI box can miss a heartbeat at start-up; acknowledge that and go on."""
    for _ in range(10):
        snap = worker.latest_snapshot()
        if snap is not None and snap.safe_stop is None:
            return
        worker.send(cmd.AcknowledgeSafeStop())
        time.sleep(0.3)


@pytest.fixture(scope="module")
def proc():
    w = WorkerProcess(CONFIG, StationSpec(seed=3))
    w.start()
    yield w
    w.stop()


def test_starts_on_the_simulator_and_streams_snapshots(proc):
    assert proc.is_alive() and proc.has_simulator and "simulator" in proc.description
    assert proc.pid != os.getpid() and pid_state(proc.pid) not in ("", "Z")
    first = newest(proc)
    assert wait_for(lambda: proc.latest_snapshot().seq > first.seq + 5)
    snaps = proc.drain_snapshots() or [proc.latest_snapshot()]
    seqs = [s.seq for s in snaps]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    assert snaps[-1].backend == proc.description
    assert snaps[-1].samples.tension_n.shape[1] == 9


def test_commands_round_trip_and_measured_shape_matches_ground_truth(proc):
    newest(proc)
    clear_safe_stop(proc)
    k0 = float(proc.latest_snapshot().configuration[2, 0])
    rate = 0.5 * CONFIG.control.kappa_rate_max_per_mm_s
    t_end = time.monotonic() + WAIT_S
    while time.monotonic() < t_end:  # dead-man refresh, as the GUI does at 25 Hz
        proc.send(cmd.SetSectionVelocity(2, kappa_dot=rate))
        time.sleep(0.04)
        # well past the asserted 0.003: the estimate's noise (~1e-4 /mm) must not decide it
        # (with the compliance feed-forward nothing keeps moving after the stop)
        if float(proc.latest_snapshot().configuration[2, 0]) > k0 + 0.004:
            break
    proc.send(cmd.StopMotion())
    time.sleep(0.5)
    snap = newest(proc)
    assert float(snap.configuration[2, 0]) > k0 + 0.003
    truth = np.asarray(proc.simulator_call("sim_configuration"))
    assert truth.shape == (3, 3)
    # the controller's estimate and the plant agree on the distal curvature the command made
    assert truth[2, 0] == pytest.approx(float(snap.configuration[2, 0]), abs=2e-3)


def test_emergency_stop_latches_and_acknowledge_clears_through_the_pipe(proc):
    newest(proc)
    clear_safe_stop(proc)
    proc.send(cmd.EmergencyStop("from the test"))
    assert wait_for(lambda: proc.latest_snapshot().safe_stop is not None)
    stop = proc.latest_snapshot().safe_stop
    assert stop.cause is SafeStopCause.EMERGENCY_STOP and stop.detail == "from the test"
    proc.send(cmd.AcknowledgeSafeStop())
    assert wait_for(lambda: proc.latest_snapshot().safe_stop is None)


def test_fault_injection_and_refusals_via_simulator_call(proc):
    newest(proc)
    proc.simulator_call("inject_plant_fault", PlantFault.PRESSURE_LOSS)
    try:
        assert wait_for(
            lambda: bool(proc.latest_snapshot().station_faults & StationFault.PRESSURE_LOW)
        )
    finally:
        proc.simulator_call("clear_plant_fault", PlantFault.PRESSURE_LOSS)
    with pytest.raises(ValueError, match="tendon"):  # the plant's own range check, re-raised
        proc.simulator_call("inject_plant_fault", PlantFault.TENDON_BREAK, 42)
    with pytest.raises(ValueError, match="percent"):
        proc.simulator_call("inject_frame_loss", 250.0)
    with pytest.raises(ValueError, match=r"'stop'.*allowed"):
        proc.simulator_call("stop")
    assert "inject_plant_fault" in SIMULATOR_CALLS and "stop" not in SIMULATOR_CALLS
    assert proc.is_alive()
    stats = proc.simulator_call("sim_stats")
    assert stats["periods"] > 0


def test_drain_never_blocks_and_the_deque_is_bounded(proc):
    newest(proc)
    t0 = time.perf_counter()
    for _ in range(1000):
        proc.drain_snapshots()
    assert (time.perf_counter() - t0) / 1000 < 0.01  # a lock and a list, not a pipe read
    time.sleep(0.3)
    assert len(proc.drain_snapshots()) <= 256


def test_sigkill_of_the_child_is_detected_by_the_bridge(qtbot):
    # Detection is by the pipe's EOF and the child's exit status, not by a timeout; how fast it
    # is on a given host is a benchmark figure, not a test (the bound below is a deadlock guard).
    from ppcm_gui.widgets.bridge import WorkerBridge

    w = WorkerProcess(CONFIG)
    w.start()
    bridge = WorkerBridge(w)
    died: list[float] = []
    bridge.workerDied.connect(lambda: died.append(time.monotonic()))
    try:
        qtbot.waitUntil(lambda: bool(bridge.poll()) or bridge.latest is not None, timeout=20000)
        pid = w.pid
        t_kill = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        qtbot.waitUntil(lambda: (bridge.poll() is not None) and bool(died), timeout=20000)
        assert died[0] >= t_kill and not w.is_alive()
        assert "killed by SIGKILL" in w.exit_reason
        with pytest.raises(WorkerProcessError, match="not running"):
            w.send(cmd.StopMotion())
        assert bridge.send(cmd.StopMotion()) is False  # the bridge counts it, nothing raised
    finally:
        w.stop()
    assert pid_state(pid) == ""  # reaped: no zombie


def niceness(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[16])


def test_stop_is_clean_and_idempotent():
    before = set(threading.enumerate())
    w = WorkerProcess(CONFIG, nice=3)  # lowering the priority is always permitted
    w.start()
    pid = w.pid
    assert niceness(pid) == min(19, os.getpriority(os.PRIO_PROCESS, 0) + 3)
    assert wait_for(lambda: w.latest_snapshot() is not None)
    w.stop()  # returns once the child has exited (it would hang here otherwise)
    w.stop()
    assert not w.is_alive() and w.exit_reason == "stopped by the console"
    assert pid_state(pid) == ""
    assert wait_for(lambda: set(threading.enumerate()) <= before, timeout=5.0)


def test_start_up_failure_raises_the_childs_error_and_leaves_nothing():
    w = WorkerProcess(CONFIG, StationSpec(bitrate=5))
    with pytest.raises(ValueError, match=r"bitrate = 5.*allowed"):
        w.start()
    assert not w.is_alive() and "start-up failed" in w.exit_reason
    assert w._process is None or w._process._closed  # joined and released


def _script(body: str) -> str:
    """A console-side program around ``body`` (the spawn idiom needs the main guard)."""
    head = [
        "import sys, time",
        f"sys.path.insert(0, {str(ROOT)!r})",
        "from ppcm_gui.core.config import load_config",
        "from ppcm_gui.control.process import WorkerProcess",
        "",
        "def main():",
    ]
    tail = ["", 'if __name__ == "__main__":', "    main()", ""]
    return "\n".join([*head, textwrap.indent(textwrap.dedent(body), "    "), *tail])


def test_child_ends_when_the_console_process_dies(tmp_path):
    """Parent-death watch: SIGKILL the GUI-side process; the child stops on pipe EOF."""
    script = tmp_path / "orphan.py"
    script.write_text(
        _script(
            """
            w = WorkerProcess(load_config(use_user_file=False))
            w.start()
            print(w.pid, flush=True)
            time.sleep(120)
            """
        )
    )
    parent = subprocess.Popen(
        [sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        child = int(parent.stdout.readline())
        assert pid_state(child) not in ("", "Z")
        parent.kill()
        parent.wait(10)
        assert wait_for(lambda: pid_state(child) in ("", "Z"), timeout=5.0), pid_state(child)
        # the child inherited the stderr pipe: it says why it stopped, after stopping the loop
        err = parent.stderr.read()
        assert "console process gone" in err and "loop stopped, robot held" in err, err
    finally:
        parent.kill()
        parent.wait(10)
        parent.stdout.close()
        parent.stderr.close()


def test_child_ends_when_the_proxy_is_dropped_without_stop(tmp_path):
    """Interpreter exit without stop(): no hang, no resource_tracker warning, child gone."""
    script = tmp_path / "drop.py"
    script.write_text(
        _script(
            """
            w = WorkerProcess(load_config(use_user_file=False))
            w.start()
            print(w.pid, flush=True)
            """
        )
    )
    run = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    child = int(run.stdout.split()[0])
    assert wait_for(lambda: pid_state(child) in ("", "Z"), timeout=5.0)
    assert "resource_tracker" not in run.stderr and "leaked" not in run.stderr, run.stderr


def test_stop_in_a_fresh_interpreter_prints_no_warnings(tmp_path):
    script = tmp_path / "clean.py"
    script.write_text(
        _script(
            """
            w = WorkerProcess(load_config(use_user_file=False))
            w.start()
            time.sleep(0.5)
            w.stop()
            print(w.exit_reason)
            """
        )
    )
    run = subprocess.run(
        [sys.executable, "-W", "error::ResourceWarning", str(script)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "stopped by the console"
    assert run.stderr.strip() == "", run.stderr


# ---------------------------------------------------------------------------- the GUI on it

# Real processes on the wall clock: on a host loaded far beyond two hogs (CI beside other jobs)
# the simulator process is starved and motion pauses on stale feedback many times over; a bend
# of 0.002 /mm then took more than 20 s. The conditions are waited for, never timed.
LIVE_TIMEOUT_MS = 90_000


def test_console_on_the_worker_process_bends_and_closes_the_child(qapp_theme, qtbot, tmp_path):
    from ppcm_gui.app import Console, ConsoleOptions
    from ppcm_gui.devices.camera_pattern import TestPatternSource

    console = Console(
        CONFIG,
        # free space: the plumbing is under test (in a scene's port nothing may bend yet)
        ConsoleOptions(
            settings_path=tmp_path / "s.ini", capture_dir=tmp_path / "caps", scene="none"
        ),
        camera_source=TestPatternSource(320, 180, 15),
    )
    w = console.window
    try:
        worker = console.session.worker
        assert isinstance(worker, WorkerProcess) and console.session.handle is None
        pid = worker.pid
        w.show()
        qtbot.waitUntil(lambda: console.bridge.latest is not None, timeout=LIVE_TIMEOUT_MS)
        clear_safe_stop(worker)
        qtbot.wait(100)
        qtbot.keyClick(w, Qt.Key.Key_3)
        k0 = float(console.bridge.latest.configuration[2, 0])
        qtbot.keyPress(w, Qt.Key.Key_W)
        qtbot.waitUntil(
            lambda: float(console.bridge.latest.configuration[2, 0]) > k0 + 0.002,
            timeout=LIVE_TIMEOUT_MS,
        )
        qtbot.keyRelease(w, Qt.Key.Key_W)
        # the simulated endoscope's pose: the plant's true tip, through the child, near the
        # measured one (the estimate tracks the plant) but not the snapshot's copy of it
        poses: list = []  # a loaded host may miss the 0.25 s bound: it backs off and retries
        qtbot.waitUntil(
            lambda: poses.append(console.true_pose()) or poses[-1] is not None,
            timeout=LIVE_TIMEOUT_MS,
        )
        true = poses[-1]
        measured = console.bridge.latest.tip_pose
        assert np.linalg.norm(true[:3, 3] - measured[:3, 3]) < 5.0
        found = [a for a in w.sim_menu.actions() if a.text() == "Pressure loss"]
        assert w.sim_menu.isEnabled() and found
        found[0].trigger()
        qtbot.waitUntil(
            lambda: "pressure" in w.status.faults.text().lower(), timeout=LIVE_TIMEOUT_MS
        )
    finally:
        w.close()
        console.shutdown()
    assert not worker.is_alive() and pid_state(pid) == ""


def test_bad_arguments_are_refused_with_the_value_and_range():
    with pytest.raises(ValueError, match=r"startup_timeout = 0.*\[0\.1, 600\]"):
        WorkerProcess(CONFIG, startup_timeout=0)
    w = WorkerProcess(CONFIG)
    with pytest.raises(ValueError, match=r"timeout = -1.*\[0\.1, 60\]"):
        w.stop(-1)
    w.stop()  # never started: nothing to do
    assert not w.is_alive()
    with pytest.raises(WorkerProcessError, match="no simulator"):
        w.simulator_call("sim_stats")


def test_cli_defaults_to_the_child_process_and_offers_in_process():
    from ppcm_gui.app import ConsoleOptions, Session, build_parser

    assert build_parser().parse_args([]).in_process is False
    assert build_parser().parse_args(["--in-process"]).in_process is True
    assert not Session(CONFIG, ConsoleOptions(), bridge=None).in_process
    assert Session(CONFIG, ConsoleOptions(in_process=True), bridge=None).in_process
    injected = Session(CONFIG, ConsoleOptions(), bridge=None, make_worker=lambda *a, **k: None)
    assert injected.in_process  # fakes are in-process objects by nature
