"""Video recording: readable back, session naming, atomic publication, never overwrite."""

from __future__ import annotations

import textwrap
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from fakes import kill_when_ready
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ppcm_gui.inspection import PlanPoint, SessionInfo, SessionStore
from ppcm_gui.inspection.video import VideoError, VideoRecorder, read_frame_count, session_recorder

ROOT = Path(__file__).resolve().parents[1]


def frames(n: int, w: int = 64, h: int = 48) -> list[np.ndarray]:
    """Frames whose mean grey level encodes their index (survives MJPG compression)."""
    return [np.full((h, w, 3), 20 + 10 * i, np.uint8) for i in range(n)]


def test_recording_reads_back_with_cv2(tmp_path):
    rec = VideoRecorder(tmp_path, "E_HPC_stg3_B017_LE", fps=15, size=(64, 48))
    for f in frames(12):
        rec.write(f)
    assert rec.part_path.exists() and not list(tmp_path.glob("E_*"))  # nothing final yet
    out = rec.stop()
    assert out.path.name == "E_HPC_stg3_B017_LE_0001.avi"
    assert out.frames == 12 and not rec.part_path.exists()
    assert read_frame_count(out.path) == 12
    cap = cv2.VideoCapture(str(out.path))
    try:
        assert cap.get(cv2.CAP_PROP_FRAME_WIDTH) == 64
        assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(15)
        levels = []
        while True:
            ok, img = cap.read()
            if not ok:
                break
            levels.append(float(img.mean()))
    finally:
        cap.release()
    np.testing.assert_allclose(levels, [20 + 10 * i for i in range(12)], atol=3)
    assert rec.stop() is out  # idempotent


def test_frames_of_another_size_are_scaled_and_grey_accepted(tmp_path):
    rec = VideoRecorder(tmp_path, "v", fps=10, size=(64, 48))
    rec.write(np.zeros((96, 128, 3), np.uint8))
    rec.write(np.zeros((48, 64), np.uint8))
    assert read_frame_count(rec.stop().path) == 2


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"fps": 0.5, "size": (64, 48)}, r"fps = 0.5: out of range, allowed \[1, 240\]"),
        ({"fps": 10, "size": (8, 48)}, r"size = \(8, 48\)"),
    ],
)
def test_bad_parameters_are_named(tmp_path, kwargs, match):
    with pytest.raises(VideoError, match=match):
        VideoRecorder(tmp_path, "v", **kwargs)
    assert list(tmp_path.iterdir()) == []


def test_bad_frame_and_stem(tmp_path):
    with pytest.raises(VideoError, match="video stem"):
        VideoRecorder(tmp_path, "../x", fps=10, size=(64, 48))
    rec = VideoRecorder(tmp_path, "v", fps=10, size=(64, 48))
    with pytest.raises(VideoError, match="uint8"):
        rec.write(np.zeros((48, 64, 3), np.float32))
    with pytest.raises(VideoError, match=r"frame shape \(48, 64, 4\)"):
        rec.write(np.zeros((48, 64, 4), np.uint8))
    rec.abort()
    assert list(tmp_path.iterdir()) == []


@settings(
    max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.sets(st.integers(1, 6), max_size=4), st.integers(1, 3))
def test_existing_recordings_are_never_overwritten(tmp_path_factory, existing, n_new):
    d = tmp_path_factory.mktemp("clash")
    for n in existing:
        (d / f"v_{n:04d}.avi").write_bytes(b"old %d" % n)
    recs = [VideoRecorder(d, "v", fps=10, size=(32, 32)) for _ in range(n_new)]
    # a clash appearing while recording (another console) is also skipped on stop
    late = (max(existing, default=0)) + 1
    (d / f"v_{late:04d}.avi").write_bytes(b"late")
    paths = []
    for r in recs:
        r.write(np.zeros((32, 32, 3), np.uint8))
        paths.append(r.stop().path)
    assert len(set(paths)) == n_new
    for n in existing:
        assert (d / f"v_{n:04d}.avi").read_bytes() == b"old %d" % n
    assert (d / f"v_{late:04d}.avi").read_bytes() == b"late"
    assert all(read_frame_count(p) == 1 for p in paths)


def test_sigkill_while_recording_leaves_no_final_file(tmp_path):
    code = textwrap.dedent(
        """
        import sys, time
        import numpy as np
        from ppcm_gui.inspection.video import VideoRecorder
        rec = VideoRecorder(sys.argv[1], "v", fps=30, size=(64, 48))
        for i in range(5):
            rec.write(np.zeros((48, 64, 3), np.uint8))
        print("ready", flush=True)
        while True:
            rec.write(np.zeros((48, 64, 3), np.uint8))
            time.sleep(0.001)
        """
    )
    (tmp_path / "v_0001.avi").write_bytes(b"earlier recording")
    kill_when_ready(code, str(tmp_path))
    visible = sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith("."))
    assert visible == ["v_0001.avi"]
    assert (tmp_path / "v_0001.avi").read_bytes() == b"earlier recording"
    # the abandoned part file keeps its number reserved: the next recording takes 3
    rec = VideoRecorder(tmp_path, "v", fps=10, size=(64, 48))
    rec.write(np.zeros((48, 64, 3), np.uint8))
    assert rec.stop().path.name == "v_0003.avi"


def test_session_recorder_uses_capture_naming_and_is_listed(tmp_path):
    store = SessionStore(tmp_path)
    session = store.create(SessionInfo("ESN 1", "LPT", plan=(PlanPoint("2", 5, "TE"),)))
    session.set_current_point(0)
    rec = session_recorder(session, fps=10, size=(64, 48))
    for f in frames(3):
        rec.write(f)
    out = rec.stop()
    assert out.path.name == "ESN-1_LPT_stg2_B005_TE_0001.avi"
    session.add_video(out.path)
    assert store.reopen_last().videos == [out.path.name]
    session.close()
    with pytest.raises(VideoError, match="closed"):
        session_recorder(session, fps=10, size=(64, 48))


def test_threaded_recording_keeps_every_frame_in_order(tmp_path):
    rec = VideoRecorder(tmp_path, "t", fps=30, size=(64, 48), threaded=True, queue_frames=64)
    for f in frames(20):
        rec.write(f)
    out = rec.stop()
    assert (out.frames, out.dropped) == (20, 0)
    cap = cv2.VideoCapture(str(out.path))
    levels = []
    try:
        while (got := cap.read())[0]:
            levels.append(float(got[1].mean()))
    finally:
        cap.release()
    np.testing.assert_allclose(levels, [20 + 10 * i for i in range(20)], atol=3)


def test_threaded_full_queue_drops_and_counts_instead_of_blocking(tmp_path, monkeypatch):
    import threading

    started, release = threading.Event(), threading.Event()
    real = VideoRecorder._encode

    def slow(self, image):
        started.set()
        release.wait(5)
        real(self, image)

    monkeypatch.setattr(VideoRecorder, "_encode", slow)
    rec = VideoRecorder(tmp_path, "q", fps=30, size=(64, 48), threaded=True, queue_frames=2)
    fs = frames(6)
    rec.write(fs[0])
    assert started.wait(5)  # the encoder holds frame 0; the queue takes 2 more
    for f in fs[1:]:
        rec.write(f)
    assert rec.dropped == 3
    release.set()
    out = rec.stop()
    assert (out.frames, out.dropped) == (3, 3)
    assert read_frame_count(out.path) == 3


# ----------------------------------------------------------------- full disk (issue 13)


class SilentlyFailingWriter:
    """cv2.VideoWriter that, like OpenCV on a full disk, drops frames without a word."""

    def __init__(self, path, fourcc, fps, size, *, keep: int) -> None:
        self._real = cv2.VideoWriter(path, fourcc, fps, size)
        self._keep = keep

    def isOpened(self) -> bool:
        return self._real.isOpened()

    def write(self, bgr) -> None:
        if self._keep > 0:
            self._real.write(bgr)
            self._keep -= 1

    def release(self) -> None:
        self._real.release()


class WriterThatWritesNothing:
    def __init__(self, path, *_args) -> None:
        Path(path).touch()

    def isOpened(self) -> bool:
        return True

    def write(self, bgr) -> None:
        pass

    def release(self) -> None:
        pass


def test_frames_lost_by_the_writer_are_never_published_as_a_recording(tmp_path):
    rec = VideoRecorder(
        tmp_path,
        "v",
        fps=15,
        size=(64, 48),
        writer_factory=lambda *a: SilentlyFailingWriter(*a, keep=8),
    )
    for f in frames(15) * 2:
        rec.write(f)
    with pytest.raises(
        VideoError, match=r"only 8 of 30 frames can be read back.*v_0001\.incomplete\.avi"
    ):
        rec.stop()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v_0001.incomplete.avi"]
    assert read_frame_count(tmp_path / "v_0001.incomplete.avi") == 8  # what there is, kept
    again = VideoRecorder(tmp_path, "v", fps=15, size=(64, 48))
    again.write(frames(1)[0])
    assert again.stop().path.name == "v_0002.avi"  # the broken file's number stays taken


@pytest.mark.parametrize("threaded", [False, True])
def test_recording_stops_cleanly_when_the_disk_fills(tmp_path, threaded):
    free = [10**12]
    rec = VideoRecorder(
        tmp_path, "d", fps=10, size=(64, 48), threaded=threaded, disk_free=lambda d: free[0]
    )
    for k, f in enumerate(frames(20)):
        rec.write(f)
        for _ in range(5000):  # threaded: wait for the encoder to take the frame
            if rec.frames > k:
                break
            time.sleep(0.001)
    assert rec.frames == 20 and rec.stopped_reason == ""
    free[0] = 1000  # another process filled the disk
    image = frames(1)[0]
    with pytest.raises(VideoError, match=r"recording stopped: disk nearly full: 0\.0 MB free"):
        for _ in range(5000):  # threaded, the encoder thread notices: wait for it, not a time
            rec.write(image)
            if threaded:
                time.sleep(0.002)
    assert rec.stopped_reason.startswith("disk nearly full")
    out = rec.stop()
    assert out.path.name == "d_0001.avi" and out.stopped == rec.stopped_reason
    assert 20 <= out.frames < 5020 and read_frame_count(out.path) == out.frames


def test_a_file_that_stops_growing_stops_the_recording(tmp_path):
    from ppcm_gui.inspection.video import STALL_FRAMES

    rec = VideoRecorder(
        tmp_path, "g", fps=30, size=(16, 16), writer_factory=WriterThatWritesNothing
    )
    image = np.zeros((16, 16, 3), np.uint8)
    with pytest.raises(VideoError, match="stopped growing"):
        for _ in range(STALL_FRAMES + 60):
            rec.write(image)
    with pytest.raises(VideoError, match=r"0 of \d+ frames.*g_0001\.incomplete\.avi"):
        rec.stop()
    assert not (tmp_path / "g_0001.avi").exists()
