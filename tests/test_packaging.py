"""The wheel ships resources/ and the package finds them there, not only in a checkout."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(out),
            str(ROOT),
        ],
        check=True,
        capture_output=True,
    )
    (whl,) = out.glob("ppcm_gui-*.whl")
    return whl


def test_wheel_contains_resources(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    for res in ("ppcm.toml", "ppcm.dbc"):
        assert f"ppcm_gui/_resources/{res}" in names
    entry = next(n for n in names if n.endswith("entry_points.txt"))
    text = zipfile.ZipFile(wheel).read(entry).decode()
    assert "ppcm-gui = ppcm_gui.app:main" in text
    assert "ppcm-sim = ppcm_gui.devices.sim.cli:main" in text
    assert "[can.interface]" in text  # can.Bus(interface="ppcm-ipc", ...)
    assert "ppcm-ipc = ppcm_gui.devices.ipc_bus:IpcBus" in text


def test_installed_wheel_finds_its_resources(wheel, tmp_path):
    target = tmp_path / "site"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--no-deps",
            "-q",
            "--target",
            str(target),
            str(wheel),
        ],
        check=True,
        capture_output=True,
    )
    code = (
        "import sys; sys.path.insert(0, sys.argv[1]);"
        "import ppcm_gui, ppcm_gui.core.resources as r, ppcm_gui.core.config as c;"
        "assert ppcm_gui.__file__.startswith(sys.argv[1]), ppcm_gui.__file__;"
        "d = r.resources_dir(); assert str(d).startswith(sys.argv[1]), d;"
        "cfg = c.load_config(use_user_file=False); print(d, cfg.sections.distal.s_max_mm)"
    )
    # -S: no site-packages, so the editable checkout cannot be picked up by accident.
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    run = subprocess.run(
        [sys.executable, "-S", "-c", code, str(target)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip().endswith("182.0")
