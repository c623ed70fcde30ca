"""Shared fixtures: Qt offscreen (set before any Qt import), a fake control worker, temp settings.

``FakeWorker`` publishes plausible snapshots from its own thread at the snapshot rate with
control-rate ``samples``: a first-order plant integrates the commanded section velocity (with
the dead-man timeout), so GUI tests can check "press a key, the section bends" without the
real loop. Tests that need the real worker and simulator use ``sim_console``.
"""

from __future__ import annotations

import dataclasses
import os

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
# A workstation's own python-can configuration (~/.canrc, CAN_INTERFACE) must not send the
# tests, or the consoles they start in subprocesses, to real hardware.
os.environ.setdefault("PPCM_PYTHON_CAN_CONFIG", "0")
# The SecOC pairing key (devices/secoc.py) of the tests' robot: never the user's own file.
if "PPCM_STATION_KEY" not in os.environ:
    import tempfile

    os.environ["PPCM_STATION_KEY"] = os.path.join(
        tempfile.mkdtemp(prefix="ppcm-test-key-"), "station.key"
    )

import math
import threading
import time
from collections import deque

import numpy as np
import pytest
from hypothesis import settings

from ppcm_gui.core import commands as cmd
from ppcm_gui.core.config import load_config
from ppcm_gui.core.snapshot import (
    CalibrationState,
    CalibrationView,
    GripperView,
    LoopStats,
    SafeStop,
    SafeStopCause,
    Samples,
    Snapshot,
    TubeStatus,
)
from ppcm_gui.core.station import GripperState, LinkHealth, StationFault

# CI (CI=true) runs every property test on hypothesis' fixed, derandomised examples, so a green
# run is reproducible; developers' runs keep exploring new examples (and their database).
settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def simple_shape(c: np.ndarray, per_section: int = 16) -> np.ndarray:
    """Planar-arc backbone (3, n, 3) chained without rotation: enough for view tests."""
    out = np.zeros((3, per_section, 3))
    base = np.zeros(3)
    for i in range(3):
        kappa, phi, s = c[i]
        u = np.linspace(0.0, s, per_section)
        if abs(kappa) < 1e-9:
            r, z = np.zeros_like(u), u
        else:
            r, z = (1 - np.cos(kappa * u)) / kappa, np.sin(kappa * u) / kappa
        out[i] = base + np.stack([r * math.cos(phi), r * math.sin(phi), z], axis=1)
        base = out[i, -1]
    return out


class FakeWorker:
    """Thread-safe stand-in for ControlWorker with the same public surface."""

    def __init__(self, config=None, *, rate_hz: float = 500.0, snapshot_hz: float = 50.0):
        self.config = config or load_config(use_user_file=False)
        self.rate_hz = rate_hz
        self.snapshot_hz = snapshot_hz
        self.commands: list = []
        self._lock = threading.Lock()
        self._snaps: deque[Snapshot] = deque(maxlen=256)
        self._latest: Snapshot | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.c = np.zeros((3, 3))
        self.c[:, 2] = [s.s_min_mm for s in self.config.sections]
        self.cdot = np.zeros((3, 3))
        self._cdot_t = 0.0
        self.tension = np.full(9, self.config.control.tension_ref_n)
        self.safe_stop: SafeStop | None = None
        self.faults = StationFault.NONE
        self.seq = 0
        self.stopped = False
        self.calibration = CalibrationView(CalibrationState.CALIBRATED, 1.0, "", None)
        self.clearance = None  # a ClearanceView: the guard's view (None: no engine model)

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="fake-worker", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self.stopped = True

    def is_alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def send(self, command) -> None:
        with self._lock:
            self.commands.append(command)
            now = time.perf_counter()
            if isinstance(command, cmd.SetSectionVelocity):
                self.cdot[:] = 0.0
                self.cdot[command.section] = (command.kappa_dot, command.phi_dot, command.s_dot)
                self._cdot_t = now
            elif isinstance(command, cmd.StopMotion):
                self.cdot[:] = 0.0
            elif isinstance(command, cmd.EmergencyStop):
                self.cdot[:] = 0.0
                self.safe_stop = SafeStop(SafeStopCause.EMERGENCY_STOP, command.reason, now)
            elif isinstance(command, cmd.AcknowledgeSafeStop):
                self.safe_stop = None
            elif isinstance(command, cmd.ClearanceOverride) and self.clearance is not None:
                self.clearance = dataclasses.replace(self.clearance, override=command.enabled)
            elif isinstance(command, cmd.StartCalibration):
                self.calibration = CalibrationView(
                    CalibrationState.RUNNING, 0.0, "tensioning", None
                )
            elif isinstance(command, cmd.CancelCalibration):
                self.calibration = CalibrationView(
                    CalibrationState.CANCELLED, 0.0, "cancelled", None
                )

    def drain_snapshots(self) -> list[Snapshot]:
        with self._lock:
            out = list(self._snaps)
            self._snaps.clear()
        return out

    def latest_snapshot(self) -> Snapshot | None:
        return self._latest

    def _run(self) -> None:
        k = max(1, round(self.rate_hz / self.snapshot_hz))
        dt = 1.0 / self.rate_hz
        t = time.perf_counter()
        while not self._stop.wait(k * dt):
            ts, tens, kap = [], [], []
            with self._lock:
                for _ in range(k):
                    t += dt
                    if time.perf_counter() - self._cdot_t > cmd.VELOCITY_TIMEOUT_S:
                        self.cdot[:] = 0.0
                    if self.safe_stop is None:
                        self.c += self.cdot * dt
                    ts.append(t)
                    tens.append(self.tension.copy())
                    kap.append(self.c[:, 0].copy())
                self.seq += 1
                cal = self.calibration
                if cal.state is CalibrationState.RUNNING:
                    self.calibration = CalibrationView(
                        cal.state, min(0.99, cal.progress + 0.01), cal.message, None
                    )
                snap = self._snapshot(np.array(ts), np.array(tens), np.array(kap))
                self._snaps.append(snap)
                self._latest = snap

    def _snapshot(self, ts, tens, kap) -> Snapshot:
        pose = np.eye(4)
        pose[:3, 3] = simple_shape(self.c)[2, -1]
        return Snapshot(
            seq=self.seq,
            t=float(ts[-1]),
            configuration=_ro(self.c),
            commanded=_ro(self.c),
            velocity_cmd=_ro(self.cdot),
            tip_pose=_ro(pose),
            tendon_tension_n=_ro(self.tension),
            tendon_position_mm=_ro(np.zeros(9)),
            tendon_velocity_mm_s=_ro(np.zeros(9)),
            samples=Samples(_ro(ts), _ro(tens), _ro(kap), _ro(kap)),
            grippers=GripperView(
                (GripperState.CLOSED,) * 4,
                1,
                50.0,
                0.6,
                (TubeStatus.FIXED,) * 3,
                "",
            ),
            calibration=self.calibration,
            safe_stop=self.safe_stop,
            station_faults=self.faults,
            link=LinkHealth(True, 0.003, 100, 100, description="fake"),
            loop=LoopStats(self.rate_hz, 0.01, 0.05, 50.0, 0),
            compensation=True,
            backend="fake worker",
            clearance=self.clearance,
        )


class FakeHandle:
    def __init__(self) -> None:
        self.station = object()
        self.simulator = None
        self.description = "fake station"
        self.closed = False

    def close(self) -> None:
        self.closed = True


@pytest.fixture
def config():
    return load_config(use_user_file=False)


@pytest.fixture
def settings_path(tmp_path):
    return tmp_path / "settings.ini"


@pytest.fixture(scope="session")
def qapp_theme(qapp):
    from ppcm_gui.widgets.theme import apply_theme

    apply_theme(qapp)
    return qapp


@pytest.fixture(scope="class")
def shared_fake_console(qapp_theme, tmp_path_factory):
    """One console on a FakeWorker and the test pattern (no CAN, no simulator) per test class;
    ``fake_console`` resets its state before each test."""
    from ppcm_gui.app import Console, ConsoleOptions
    from ppcm_gui.devices.camera_pattern import TestPatternSource

    config = load_config(use_user_file=False)
    tmp_path = tmp_path_factory.mktemp("fake_console")
    settings_path = tmp_path / "settings.ini"
    workers: list[FakeWorker] = []

    def make_worker(cfg, station, *, backend, calibrated=True):
        w = FakeWorker(cfg)
        workers.append(w)
        return w

    opts = ConsoleOptions(settings_path=settings_path, capture_dir=tmp_path / "captures")
    console = Console(
        config,
        opts,
        open_station=lambda *a, **k: FakeHandle(),
        make_worker=make_worker,
        shape_fn=simple_shape,
        camera_source=TestPatternSource(320, 180, 30),
    )
    console.workers = workers
    console.window.show()
    yield console
    console.window.close()
    console.shutdown()


@pytest.fixture
def fake_console(shared_fake_console, qtbot):
    c = shared_fake_console
    if not c.session.connected:
        c.window.act_connect.trigger()
    w = c.workers[-1]
    with w._lock:
        w.safe_stop = None
        w.faults = StationFault.NONE
        w.tension[:] = w.config.control.tension_ref_n
        w.calibration = CalibrationView(CalibrationState.CALIBRATED, 1.0, "", None)
    c.window.video.set_frozen(False)
    c.window.video.set_brightness_contrast(0.0, 1.0)
    c.window.teleop.stop_all()
    c.window.activateWindow()  # window shortcuts need the active window
    qtbot.waitUntil(lambda: c.bridge.latest is not None and c.bridge.latest.safe_stop is None)
    return c


@pytest.fixture
def private_dirs(tmp_path, monkeypatch):
    """Logs, data, config (the pairing key) in the test's folder; no host python-can config."""
    import can

    for var in ("XDG_STATE_HOME", "XDG_DATA_HOME", "XDG_CONFIG_HOME", "XDG_CACHE_HOME"):
        monkeypatch.setenv(var, str(tmp_path / var.lower()))
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(can.util, "CONFIG_FILES", [])
