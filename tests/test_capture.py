"""Captures (PNG + sidecar, atomic, never overwriting) and telemetry recording."""

from __future__ import annotations

import errno
import json
import math
import os
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.control.telemetry import columns, read_telemetry
from ppcm_gui.core.config import load_config
from ppcm_gui.core.snapshot import (
    CalibrationState,
    CalibrationView,
    GripperView,
    SafeStop,
    SafeStopCause,
    TubeStatus,
)
from ppcm_gui.core.station import GripperState, StationFault
from ppcm_gui.inspection.capture import (
    CaptureError,
    CaptureWriter,
    SnapshotTelemetryRecorder,
    sidecar_from_snapshot,
    to_jsonable,
)


def image(h: int = 36, w: int = 48, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


def test_png_round_trips_exactly_in_rgb(tmp_path):
    img = image()
    img[0, 0] = (255, 0, 0)
    cap = CaptureWriter(tmp_path).save(img, {"note": "x"})
    back = cv2.imread(str(cap.image_path), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(back[:, :, ::-1], img)
    meta = json.loads(cap.sidecar_path.read_text())
    assert meta["image"] == {"file": cap.image_path.name, "width": 48, "height": 36, "channels": 3}
    assert meta["note"] == "x"


def test_numbers_increase_and_no_temp_files_remain(tmp_path):
    w = CaptureWriter(tmp_path)
    caps = [w.save(image(seed=i), {}) for i in range(3)]
    assert [c.number for c in caps] == [1, 2, 3]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [c.image_path.name for c in caps] + [c.sidecar_path.name for c in caps]
    )


@settings(max_examples=25, deadline=None)
@given(existing=st.sets(st.integers(1, 12), max_size=6), json_only=st.booleans())
def test_a_clash_takes_the_next_number_and_never_overwrites(tmp_path_factory, existing, json_only):
    d = tmp_path_factory.mktemp("caps")
    for n in existing:
        (d / f"capture_{n:04d}.json").write_text("old")
        if not json_only:
            (d / f"capture_{n:04d}.png").write_bytes(b"old")
    before = {p.name: p.read_bytes() for p in d.iterdir()}
    cap = CaptureWriter(d).save(image(8, 8), {})
    assert cap.number not in existing
    for name, data in before.items():
        assert (d / name).read_bytes() == data


def test_failed_write_leaves_no_torn_or_placeholder_file(tmp_path, monkeypatch):
    real = os.replace

    def boom(src, dst):
        if str(dst).endswith(".json"):
            raise OSError("disk full")
        return real(src, dst)

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(CaptureError, match="disk full"):
        CaptureWriter(tmp_path).save(image(), {})
    names = [p.name for p in tmp_path.iterdir()]
    assert not any(n.endswith(".tmp") for n in names)
    assert "capture_0001.json" not in names  # the empty reservation is gone
    for p in tmp_path.iterdir():  # whatever remains is complete
        assert p.stat().st_size > 0


@pytest.mark.parametrize(
    ("img", "message"),
    [
        (np.zeros((4, 4, 3), np.float32), "float32"),
        (np.zeros((4, 4, 4), np.uint8), r"\(4, 4, 4\)"),
        (np.zeros((0, 4, 3), np.uint8), "empty"),
        ([[1, 2]], "numpy array"),
    ],
)
def test_bad_images_are_refused_by_value(tmp_path, img, message):
    with pytest.raises(CaptureError, match=message):
        CaptureWriter(tmp_path).save(img, {})
    assert list(tmp_path.iterdir()) == []


def test_bad_prefix_is_refused():
    with pytest.raises(CaptureError, match="prefix"):
        CaptureWriter("/tmp", prefix="../x")


def test_to_jsonable_handles_numpy_enums_and_nan():
    out = to_jsonable(
        {
            "a": np.arange(3.0),
            "n": math.nan,
            "f": StationFault.PRESSURE_LOW | StationFault.TENDON_BREAK,
            "g": GripperState.CLOSED,
            "t": TubeStatus.MOVABLE,
            "i": np.int64(4),
        }
    )
    assert out == {
        "a": [0.0, 1.0, 2.0],
        "n": None,
        "f": ["PRESSURE_LOW", "TENDON_BREAK"],
        "g": "CLOSED",
        "t": "Movable",
        "i": 4,
    }
    json.dumps(out, allow_nan=False)


def fake_snapshot(c: np.ndarray) -> SimpleNamespace:
    return SimpleNamespace(
        seq=7,
        t=12.5,
        configuration=c,
        commanded=c,
        tip_pose=np.eye(4),
        tendon_tension_n=np.full(9, 5.0),
        tendon_position_mm=np.zeros(9),
        grippers=GripperView(
            (GripperState.OPEN, GripperState.CLOSED, GripperState.CLOSED, GripperState.CLOSED),
            2,
            150.0,
            0.6,
            (TubeStatus.FIXED, TubeStatus.CONTROLLABLE, TubeStatus.MOVABLE),
            "push tube 2",
        ),
        calibration=CalibrationView(CalibrationState.CALIBRATED, 1.0, "", None),
        compensation=True,
        station_faults=StationFault.NONE,
        safe_stop=SafeStop(SafeStopCause.TENDON_BREAK, "tendon 4", 1.0),
        backend="simulator",
    )


@settings(max_examples=30, deadline=None)
@given(
    kappa=st.floats(-0.025, 0.025),
    phi=st.floats(-math.pi, math.pi),
    s=st.floats(38.0, 182.0),
)
def test_sidecar_section_values_match_the_arc_definition(kappa, phi, s):
    c = np.array([[kappa, phi, s], [0.0, 0.0, 44.0], [0.0, 0.0, 78.0]])
    meta = to_jsonable(sidecar_from_snapshot(fake_snapshot(c), camera="test"))
    sec = meta["sections"][0]
    assert sec["name"] == "proximal"
    assert sec["kappa_per_mm"] == pytest.approx(kappa)
    assert math.radians(sec["phi_deg"]) == pytest.approx(phi)
    # bend angle: the arcs between the disks over the radius (the disks themselves are straight)
    cfg = load_config(use_user_file=False)
    arcs = s - cfg.sections.proximal.n_segments * cfg.geometry.disk_height_mm
    expected = 0.0 if kappa == 0 else abs(math.degrees(arcs / (1.0 / kappa)))
    assert sec["bend_deg"] == pytest.approx(expected, abs=1e-9)
    assert meta["grippers"]["a"] == "OPEN" and meta["grippers"]["tubes"][1] == "Controllable"
    assert meta["safe_stop"] == {"cause": "tendon break", "detail": "tendon 4"}
    assert meta["camera"] == "test"
    json.dumps(meta, allow_nan=False)


def test_telemetry_is_published_only_when_stopped(tmp_path):
    rec = SnapshotTelemetryRecorder(tmp_path)
    k = 5
    samples = SimpleNamespace(
        t=123456.0 + np.arange(k) * 0.002,  # perf_counter-sized times keep their resolution
        tension_n=np.arange(k * 9, dtype=float).reshape(k, 9),
        kappa=np.full((k, 3), 0.01),
        kappa_cmd=np.full((k, 3), 0.02),
    )
    rec.write_samples(samples)
    rec.write_samples(samples)
    assert not rec.path.exists()
    path = rec.stop()
    assert path == rec.path and path.exists() and rec.stop() == path
    # the one telemetry format (control/telemetry.py), read by its one reader
    data = read_telemetry(path)
    assert list(data) == columns() == SnapshotTelemetryRecorder.HEADER
    assert len(data["t_s"]) == 2 * k
    tension = np.column_stack([data[f"tension_{i}_n"] for i in range(1, 10)])
    np.testing.assert_allclose(tension[:k], samples.tension_n)
    np.testing.assert_allclose(np.diff(data["t_s"][:k]), 0.002, rtol=1e-3)
    np.testing.assert_allclose(data["proximal_kappa_meas"], 0.01)
    np.testing.assert_allclose(data["distal_kappa_cmd"], 0.02)
    assert np.isnan(data["middle_s_meas"]).all() and np.isnan(data["ballscrew_mm"]).all()


def _samples(k: int, t0: float = 0.0) -> SimpleNamespace:
    return SimpleNamespace(
        t=t0 + np.arange(k) * 0.002,
        tension_n=np.full((k, 9), 5.0),
        kappa=np.full((k, 3), 0.01),
        kappa_cmd=np.full((k, 3), 0.02),
    )


def disk_with_room(limit: int):
    """os.write on a disk with ``limit`` bytes left: a short write, then ENOSPC."""
    used = [0]

    def write(fd: int, data) -> int:
        room = limit - used[0]
        if room <= 0:
            raise OSError(errno.ENOSPC, "No space left on device")
        n = os.write(fd, bytes(data[:room]))
        used[0] += n
        return n

    return write


def test_telemetry_on_a_full_disk_stops_cleanly_and_keeps_every_complete_row(tmp_path):
    rec = SnapshotTelemetryRecorder(tmp_path, write=disk_with_room(5000))
    results = [rec.write_samples(_samples(10, 100.0 + i)) for i in range(40)]
    assert results[0] is True and results[-1] is False  # no exception into the caller
    assert not rec.recording and "No space left on device" in rec.failure
    assert rec.failure.startswith(f"telemetry recording stopped: write failed after {rec.rows}")
    assert rec.stop() == rec.path  # stop() after the failure does not raise either
    assert rec.path.exists() and not list(tmp_path.glob("*.part"))  # published
    text = rec.path.read_text()
    assert text.endswith("\n")  # the torn last row was cut off
    rows = text.splitlines()[1:]
    assert len(rows) == rec.rows > 0 and all(len(r.split(",")) == len(columns()) for r in rows)
    assert rec.write_samples(_samples(3)) is False


def test_telemetry_that_cannot_write_its_header_leaves_nothing(tmp_path):
    with pytest.raises(CaptureError, match=r"cannot be written: .*No space left"):
        SnapshotTelemetryRecorder(tmp_path, write=disk_with_room(0))
    assert list(tmp_path.iterdir()) == []
