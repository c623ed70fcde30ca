"""The 3-D view rendered for real: Xvfb + Mesa's software GL, framebuffer read back.

The test starts its own Xvfb (``-displayfd`` picks a free display), renders the view of the
turbine with the manipulator in a pose that is partly inside the hub (red) and partly clear
(cyan) in a subprocess on the ``xcb`` platform (the suite itself runs offscreen), and checks the
pixels at the projections of the guide disks: drawn in their clearance colour, and gone when
the manipulator is hidden. Skipped only when no Xvfb exists and neither ``CI`` nor
``PPCM_REQUIRE_GL`` is set (``.ci/run`` sets the latter and installs Xvfb and Mesa).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

HERE = Path(__file__).resolve().parent


def _xvfb():
    exe = shutil.which("Xvfb")
    if exe is None:
        if os.environ.get("CI") or os.environ.get("PPCM_REQUIRE_GL"):
            pytest.fail("Xvfb missing under CI: .ci/run must install xvfb and Mesa")
        pytest.skip("no Xvfb on this machine (apt-get install xvfb libgl1-mesa-dri libglx-mesa0)")
    r, w = os.pipe()
    proc = subprocess.Popen(
        [exe, "-displayfd", str(w), "-screen", "0", "1280x1024x24", "-nolisten", "tcp"],
        pass_fds=(w,),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    os.close(w)
    with os.fdopen(r) as f:
        display = f.readline().strip()
    if not display:
        proc.kill()
        proc.wait()
        pytest.fail("Xvfb did not report a display")
    return proc, f":{display}"


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    out = tmp_path_factory.mktemp("gl")
    proc, display = _xvfb()
    try:
        env = dict(os.environ, DISPLAY=display, QT_QPA_PLATFORM="xcb", LIBGL_ALWAYS_SOFTWARE="1")
        run = subprocess.run(
            [sys.executable, str(HERE / "gl_render.py"), str(out), "turbine"],
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
        )
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-4000:]
    probe = json.loads((out / "probe.json").read_text())
    frame = cv2.imread(str(out / "frame.png"))[:, :, ::-1].astype(int)  # RGB
    hidden = cv2.imread(str(out / "hidden.png"))[:, :, ::-1].astype(int)
    return probe, frame, hidden


def _patch(img: np.ndarray, xy) -> np.ndarray:
    x, y = (round(v) for v in xy)
    return np.median(img[y - 1 : y + 2, x - 1 : x + 2].reshape(-1, 3), axis=0)


def test_gl_context_is_mesa_software(rendered):
    probe, frame, _ = rendered
    assert "llvmpipe" in probe["renderer"] or "softpipe" in probe["renderer"], probe["renderer"]
    assert frame.shape[:2] == (probe["size"][1], probe["size"][0])


def test_disks_are_drawn_in_their_clearance_colour_where_they_project(rendered):
    probe, frame, hidden = rendered
    w, h = probe["size"]
    margin = probe["margin_mm"]
    checked = {"safe": 0, "contact": 0}
    inside = drawn = 0
    for xy, gap in zip(probe["disk_px"], probe["disk_gaps"], strict=True):
        if not (3 <= xy[0] < w - 3 and 3 <= xy[1] < h - 3):
            continue
        inside += 1
        r, g, b = _patch(frame, xy)
        if np.abs(_patch(frame, xy) - _patch(hidden, xy)).sum() <= 30:
            continue  # behind a blade or the hub: occluded, as it should be
        drawn += 1
        if gap > 2.5 * margin:  # cyan (3 margins) or nearly: green and blue above red
            assert g > r + 15 and b > r + 15, (xy, gap, (r, g, b))
            checked["safe"] += 1
        elif gap < 0:  # red
            assert r > g + 15 and r > b + 15, (xy, gap, (r, g, b))
            checked["contact"] += 1
    assert drawn >= 0.8 * inside, (drawn, inside)
    assert checked["safe"] >= 5 and checked["contact"] >= 5, checked


def test_what_the_manipulator_changes_lies_on_its_projection(rendered):
    probe, frame, hidden = rendered
    changed = np.abs(frame - hidden).sum(axis=2) > 30
    assert changed.sum() > 500  # the manipulator covers a visible area
    ys, xs = np.nonzero(changed)
    disks = np.array(probe["disk_px"])
    d = np.min(np.hypot(xs[:, None] - disks[None, :, 0], ys[:, None] - disks[None, :, 1]), axis=1)
    # Disks, backbone, ghost, tip frame and frustum (20 mm deep) all sit within 100 px of the disks.
    assert np.mean(d < 100.0) > 0.98, np.percentile(d, [50, 90, 99])
