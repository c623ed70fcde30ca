"""Fisheye calibration of the simulated endoscope against its true lens; storage; hand-eye."""

from __future__ import annotations

import functools
import json
import math
import os

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ppcm_gui.core.camera_model import FisheyeCamera, pose_inverse
from ppcm_gui.devices.sim.endoscope import EndoscopeRenderer
from ppcm_gui.devices.sim.scene import Scene
from ppcm_gui.devices.sim.target import BoardRenderer, board_views
from ppcm_gui.measurement import calibration_store as store
from ppcm_gui.measurement.calibration import (
    Board,
    CalibrationSession,
    Undistorter,
    board_pose,
    find_corners,
)
from ppcm_gui.measurement.handeye import hand_eye, transform_error

BOARD = Board(9, 6, 1.0)
MOUNT = np.array(
    [
        [0.9986, -0.0523, 0.0, 0.8],
        [0.0523, 0.9986, 0.0, -0.4],
        [0.0, 0.0, 1.0, 1.6],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
MOUNT[:3, :3] = cv2.Rodrigues(np.array([0.03, -0.02, 0.0524]))[0]

# Tolerances of a calibration from ~16 good views (stated in docs/measurement.md).
FOCAL_TOL = 0.005  # relative
PP_TOL_PX = 4.0  # the principal point trades against a common camera rotation (see below)
RAY_MEDIAN_TOL_PX = 0.5
RAY_MAX_TOL_PX = 3.0  # the image corners are beyond the outermost corners seen: extrapolated


@functools.cache
def _truth() -> EndoscopeRenderer:
    return EndoscopeRenderer(Scene.load("compressor"), width=1280, height=720, camera_mount=MOUNT)


@functools.cache
def _boards() -> BoardRenderer:
    return BoardRenderer(_truth().intrinsics().camera, BOARD.cols, BOARD.rows, BOARD.square_mm)


@functools.cache
def _calibrated():
    br = _boards()
    session = CalibrationSession(BOARD, (1280, 720))
    for i, t in enumerate(board_views(br)):
        session.add_image(br.render(t, seed=i))
    return session, session.calibrate("sim endoscope", "SIM-0001")


def _aligned_ray_errors(est: FisheyeCamera, true: FisheyeCamera) -> np.ndarray:
    """Pixel differences over the image after the best common rotation: a principal-point
    shift and a small rotation of every board pose fit the views almost equally well, and
    measurement only uses angles between rays (the rotation goes into the hand-eye result)."""
    u, v = np.meshgrid(np.arange(0, true.width, 8.0), np.arange(0, true.height, 8.0))
    pix = np.stack([u, v], -1).reshape(-1, 2)
    rays, e = true.unproject(pix), est.unproject(pix)
    a, _, bt = np.linalg.svd(e.T @ rays)
    r = a @ np.diag([1, 1, np.linalg.det(a @ bt)]) @ bt
    return np.linalg.norm(est.project(rays @ r.T) - pix, axis=1)


def test_calibration_recovers_the_true_lens_within_tolerance():
    session, res = _calibrated()
    true = _truth().intrinsics().camera
    assert session.coverage().fraction == 1.0 and res.views >= 12
    assert res.rms_px < 0.3
    est = res.camera
    assert abs(est.K[0, 0] / true.K[0, 0] - 1) < FOCAL_TOL
    assert abs(est.K[1, 1] / true.K[1, 1] - 1) < FOCAL_TOL
    assert np.abs(est.K[:2, 2] - true.K[:2, 2]).max() < PP_TOL_PX
    err = _aligned_ray_errors(est, true)
    assert np.median(err) < RAY_MEDIAN_TOL_PX and err.max() < RAY_MAX_TOL_PX
    # The equidistant model without distortion is measurably worse: D was really recovered.
    flat = FisheyeCamera(est.K, np.zeros(4), est.width, est.height)
    assert np.median(_aligned_ray_errors(flat, true)) > 3 * np.median(err)


def test_coverage_guides_toward_missing_regions_and_tilts():
    br = _boards()
    views = board_views(br)
    session = CalibrationSession(BOARD, (1280, 720))
    centre = min(views, key=lambda t: np.linalg.norm(br.corners_truth(t).mean(0) - [640, 360]))
    ok, why = session.add_corners(br.corners_truth(centre))
    assert ok, why
    cov = session.coverage()
    assert not cov.ready and cov.fraction < 0.5
    assert any("top left" in a for a in cov.advice) and any("1/8 views" in a for a in cov.advice)
    ok, why = session.add_corners(br.corners_truth(centre) + 0.5)
    assert not ok and "same view" in why
    assert session.add_image(np.zeros((10, 10), np.uint8))[1].startswith("image is 10x10")
    assert "not found" in session.add_image(np.zeros((720, 1280), np.uint8))[1]
    with pytest.raises(ValueError, match="need at least 4"):
        session.calibrate()


def test_undistorted_view_makes_board_lines_straight():
    _, res = _calibrated()
    br = _boards()
    views = sorted(
        board_views(br), key=lambda t: np.linalg.norm(br.corners_truth(t).mean(0) - [640, 360])
    )
    t = views[len(views) // 2]  # halfway out: curved edges, but inside the undistorted field
    img = br.render(t, seed=99)
    und = Undistorter(res.camera, balance=0.5)
    flat = und(img)
    found, corners = cv2.findChessboardCornersSB(flat, BOARD.pattern, cv2.CALIB_CB_ACCURACY)
    assert found

    def curvature(c: np.ndarray) -> float:
        worst = 0.0
        for row in c.reshape(BOARD.rows, BOARD.cols, 2):
            a = (
                np.polyfit(row[:, 0], row[:, 1], 1)
                if np.ptp(row[:, 0]) > np.ptp(row[:, 1])
                else None
            )
            if a is not None:
                worst = max(worst, float(np.abs(np.polyval(a, row[:, 0]) - row[:, 1]).max()))
        return worst

    raw = cv2.findChessboardCornersSB(img, BOARD.pattern, cv2.CALIB_CB_ACCURACY)[1]
    assert curvature(corners) < 0.5 < curvature(raw)
    with pytest.raises(ValueError, match="calibration is for"):
        und(np.zeros((10, 10, 3), np.uint8))


def test_hand_eye_recovers_the_camera_mount():
    """A fixed board, the tip at poses that see it; the camera is MOUNT on the tip."""
    _, res = _calibrated()
    br = _boards()
    tips, seen = [], []
    t_base_board = np.eye(4)
    t_base_board[:3, 3] = [5.0, -3.0, 40.0]
    for i, t_cam_board in enumerate(board_views(br, tilt_rad=0.45, seed=7)[1::2]):
        c = find_corners(br.render(t_cam_board, seed=100 + i), BOARD)
        if c is None:
            continue  # as at the console: a view where the board is not found is retaken
        cam_pose = t_base_board @ pose_inverse(t_cam_board)
        tips.append(cam_pose @ pose_inverse(MOUNT))
        seen.append(board_pose(c, BOARD, res.camera))
    assert len(tips) >= 6
    he = hand_eye(tips, seen)
    dt, dr = transform_error(he.T_tip_camera, _truth().intrinsics().T_tip_camera)
    assert dt < 0.25 and dr < 0.5, (dt, dr)
    assert he.spread_mm < 0.3 and he.spread_deg < 0.5
    with pytest.raises(ValueError, match="at least 3"):
        hand_eye(tips[:2], seen[:2])


def test_store_round_trips_atomically(tmp_path):
    _, res = _calibrated()
    path = store.save(tmp_path, res)
    assert path.name == "sim_endoscope__SIM-0001.json"
    back = store.load_for(tmp_path, "sim endoscope", "SIM-0001")
    np.testing.assert_allclose(back.camera.K, res.camera.K)
    np.testing.assert_allclose(back.camera.D, res.camera.D)
    assert back.rms_px == pytest.approx(res.rms_px) and back.board == res.board
    assert json.loads(path.read_text())["schema_version"] == store.SCHEMA_VERSION
    # A failed write leaves the old file and no temporary behind.
    before = path.read_bytes()

    def boom(*_a):
        raise OSError("disk full")

    real = os.replace
    os.replace = boom
    try:
        with pytest.raises(OSError, match="disk full"):
            store.save(tmp_path, res)
    finally:
        os.replace = real
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == [path.name]
    with pytest.raises(FileNotFoundError, match="no calibration"):
        store.load_for(tmp_path, "other", "X")


MUTATIONS = {
    "schema_version": (lambda d: d.update(schema_version=2), "schema_version = 2"),
    "kind": (lambda d: d.update(kind="x"), "kind = 'x'"),
    "K shape": (lambda d: d["lens"].update(K=[[1, 0], [0, 1]]), "lens.K: expected a 3x3"),
    "K nan": (lambda d: d["lens"]["K"][0].__setitem__(0, float("nan")), "not JSON|lens.K"),
    "focal": (lambda d: d["lens"]["K"][0].__setitem__(0, -5.0), "focal"),
    "pp outside": (lambda d: d["lens"]["K"][0].__setitem__(2, 5000.0), "principal point"),
    "D length": (lambda d: d["lens"].update(D=[0.1, 0.2]), "lens.D"),
    "size": (lambda d: d["lens"].update(width=3), "lens size"),
    "rms": (lambda d: d.update(rms_px=-1), "rms_px"),
    "board": (lambda d: d["board"].update(cols=1), "board"),
    "lens": (lambda d: d.pop("lens"), "lens: missing"),
}


@settings(
    max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(which=st.sampled_from(sorted(MUTATIONS)))
def test_bad_files_are_refused_with_the_reason(tmp_path, which):
    _, res = _calibrated()
    data = store.to_json(res)
    mutate, reason = MUTATIONS[which]
    mutate(data)
    p = tmp_path / f"{which}.json"
    p.write_text(json.dumps(data))
    with pytest.raises(store.CalibrationFileError, match=reason):
        store.load(p)


def test_garbage_files_are_refused(tmp_path):
    p = tmp_path / "x.json"
    p.write_bytes(b"\xff\x00")
    with pytest.raises(store.CalibrationFileError, match="not JSON"):
        store.load(p)
    p.write_text("[]")
    with pytest.raises(store.CalibrationFileError, match="not an object"):
        store.load(p)
    with pytest.raises(store.CalibrationFileError, match="cannot read"):
        store.load(tmp_path / "missing.json")
    assert math.isfinite(_calibrated()[1].rms_px)
