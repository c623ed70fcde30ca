"""Inspection sessions: naming, never-overwrite, crash safety, validation, scene ground truth."""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import numpy as np
import pytest
from fakes import kill_when_ready
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ppcm_gui.core.atomic import write_atomic
from ppcm_gui.core.commands import GoToConfiguration
from ppcm_gui.core.config import load_config
from ppcm_gui.core.snapshot import (
    CalibrationState,
    CalibrationView,
    GripperView,
    LoopStats,
    Samples,
    Snapshot,
    TubeStatus,
)
from ppcm_gui.core.station import GripperState, LinkHealth, StationFault
from ppcm_gui.devices.sim.endoscope import look_at
from ppcm_gui.devices.sim.scene import Scene
from ppcm_gui.inspection import (
    SESSION_FILE,
    InspectionError,
    Mark,
    Observation,
    PlanPoint,
    Session,
    SessionInfo,
    SessionStore,
    capture_stem,
    goto_saved_view,
    locate_in_scene,
    read_observation,
    read_sidecar,
    sanitise,
    saved_configuration,
    write_observation,
)

ROOT = Path(__file__).resolve().parents[1]
CONFIG = load_config(use_user_file=False)
SCENE = Scene.load("compressor")
IMAGE = np.random.default_rng(1).integers(0, 256, (48, 64, 3), dtype=np.uint8)


def make_snapshot(c: np.ndarray | None = None, pose: np.ndarray | None = None) -> Snapshot:
    """A plausible snapshot with a chosen configuration and tip pose."""
    if c is None:
        c = np.zeros((3, 3))
        c[:, 2] = [s.s_min_mm for s in CONFIG.sections]
    z = np.zeros(0)
    return Snapshot(
        seq=1,
        t=1.0,
        configuration=np.asarray(c, dtype=float),
        commanded=np.asarray(c, dtype=float),
        velocity_cmd=np.zeros((3, 3)),
        tip_pose=np.eye(4) if pose is None else np.asarray(pose, dtype=float),
        tendon_tension_n=np.full(9, 5.0),
        tendon_position_mm=np.zeros(9),
        tendon_velocity_mm_s=np.zeros(9),
        samples=Samples(z, z.reshape(0, 9), z.reshape(0, 3), z.reshape(0, 3)),
        grippers=GripperView((GripperState.CLOSED,) * 4, 1, 50.0, 0.6, (TubeStatus.FIXED,) * 3, ""),
        calibration=CalibrationView(CalibrationState.CALIBRATED, 1.0, "", None),
        safe_stop=None,
        station_faults=StationFault.NONE,
        link=LinkHealth(True, 0.003, 1, 1, description="test"),
        loop=LoopStats(500.0, 0.01, 0.05, 50.0, 0),
        compensation=True,
        backend="test",
    )


def new_session(root: Path, plan: tuple[PlanPoint, ...] = ()) -> Session:
    info = SessionInfo("ESN 700/123", "HPC", "3", 17, "LE", "A. Inspector", plan)
    return SessionStore(root).create(info)


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# ----------------------------------------------------------------- naming


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=60), st.integers(2, 30))
def test_sanitise_is_safe_bounded_and_idempotent(value, max_len):
    token = sanitise(value, max_len)
    assert re.fullmatch(r"[A-Za-z0-9-]+", token)
    assert len(token) <= max_len
    assert "_" not in token and not token.startswith("-") and not token.endswith("-")
    assert sanitise(token, max_len) == token


@pytest.mark.parametrize(
    ("raw", "expected"),
    [
        ("ESN 700/123", "ESN-700-123"),
        ("", "NA"),
        ("../..", "NA"),
        ("Émile_x", "Emile-x"),
        ("con", "conx"),
    ],
)
def test_sanitise_examples(raw, expected):
    assert sanitise(raw) == expected


@settings(max_examples=200, deadline=None)
@given(
    st.text(max_size=80),
    st.text(max_size=40),
    st.text(max_size=40),
    st.one_of(st.none(), st.integers(0, 9999)),
    st.sampled_from(["LE", "TE", "PS", "SS", "tip", "platform"]),
)
def test_capture_stem_has_five_fields_and_fits_capture_writer(esn, module, stage, blade, loc):
    stem = capture_stem(esn, module, stage, blade, loc)
    fields = stem.split("_")
    assert len(fields) == 5
    assert fields[2].startswith("stg")
    assert fields[3] == ("BNA" if blade is None else f"B{blade:03d}")
    assert re.fullmatch(r"[A-Za-z0-9_-]{1,64}", stem)  # CaptureWriter's prefix rule


def test_capture_stem_example():
    assert capture_stem("ESN", "HPC", "3", 17, "LE") == "ESN_HPC_stg3_B017_LE"


@pytest.mark.parametrize("blade", [-1, 10000, 1.5, True, "7"])
def test_bad_blade_is_named_in_the_error(blade):
    with pytest.raises(InspectionError, match=r"blade = .*allowed integer \[0, 9999\]"):
        capture_stem("E", "HPC", "3", blade, "LE")


def test_plan_point_rejects_unknown_location():
    with pytest.raises(InspectionError, match="location = 'XX': allowed LE, TE"):
        PlanPoint("3", 1, "XX")


# ----------------------------------------------------------------- never overwrite


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.sets(st.integers(1, 12), max_size=6),
    st.sets(st.integers(1, 12), max_size=3),
    st.integers(1, 3),
)
def test_clashing_names_never_overwrite(existing_png, existing_json, n_new):
    with tempfile.TemporaryDirectory() as tmp:
        session = new_session(Path(tmp))
        stem = session.stem()
        before = {}
        for n in existing_png:
            p = session.folder / f"{stem}_{n:04d}.png"
            p.write_bytes(f"old png {n}".encode())
        for n in existing_json:
            p = session.folder / f"{stem}_{n:04d}.json"
            p.write_bytes(f"old json {n}".encode())
        before = {p.name: digest(p) for p in session.folder.iterdir() if p.name != SESSION_FILE}
        names = [session.capture(IMAGE).image for _ in range(n_new)]
        assert len(set(names)) == n_new
        assert not set(names) & set(before)
        for name, h in before.items():
            assert digest(session.folder / name) == h
        for name in names:
            assert (session.folder / name).stat().st_size > 0


# ----------------------------------------------------------------- crash safety

_CHILD = textwrap.dedent(
    """
    import os, sys, time
    import numpy as np
    from ppcm_gui.inspection import SessionStore
    kill_at = int(sys.argv[2])
    session = SessionStore(sys.argv[1]).reopen_last()
    calls = [0]
    real = os.fsync
    def fsync(fd):
        calls[0] += 1
        if calls[0] == kill_at:
            print("ready", flush=True)
            time.sleep(60)
        real(fd)
    os.fsync = fsync
    session.capture(np.full((48, 64, 3), 200, np.uint8))
    print("done", flush=True)
    """
)


def _run_and_kill(root: Path, kill_at: int) -> None:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    with subprocess.Popen(
        [sys.executable, "-c", _CHILD, str(root), str(kill_at)],
        stdout=subprocess.PIPE,
        env=env,
        text=True,
    ) as proc:
        line = proc.stdout.readline().strip()
        assert line == "ready", f"child did not reach fsync call {kill_at}: {line!r}"
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL


# fsync calls inside Session.capture: 1 PNG data, 2 dir, 3 sidecar data, 4 dir, 5 session.json
@pytest.mark.parametrize("kill_at", [1, 3, 5])
def test_sigkill_mid_write_keeps_old_files_and_no_partial_final_name(tmp_path, kill_at):
    session = new_session(tmp_path, (PlanPoint("3", 17, "LE"),))
    session.set_current_point(0)
    first = session.capture(IMAGE)
    old = {p.name: digest(p) for p in session.folder.iterdir()}
    _run_and_kill(tmp_path, kill_at)
    for name, h in old.items():  # session.json included: the kill hit its temp file only
        assert digest(session.folder / name) == h, name
    for p in session.folder.iterdir():
        if p.name.startswith("."):
            continue  # hidden temp files are never read as captures
        size = p.stat().st_size
        if p.suffix == ".png" and size:
            assert p.read_bytes().startswith(b"\x89PNG") and p.read_bytes().endswith(
                b"IEND\xaeB`\x82"
            )
        elif p.suffix == ".json" and size:
            json.loads(p.read_text())
    # the console restarts: the session is reopened, nothing is lost
    again = SessionStore(tmp_path).reopen_last()
    assert again is not None and again.folder == session.folder
    assert again.captures[0] == first
    assert again.current_point == 0
    complete = kill_at == 5  # PNG and sidecar were published before the kill
    assert len(again.captures) == 1 + complete
    assert again.recovered == complete
    rec = again.capture(IMAGE)  # a later capture does not reuse a reserved name
    assert digest(again.folder / first.image) == old[first.image]
    assert rec.image not in {c.image for c in again.captures[:-1]}


def test_write_atomic_sigkill_keeps_old_content(tmp_path):
    target = tmp_path / "session.json"
    target.write_bytes(b'{"old": true}')
    code = textwrap.dedent(
        """
        import os, sys, time
        from pathlib import Path
        from ppcm_gui.core.atomic import write_atomic
        def fsync(fd):
            print("ready", flush=True)
            time.sleep(60)
        os.fsync = fsync
        write_atomic(Path(sys.argv[1]), b"x" * 5_000_000)
        """
    )
    kill_when_ready(code, str(target))
    assert target.read_bytes() == b'{"old": true}'
    assert [p.name for p in tmp_path.iterdir() if not p.name.startswith(".")] == ["session.json"]


# ----------------------------------------------------------------- sessions


def test_reopen_last_after_simulated_crash(tmp_path):
    store = SessionStore(tmp_path)
    done = new_session(tmp_path)
    done.capture(IMAGE)
    done.close()
    plan = (PlanPoint("3", 17, "LE"), PlanPoint("4", None, "TE", "rub marks"))
    live = store.create(SessionInfo("ESN9", "HPT", plan=plan, operator="op"))
    live.set_current_point(1)
    caps = [live.capture(IMAGE, make_snapshot()) for _ in range(2)]
    del live  # console dies: no close()
    again = store.reopen_last()
    assert again is not None
    assert again.info.esn == "ESN9" and again.plan == plan
    assert again.captures == caps and again.current_point == 1
    assert again.visited() == [False, True]
    assert [s.closed for s in store.list_sessions()] == [False, True]


def test_reopen_last_is_none_when_all_closed(tmp_path):
    new_session(tmp_path).close()
    assert SessionStore(tmp_path).reopen_last() is None
    assert SessionStore(tmp_path / "missing").list_sessions() == []


def test_capture_missing_from_session_json_is_recovered(tmp_path):
    session = new_session(tmp_path)
    a = session.capture(IMAGE)
    index = (session.folder / SESSION_FILE).read_bytes()
    b = session.capture(IMAGE)
    write_atomic(session.folder / SESSION_FILE, index)  # as if killed before the index update
    again = Session.load(session.folder)
    assert again.recovered == 1
    assert [c.image for c in again.captures] == [a.image, b.image]
    assert Session.load(session.folder).recovered == 0  # recovery was persisted


def test_closed_session_refuses_capture(tmp_path):
    session = new_session(tmp_path)
    session.close()
    with pytest.raises(InspectionError, match="closed"):
        session.capture(IMAGE)


def test_sidecar_holds_session_robot_and_camera(tmp_path):
    c = np.array([[0.01, 0.3, 60.0], [-0.005, 1.0, 50.0], [0.0, 0.0, 40.0]])
    session = new_session(tmp_path, (PlanPoint("3", 17, "LE", "FOD"),))
    session.set_current_point(0)
    rec = session.capture(IMAGE, make_snapshot(c), camera={"exposure_us": 900, "led": 0.7})
    data = read_sidecar(session.folder / rec.sidecar)
    ins = data["inspection"]
    assert (ins["esn"], ins["module"], ins["stage"], ins["blade"], ins["location"]) == (
        "ESN 700/123",
        "HPC",
        "3",
        17,
        "LE",
    )
    assert ins["plan_point"]["note"] == "FOD"
    assert data["camera"] == {"exposure_us": 900, "led": 0.7}
    assert np.allclose(data["tendon_tension_n"], 5.0)
    assert np.asarray(data["tip_pose"]).shape == (4, 4)
    assert data["observation"]["classification"] == "no_finding"
    assert rec.image == "ESN-700-123_HPC_stg3_B017_LE_0001.png"


# ----------------------------------------------------------------- observations


def test_observation_round_trip_leaves_png_untouched(tmp_path):
    session = new_session(tmp_path)
    rec = session.capture(IMAGE)
    png = digest(session.folder / rec.image)
    obs = Observation(
        "crack", "from the tip", (Mark("line", 1, 2, 31, 42), Mark("rect", 0, 0, 64, 48))
    )
    session.set_observation(rec.sidecar, obs)
    assert read_observation(session.folder / rec.sidecar) == obs
    assert digest(session.folder / rec.image) == png
    assert Session.load(session.folder).captures[0].classification == "crack"
    stored = json.loads((session.folder / rec.sidecar).read_text())["observation"]["marks"][0]
    assert stored["length_px"] == pytest.approx(50.0)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-1e4, 1e4, allow_nan=False), min_size=4, max_size=4))
def test_mark_length_is_euclidean(xs):
    m = Mark("line", *xs)
    assert m.length_px == pytest.approx(float(np.linalg.norm(np.subtract(xs[2:], xs[:2]))))


def test_mark_outside_image_is_refused_and_sidecar_unchanged(tmp_path):
    session = new_session(tmp_path)
    rec = session.capture(IMAGE)
    path = session.folder / rec.sidecar
    before = digest(path)
    with pytest.raises(InspectionError, match=r"x1 = 65: out of range, allowed \[0, 64\]"):
        write_observation(path, Observation("nick", "", (Mark("arrow", 0, 0, 65, 10),)))
    assert digest(path) == before


def test_bad_classification_names_allowed_values():
    with pytest.raises(InspectionError, match="classification = 'scratch': allowed no_finding"):
        Observation("scratch")


_JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-(10**6), 10**6) | st.floats() | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=8,
)


def _mutate(data: dict, path: list[str], value) -> dict:
    out = json.loads(json.dumps(data))
    node = out
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return out


_SIDECAR_PATHS = [
    ["image"],
    ["image", "width"],
    ["image", "height"],
    ["image", "file"],
    ["observation"],
    ["observation", "classification"],
    ["observation", "marks"],
    ["observation", "comment"],
    ["sections"],
    ["inspection"],
]


@pytest.fixture(scope="module")
def sample_capture(tmp_path_factory):
    session = new_session(tmp_path_factory.mktemp("fuzz"))
    rec = session.capture(IMAGE, make_snapshot())
    session.set_observation(rec.sidecar, Observation("dent", "x", (Mark("line", 1, 1, 5, 5),)))
    return session, rec


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.sampled_from(_SIDECAR_PATHS), _JSON)
def test_malformed_sidecar_gives_clear_error_and_changes_nothing(sample_capture, path, value):
    session, rec = sample_capture
    good = json.loads((session.folder / rec.sidecar).read_text())
    with tempfile.TemporaryDirectory() as tmp:
        side = Path(tmp) / "x.json"
        side.write_text(json.dumps(_mutate(good, path, value), allow_nan=True))
        before = digest(side)
        try:
            read_sidecar(side)
        except InspectionError as exc:
            assert str(side) in str(exc)
            with pytest.raises(InspectionError):
                write_observation(side, Observation())
        else:
            write_observation(side, Observation())  # valid after mutation: may be rewritten
            return
        assert digest(side) == before
        with contextlib.suppress(InspectionError):
            saved_configuration(side, CONFIG)


@settings(max_examples=50, deadline=None)
@given(st.binary(max_size=64))
def test_garbage_sidecar_bytes(data):
    with tempfile.TemporaryDirectory() as tmp:
        side = Path(tmp) / "x.json"
        side.write_bytes(data)
        with pytest.raises(InspectionError, match="sidecar"):
            read_sidecar(side)
        with pytest.raises(InspectionError):
            saved_configuration(side)
        assert side.read_bytes() == data


_SESSION_PATHS = [
    ["version"],
    ["esn"],
    ["module"],
    ["plan"],
    ["captures"],
    ["current_point"],
    ["closed"],
    ["location"],
    ["blade"],
    ["videos"],
    ["created_utc"],
]


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.sampled_from(_SESSION_PATHS), _JSON)
def test_malformed_session_file_gives_clear_error_and_changes_nothing(sample_capture, path, value):
    session, _ = sample_capture
    good = json.loads((session.folder / SESSION_FILE).read_text())
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        f = folder / SESSION_FILE
        f.write_text(json.dumps(_mutate(good, path, value), allow_nan=True))
        before = digest(f)
        try:
            Session.load(folder)
        except InspectionError as exc:
            assert str(f) in str(exc)
            assert digest(f) == before
            assert [p.name for p in folder.iterdir()] == [SESSION_FILE]
        assert SessionStore(folder.parent).list_sessions() is not None


def test_plan_entries_in_session_file_are_validated(tmp_path):
    session = new_session(tmp_path, (PlanPoint("3", 1, "LE"),))
    d = json.loads((session.folder / SESSION_FILE).read_text())
    d["plan"][0]["blade"] = -4
    (session.folder / SESSION_FILE).write_text(json.dumps(d))
    with pytest.raises(InspectionError, match=r"plan\[0\].*blade = -4"):
        Session.load(session.folder)


# ----------------------------------------------------------------- return to a saved view


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_saved_configuration_round_trips(data):
    rows = []
    for sec in CONFIG.sections:
        k = data.draw(st.floats(-sec.kappa_max_per_mm, sec.kappa_max_per_mm))
        phi = data.draw(st.floats(-math.pi, math.pi))
        s = data.draw(st.floats(sec.s_min_mm, sec.s_max_mm))
        rows.append((k, phi, s))
    with tempfile.TemporaryDirectory() as tmp:
        session = new_session(Path(tmp))
        rec = session.capture(IMAGE, make_snapshot(np.array(rows)))
        got = saved_configuration(session.folder / rec.sidecar, CONFIG)
        np.testing.assert_allclose(np.array(got), np.array(rows), rtol=1e-12, atol=1e-12)
        cmd = goto_saved_view(session.folder / rec.sidecar, CONFIG)
        assert isinstance(cmd, GoToConfiguration) and cmd.configuration == got


def test_saved_configuration_out_of_range_is_refused(tmp_path):
    session = new_session(tmp_path)
    c = np.zeros((3, 3))
    c[:, 2] = [s.s_min_mm for s in CONFIG.sections]
    c[1, 2] = 5000.0
    rec = session.capture(IMAGE, make_snapshot(c))
    with pytest.raises(InspectionError, match=r"sections\[1\]\.s_mm = 5000.0: out of range"):
        saved_configuration(session.folder / rec.sidecar, CONFIG)
    no_robot = session.capture(IMAGE)
    with pytest.raises(InspectionError, match="expected 3 sections"):
        saved_configuration(session.folder / no_robot.sidecar)


# ----------------------------------------------------------------- scene ground truth


def _normal_base(stage: int, blade: int) -> np.ndarray:
    k = SCENE.blade_id(stage, blade)
    c = SCENE.blades.center[k]
    return SCENE.to_base(c + SCENE.blades.normal[k]) - SCENE.to_base(c)


def aimed_pose(stage: int, blade: int, span: float, chord: float, side: float) -> np.ndarray:
    """A camera 2 mm off the blade face (inside the passage) looking at (span, chord)."""
    target = SCENE.blade_point(stage, blade, span, chord)
    eye = target + side * 2.0 * _normal_base(stage, blade)
    return look_at(eye, target, up=SCENE.engine_axis)


@settings(max_examples=40, deadline=None)
@given(
    st.data(),
    st.floats(0.3, 0.7),
    st.floats(0.3, 0.7),
    st.sampled_from([-1.0, 1.0]),
)
def test_auto_location_matches_scene_ground_truth(data, span, chord, side):
    stage = data.draw(st.integers(0, len(SCENE.stages) - 1))
    blade = data.draw(st.integers(0, SCENE.stages[stage].blade_count - 1))
    loc = locate_in_scene(SCENE, aimed_pose(stage, blade, span, chord, side))
    assert loc is not None
    assert (loc.stage_index, loc.blade) == (stage, blade)
    assert loc.stage == SCENE.stages[stage].name
    assert loc.span == pytest.approx(span, abs=1e-6) and loc.chord == pytest.approx(chord, abs=1e-6)
    assert loc.location == ("PS" if side > 0 else "SS")
    assert loc.distance_mm == pytest.approx(2.0, abs=1e-6)


@pytest.mark.parametrize(
    ("span", "chord", "expected"),
    [(0.5, 0.05, "LE"), (0.5, 0.95, "TE"), (0.95, 0.5, "tip"), (0.05, 0.5, "platform")],
)
def test_auto_location_edges(span, chord, expected):
    loc = locate_in_scene(SCENE, aimed_pose(1, 3, span, chord, 1.0))
    assert loc is not None and loc.location == expected and (loc.stage_index, loc.blade) == (1, 3)


def test_auto_location_none_when_looking_at_the_casing():
    pose = look_at(np.array([0.0, 0.0, 5.0]), np.array([0.0, 0.0, -1.0]))  # back out the port
    assert locate_in_scene(SCENE, pose) is None
    with pytest.raises(InspectionError, match="4x4"):
        locate_in_scene(SCENE, np.eye(3))


def test_session_capture_in_simulation_names_the_blade_under_the_centre(tmp_path):
    session = SessionStore(tmp_path).create(SessionInfo("E1", "HPC"))
    pose = aimed_pose(2, 11, 0.5, 0.03, 1.0)
    rec = session.capture(IMAGE, make_snapshot(pose=pose), scene=SCENE)
    name = SCENE.stages[2].name
    assert rec.image == f"E1_HPC_stg{name}_B011_LE_0001.png"
    auto = read_sidecar(session.folder / rec.sidecar)["inspection"]["auto_location"]
    assert (auto["stage_index"], auto["blade"]) == (2, 11)


def test_foreign_or_invalid_sidecars_are_not_recovered_and_left_alone(tmp_path):
    session = new_session(tmp_path)
    a = session.capture(IMAGE)
    index = (session.folder / SESSION_FILE).read_bytes()
    b = session.capture(IMAGE)
    c = session.capture(IMAGE)
    write_atomic(session.folder / SESSION_FILE, index)
    for rec, key, value in ((b, "blade", -3), (c, "session_created_utc", "another session")):
        path = session.folder / rec.sidecar
        data = json.loads(path.read_text())
        data["inspection"][key] = value
        path.write_text(json.dumps(data))
    before = {p.name: digest(p) for p in session.folder.iterdir() if p.name != SESSION_FILE}
    again = Session.load(session.folder)
    assert again.recovered == 0 and [r.image for r in again.captures] == [a.image]
    assert {p.name: digest(p) for p in session.folder.iterdir() if p.name != SESSION_FILE} == before


def test_camera_from_extra_is_kept(tmp_path):
    session = new_session(tmp_path)
    rec = session.capture(IMAGE, extra={"camera": "sim", "frame_seq": 4})
    data = read_sidecar(session.folder / rec.sidecar)
    assert data["camera"] == "sim" and data["frame_seq"] == 4


# ----------------------------------------------------------------- hostile files (issue 13)

HOSTILE = {
    "deep": b"[" * 100_000,
    "deep_object": b'{"a": ' * 5000 + b"1" + b"}" * 5000,
    "moderately_deep": b'{"x": ' + b"[" * 200 + b"]" * 200 + b"}",
    "huge_int": b'{"version": ' + b"7" * 5000 + b"}",
    "nan": b'{"version": NaN}',
}


@pytest.mark.parametrize("name", sorted(HOSTILE))
def test_hostile_session_file_is_refused_clearly_and_the_store_still_lists(tmp_path, name):
    good = new_session(tmp_path)
    bad = tmp_path / "bad_session"
    bad.mkdir()
    (bad / SESSION_FILE).write_bytes(HOSTILE[name])
    with pytest.raises(InspectionError, match=r"bad_session/session\.json: ") as exc:
        Session.load(bad)
    assert len(str(exc.value)) < 400
    store = SessionStore(tmp_path)
    assert [s.folder for s in store.list_sessions()] == [good.folder]
    assert len(store.skipped) == 1 and "bad_session" in store.skipped[0]
    assert store.reopen_last().folder == good.folder
    assert (bad / SESSION_FILE).read_bytes() == HOSTILE[name]  # left alone


@pytest.mark.parametrize("name", sorted(HOSTILE))
def test_hostile_stray_json_in_a_session_folder_is_skipped_with_its_reason(tmp_path, name):
    session = new_session(tmp_path)
    rec = session.capture(IMAGE)
    stray = session.folder / "stray.json"
    stray.write_bytes(HOSTILE[name])
    again = SessionStore(tmp_path).reopen_last()
    assert again is not None and again.captures == [rec] and again.recovered == 0
    assert len(again.skipped) == 1 and "stray.json" in again.skipped[0]
    assert stray.read_bytes() == HOSTILE[name]


@pytest.mark.parametrize(
    ("raw", "match"),
    [
        (b"[" * 100_000, "nested more than 32 levels"),
        (b'{"v": ' + b"1" * 5000 + b"}", "integer of 5000 digits: allowed at most 30"),
        (b'{"v": Infinity}', "Infinity is not a number JSON allows"),
    ],
)
def test_hostile_sidecar_reasons(tmp_path, raw, match):
    path = tmp_path / "x.json"
    path.write_bytes(raw)
    with pytest.raises(InspectionError, match=match):
        read_sidecar(path)


def test_oversized_files_are_refused_before_reading(tmp_path, monkeypatch):
    from ppcm_gui.inspection import storage

    session = new_session(tmp_path)
    monkeypatch.setattr(storage, "MAX_SESSION_BYTES", 100)
    with pytest.raises(InspectionError, match=r"\d+ bytes, allowed at most 100 bytes"):
        Session.load(session.folder)


def _session_with_records(tmp_path: Path, n: int) -> Path:
    """A session.json listing ``n`` captures (text built directly: 200k dicts are slow)."""
    session = new_session(tmp_path)
    data = json.loads((session.folder / SESSION_FILE).read_text())
    data["captures"] = []
    head, tail = json.dumps(data).split('"captures": []')
    rec = (
        '{"image": "x_%06d.png", "sidecar": "x_%06d.json", "time_utc": "", "stage": "3", '
        '"blade": 1, "location": "LE", "point": null}'
    )
    body = ",".join(rec % (k, k) for k in range(n))
    (session.folder / SESSION_FILE).write_text(f'{head}"captures": [{body}]{tail}')
    return session.folder


def test_capture_count_is_bounded_on_load_and_on_capture(tmp_path, monkeypatch):
    from ppcm_gui.inspection import storage

    monkeypatch.setattr(storage, "MAX_CAPTURES", 50)
    folder = _session_with_records(tmp_path, 51)
    with pytest.raises(InspectionError, match="captures: 51 entries, allowed at most 50"):
        Session.load(folder)
    ok = Session.load(_session_with_records(tmp_path / "ok", 50))
    with pytest.raises(InspectionError, match="holds 50 captures, allowed at most 50"):
        ok.capture(IMAGE)


def test_defaults_bound_a_session_of_200k_records(tmp_path):
    folder = _session_with_records(tmp_path, 200_000)
    with pytest.raises(InspectionError, match="allowed at most"):
        Session.load(folder)


def test_lone_surrogate_esn_is_refused_on_load_with_its_escape(tmp_path):
    session = new_session(tmp_path)
    path = session.folder / SESSION_FILE
    data = json.loads(path.read_text())
    data["esn"] = "\ud800"
    path.write_text(json.dumps(data))  # ensure_ascii: the file holds the escape "\ud800"
    with pytest.raises(InspectionError, match=r"esn = '\\\\ud800': contains a lone surrogate"):
        Session.load(session.folder)
    with pytest.raises(InspectionError, match="lone surrogate"):
        SessionInfo("E\udfff", "HPC")
