"""Bad input on the command line: one line naming what failed and what to try, non-zero exit."""

from __future__ import annotations

import errno
import logging
import subprocess
import sys

import can
import pytest

from ppcm_gui.devices.factory import StationOpenError, explain_bus_error

SCRIPT = "resources/scripts/validation.toml"


pytestmark = pytest.mark.usefixtures("private_dirs")


def _headless(capsys, *extra: str) -> tuple[int, list[str]]:
    from ppcm_gui.headless import main

    rc = main(["--headless", "--script", SCRIPT, "--quiet", *extra])
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    return rc, err


@pytest.mark.parametrize(
    ("args", "names", "hint"),
    [
        (("--interface", "socketcan", "--channel", "can0"), "'socketcan'", "try --interface"),
        (("--interface", "nosuch"), "'nosuch'", "try one of"),
        (("--interface", "pcan"), "'pcan'", "driver library"),
        (("--bitrate", "5"), "bitrate = 5", "try --bitrate"),
        (("--record", "/nonexistent/dir/run.csv"), "/nonexistent/dir", "create it first"),
    ],
)
def test_headless_bad_input_is_one_line_and_non_zero(capsys, args, names, hint):
    if args[-1] == "pcan" and _pcan_library_present():
        pytest.skip("the PCAN-Basic library is installed here")
    rc, err = _headless(capsys, *args)
    assert rc in (2, 3)
    assert len(err) == 1, err  # no traceback, no stray library warning
    assert err[0].startswith("error: ")
    assert names in err[0] and hint in err[0]
    assert "Traceback" not in err[0]


def _pcan_library_present() -> bool:
    import ctypes.util

    return ctypes.util.find_library("pcanbasic") is not None


def test_headless_plot_into_a_missing_folder_is_refused_up_front(capsys, tmp_path):
    rc, err = _headless(capsys, "--record", str(tmp_path / "r.csv"), "--plot", "/no/such/p.png")
    assert rc == 2 and len(err) == 1 and "--plot" in err[0] and "does not exist" in err[0]


@pytest.mark.parametrize(
    ("exc", "expect"),
    [
        (OSError(errno.ENODEV, "No such device"), "ip link show can0"),
        (OSError(errno.EAFNOSUPPORT, "Address family not supported"), "modprobe can_raw"),
        (can.CanInterfaceNotImplementedError('Unknown interface type "x"'), "try one of"),
        (OSError("pcanbasic library not found."), "driver library"),
        (can.CanInitializationError("bus busy"), "check the adapter"),
    ],
)
def test_bus_errors_are_explained_in_one_line(exc, expect):
    text = explain_bus_error(exc, "socketcan", "can0", 1_000_000)
    assert "\n" not in text and expect in text


def test_the_error_survives_the_trip_from_the_control_process():
    import pickle

    err = pickle.loads(pickle.dumps(StationOpenError("cannot open CAN interface 'x'")))
    assert isinstance(err, StationOpenError) and str(err) == "cannot open CAN interface 'x'"


def test_gui_failed_connect_logs_one_line_without_traceback(qapp_theme, tmp_path, caplog, config):
    from ppcm_gui.app import Console, ConsoleOptions

    def refuse(*_a, **_k):
        raise StationOpenError("cannot open CAN interface 'socketcan' channel 'can0': no device")

    options = ConsoleOptions(camera="test:64x48@5", settings_path=tmp_path / "s.ini")
    options.capture_dir = tmp_path / "data"
    with caplog.at_level(logging.INFO, logger="ppcm_gui"):
        console = Console(config, options, open_station=refuse, make_worker=lambda *a, **k: None)
    try:
        failed = [r for r in caplog.records if "connect failed" in r.getMessage()]
        assert len(failed) == 1
        assert failed[0].exc_info is None and "\n" not in failed[0].getMessage()
        assert "no device" in failed[0].getMessage()
        assert not console.session.connected
    finally:
        console.window.close()
        console.shutdown()


def _cli(*args: str, env_extra: dict | None = None) -> subprocess.CompletedProcess:
    import os

    env = {**os.environ, "QT_QPA_PLATFORM": "offscreen", **(env_extra or {})}
    return subprocess.run(
        [sys.executable, "-m", "ppcm_gui.app", *args],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )


def test_screenshot_with_a_misspelt_scene_fails_loudly(tmp_path):
    run = _cli(
        "--camera",
        "sim:turbin",
        "--screenshot",
        str(tmp_path / "s.png"),
        "--after",
        "0",
        "--settings",
        str(tmp_path / "s.ini"),
        "--captures",
        str(tmp_path),
    )
    lines = [x for x in run.stderr.splitlines() if x.strip()]
    assert run.returncode == 2
    assert len(lines) == 1 and "'turbin'" in lines[0] and "sim:turbine" in lines[0], lines
    assert not (tmp_path / "s.png").exists()


def test_gui_with_a_misspelt_scene_says_so_in_a_dialog(qapp_theme, tmp_path, config):
    from ppcm_gui.app import Console, ConsoleOptions
    from tests.conftest import FakeWorker

    options = ConsoleOptions(camera="sim:turbin", settings_path=tmp_path / "s.ini")
    options.capture_dir = tmp_path / "data"
    console = Console(
        config,
        options,
        open_station=_fake_station,
        make_worker=lambda cfg, station, **kw: FakeWorker(cfg),
    )
    try:
        box = console.window.last_problem
        assert box is not None and box.isVisible()
        assert "turbin" in box.text() and "sim:turbine" in box.text()
        assert not console.camera.running
    finally:
        console.window.close()
        console.shutdown()


class _FakeHandle:
    station = None
    simulator = None
    description = "fake"

    def close(self) -> None:
        pass


def _fake_station(*_a, **_k):
    return _FakeHandle()


def test_headless_only_options_are_in_the_console_help_and_refused_without_headless():
    from ppcm_gui.app import build_parser, main

    text = build_parser().format_help()
    assert "--script" in text and "--record" in text
    with pytest.raises(SystemExit) as exc:
        main(["--script", SCRIPT])
    assert exc.value.code == 2


def test_ppcm_sim_has_a_version(capsys):
    from ppcm_gui import __version__
    from ppcm_gui.devices.sim.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert __version__ in capsys.readouterr().out


def test_the_headless_plot_has_readable_distinct_y_labels(tmp_path):
    import cv2
    import numpy as np

    from ppcm_gui.plot import axis_labels, curvature_plot_widget, save_curvature_plot

    t = np.linspace(100.0, 120.0, 2000)
    kappa = np.column_stack([1e-4 * np.sin(t), 2e-4 * np.cos(t / 3), np.full_like(t, 3e-4)])
    plot = curvature_plot_widget(t, kappa, kappa * 0.9)
    try:
        labels = [s for s in axis_labels(plot) if s]
    finally:
        plot.close()
    assert len(set(labels)) >= 3, labels  # not "0.000" on every tick
    assert any(float(s) != 0.0 for s in labels)
    assert all(abs(float(s)) < 1e-3 for s in labels)
    out = save_curvature_plot(tmp_path / "k.png", t, kappa, kappa * 0.9)
    img = cv2.imread(str(out))
    assert img is not None and img.shape[:2] == (420, 900)
