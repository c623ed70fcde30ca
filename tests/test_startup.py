"""The one start-up path: every way of starting (console, headless, control process) obeys one
calibration rule: hardware starts uncalibrated, the simulator as its spec says."""

from __future__ import annotations

import uuid

import can
import pytest

from ppcm_gui.control import process, startup
from ppcm_gui.control.startup import StationSpec, start_station, starts_calibrated
from ppcm_gui.core.config import load_config
from ppcm_gui.devices import secoc
from ppcm_gui.devices.sim.plant import Plant
from ppcm_gui.devices.sim.station_node import StationNode

CONFIG = load_config(use_user_file=False)
MOVE = '[[step]]\nsection = "proximal"\nkappa_dot = 0.002\nduration_s = 0.2\n'


pytestmark = pytest.mark.usefixtures("private_dirs")


@pytest.mark.parametrize("sim_calibrated", [True, False])
def test_hardware_never_starts_calibrated_and_the_simulator_follows_its_spec(sim_calibrated):
    spec = StationSpec(sim_calibrated=sim_calibrated)
    assert starts_calibrated(spec, on_simulator=False) is False
    assert starts_calibrated(spec, on_simulator=True) is sim_calibrated


@pytest.fixture
def hardware():
    """A station node on a virtual bus that the console must treat as a real robot: its plant
    powers up straight, but nothing tells the console so."""
    channel = f"hw-{uuid.uuid4().hex[:8]}"
    bus = can.Bus(interface="virtual", channel=channel)
    node = StationNode(bus, Plant(CONFIG, calibrated=True), CONFIG, key=secoc.load_or_create_key())
    node.start()
    try:
        yield channel
    finally:
        node.stop()
        bus.shutdown()


class _Recorder:
    """Records the calibration flag each start-up path hands the worker, then builds it."""

    def __init__(self) -> None:
        self.calibrated: list[bool] = []

    def __call__(self, *args, calibrated: bool, **kwargs):
        from ppcm_gui.control.worker import ControlWorker

        self.calibrated.append(calibrated)
        return ControlWorker(*args, calibrated=calibrated, **kwargs)


def test_start_station_on_hardware_starts_uncalibrated(hardware):
    made = _Recorder()
    running = start_station(
        CONFIG,
        StationSpec(interface="virtual", channel=hardware, embedded_simulator=False),
        make_worker=made,
    )
    try:
        assert not running.on_simulator
    finally:
        running.stop()
    assert made.calibrated == [False]


def _headless(tmp_path, capsys, *extra: str) -> tuple[int, str]:
    from ppcm_gui.headless import main

    script = tmp_path / "move.toml"
    script.write_text(MOVE)
    rc = main(["--headless", "--script", str(script), "--quiet", *extra])
    return rc, capsys.readouterr().err


def test_a_headless_run_on_hardware_starts_uncalibrated(hardware, tmp_path, capsys, monkeypatch):
    """The bug this path fixes: a headless run on a robot must not assume it is straight. The
    motion step is refused as uncalibrated, so the run fails (exit 1) instead of moving."""
    made = _Recorder()
    monkeypatch.setattr(startup, "ControlWorker", made, raising=True)
    monkeypatch.setattr(
        startup.start_station,
        "__kwdefaults__",
        {**startup.start_station.__kwdefaults__, "make_worker": made},
    )
    rc, err = _headless(
        tmp_path, capsys, "--interface", "virtual", "--channel", hardware, "--no-simulator"
    )
    assert made.calibrated == [False]
    assert rc == 1
    assert "not calibrated" in err


def test_the_same_headless_run_on_the_simulator_starts_calibrated(tmp_path, capsys, monkeypatch):
    made = _Recorder()
    monkeypatch.setattr(
        startup.start_station,
        "__kwdefaults__",
        {**startup.start_station.__kwdefaults__, "make_worker": made},
    )
    rc, err = _headless(tmp_path, capsys, "--interface", "virtual")
    assert made.calibrated == [True]
    # exit 0 unless a loaded host starves the in-process simulator (a link-loss safe stop,
    # which is the safe outcome, not the one under test): never refused as uncalibrated
    assert "not calibrated" not in err
    assert rc == 0 or "safe stop" in err, err


def test_the_control_process_on_hardware_starts_uncalibrated():
    """A robot in another process (the station process on a ppcm-ipc wire, powered up
    straight): the control child sees hardware and starts uncalibrated."""
    import time

    from ppcm_gui.core.snapshot import CalibrationState
    from ppcm_gui.devices.sim.station_process import start_station_process

    with start_station_process(CONFIG, calibrated=True) as robot:
        spec = StationSpec(interface="ppcm-ipc", channel=robot.channel, embedded_simulator=False)
        worker = process.WorkerProcess(CONFIG, spec)
        worker.start()
        try:
            assert not worker.has_simulator
            deadline = time.monotonic() + 60.0  # a condition, not a duration: spawn is slow
            while worker.latest_snapshot() is None and time.monotonic() < deadline:
                time.sleep(0.01)
            snap = worker.latest_snapshot()
            assert snap is not None
            assert snap.calibration.state is CalibrationState.UNCALIBRATED
        finally:
            worker.stop()
