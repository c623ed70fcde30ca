"""The embedded simulator's world: the plant lives in the scene the endoscope shows and the
clearance guard keeps clear of it, unless the operator or the config says otherwise."""

from __future__ import annotations

import time

import pytest

from ppcm_gui.app.options import ConsoleOptions, build_parser
from ppcm_gui.app.session import Session
from ppcm_gui.core.config import load_config

CFG = load_config(use_user_file=False)


def session(camera_scene: str | None = "turbine", config=CFG, **options) -> Session:
    s = Session(config, ConsoleOptions(**options), bridge=None)
    s.camera_scene = lambda: camera_scene
    return s


def test_on_the_simulator_the_plant_and_the_guard_take_the_endoscope_s_scene():
    cfg = session("turbine").station_config()
    assert cfg.sim.scene == "turbine" and cfg.guard.engine_model == "turbine"
    assert cfg.control == CFG.control and cfg.sections == CFG.sections  # nothing else changes


def test_the_operator_and_the_config_choose_before_the_camera():
    assert session("turbine", scene="compressor").station_config().sim.scene == "compressor"
    free = session("turbine", scene="none").station_config()
    assert free.sim.scene == "none" and free.guard.engine_model == "none"  # the old ghost
    cfg = load_config(
        use_user_file=False,
        overrides={"sim": {"scene": "compressor"}, "guard": {"engine_model": "turbine"}},
    )
    own = session("turbine", config=cfg).station_config()
    assert own.sim.scene == "compressor" and own.guard.engine_model == "turbine"


def test_no_simulated_endoscope_means_free_space_and_hardware_is_left_alone():
    assert session(None).station_config().sim.scene == "none"
    hw = session("turbine", interface="socketcan").station_config()
    assert hw is CFG


def test_the_command_line_takes_a_scene():
    assert build_parser().parse_args(["--scene", "turbine"]).scene == "turbine"
    assert build_parser().parse_args([]).scene is None


@pytest.mark.parametrize("scene", ["compressor", "turbine"])
def test_the_worker_process_on_the_world_reports_clearance_and_the_plant_touches(scene):
    """The console's default child process on a world: the snapshot carries the guard's
    clearance (the port left out as its guide) and the plant's ground truth knows the scene."""
    from ppcm_gui.control.process import WorkerProcess

    s = session(scene)
    worker = WorkerProcess(s.station_config(), s._spec())
    worker.start()
    try:
        deadline = time.monotonic() + 90.0
        snap = None
        while time.monotonic() < deadline:
            snap = worker.latest_snapshot()
            if snap is not None and snap.clearance is not None:
                break
            time.sleep(0.05)
        assert snap is not None and snap.clearance is not None
        assert snap.clearance.gap_mm > snap.clearance.stop_gap_mm  # not stopped in the port
        assert worker.simulator_call("sim_clearance") is not None  # the plant has a scene
    finally:
        worker.stop()
