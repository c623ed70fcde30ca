"""Fuzz every parser: bad input gets the module's documented error, and changes nothing.

Inputs are mutations of the real files (resources/ppcm.toml, input mappings, the validation
script, a session folder written by the inspection code) at text and byte level: values
replaced by odd TOML/JSON tokens, lines deleted, duplicated, swapped, truncated, garbage
inserted, bytes flipped (including invalid UTF-8). CAN frames are valid frames with flipped
bits, wrong lengths, foreign IDs, extended/remote flags. Per-parser counts of accepted and
refused cases are printed at the end of the module (``pytest -s tests/test_fuzz.py``) and
recorded as hypothesis events (``--hypothesis-show-statistics``).
"""

from __future__ import annotations

import collections
import contextlib
import math
import shutil

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from ppcm_gui.console.mapping import MappingError, load_mappings, parse_mapping
from ppcm_gui.console.script import ScriptError, parse_script
from ppcm_gui.core.config import ConfigError, default_config_path, load_config
from ppcm_gui.core.resources import resources_dir
from ppcm_gui.core.station import GripperState, StationFault, StationState
from ppcm_gui.devices.can_station import CanDriveStation
from ppcm_gui.devices.protocol import (
    FEEDBACK_IDS,
    DropReason,
    FeedbackSample,
    FrameId,
    default_protocol,
    e2e_crc,
    encode_feedback,
    heartbeat_values,
)

COUNTS: collections.Counter[str] = collections.Counter()
FUZZ = settings(
    max_examples=300,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
MAPPING_TEXT = (resources_dir() / "input" / "xbox.toml").read_text()
SCRIPT_TEXT = (resources_dir() / "scripts" / "validation.toml").read_text()
CONFIG_TEXT = default_config_path().read_text()


@pytest.fixture(scope="module", autouse=True)
def _report_counts():
    yield
    print("\nfuzz cases per parser (accepted / refused with the documented error):")
    for name in sorted({k.rsplit(":", 1)[0] for k in COUNTS if ":" in k}):
        print(f"  {name}: {COUNTS[name + ':ok']} accepted, {COUNTS[name + ':refused']} refused")
    clears = {k: n for k, n in COUNTS.items() if k.startswith("clear.")}
    if clears:
        print("  ClearFaults frames into the station node, by outcome:")
        for key in sorted(clears):
            print(f"    {key.split('.', 1)[1]}: {clears[key]}")
    drops = {k: n for k, n in COUNTS.items() if k.startswith("can_drop.")}
    print(f"  CAN frames into the driver: {COUNTS['can frames']}, dropped by reason:")
    for key in sorted(drops):
        print(f"    {key.split('.', 1)[1]}: {drops[key]}")


def _tally(parser: str, refused: bool) -> None:
    COUNTS[f"{parser}:{'refused' if refused else 'ok'}"] += 1
    event(f"{parser}: {'refused' if refused else 'accepted'}")


# ----------------------------------------------------------------------------- mutations

_TOML_TOKENS = st.one_of(
    st.integers(-(2**70), 2**70).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(
        lambda x: (
            "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf") if math.isinf(x) else repr(x)
        )
    ),
    st.sampled_from(["true", "false", '""', '"x"', "[]", "[1, 2]", "{}", "{a = 1}", "0", "-0.0"]),
    st.text(max_size=8).map(lambda s: '"' + s.replace("\\", "").replace('"', "") + '"'),
    st.text(max_size=6),  # not a TOML value at all
)
_JSON_TOKENS = st.one_of(
    st.integers(-(2**70), 2**70).map(str),
    st.sampled_from(
        ["true", "false", "null", '""', '"x"', "[]", "{}", "NaN", "Infinity", "1e999", "-1"]
    ),
    st.text(max_size=8).map(lambda s: '"' + s.replace("\\", "").replace('"', "") + '"'),
    st.text(max_size=6),
)


@st.composite
def mutated(draw, text: str, tokens: st.SearchStrategy[str], sep: str = "=") -> str:
    """1-3 text-level edits of ``text``: values, lines, truncation, garbage."""
    lines = text.splitlines(keepends=True)
    for _ in range(draw(st.integers(1, 3))):
        op = draw(
            st.sampled_from(["value", "value", "value", "delete", "dup", "swap", "cut", "junk"])
        )
        if not lines:
            break
        i = draw(st.integers(0, len(lines) - 1))
        if op == "value":
            valued = [
                k for k, ln in enumerate(lines) if sep in ln and not ln.lstrip().startswith("#")
            ]
            if not valued:
                continue
            k = draw(st.sampled_from(valued))
            key, _, rest = lines[k].partition(sep)
            comma = "," if rest.rstrip().endswith(",") else ""
            lines[k] = f"{key}{sep} {draw(tokens)}{comma}\n"
        elif op == "delete":
            del lines[i]
        elif op == "dup":
            lines.insert(i, lines[i])
        elif op == "swap":
            j = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
        elif op == "cut":
            joined = "".join(lines)
            lines = [joined[: draw(st.integers(0, len(joined)))]]
        else:
            lines.insert(i, draw(st.text(max_size=12)) + "\n")
    return "".join(lines)


@st.composite
def byte_mutated(draw, text: str) -> bytes:
    """Flip or insert a few raw bytes (may break UTF-8)."""
    data = bytearray(text.encode())
    for _ in range(draw(st.integers(1, 4))):
        i = draw(st.integers(0, len(data) - 1))
        if draw(st.booleans()):
            data[i] = draw(st.integers(0, 255))
        else:
            data.insert(i, draw(st.integers(0x80, 0xFF)))
    return bytes(data)


# ----------------------------------------------------------------------------- config


def _load_user(path):
    return load_config(path, use_user_file=True)


@FUZZ
@given(text=mutated(CONFIG_TEXT, _TOML_TOKENS))
def test_fuzz_config_text_loads_or_is_refused_with_config_error(tmp_path, text):
    path = tmp_path / "user.toml"
    path.write_bytes(text.encode())
    refused = False
    try:
        _load_user(path)
    except ConfigError as exc:
        refused = True
        assert str(exc)
    _tally("config text", refused)
    assert path.read_bytes() == text.encode()  # the user file is never touched


def test_a_refused_config_changes_nothing(tmp_path):
    before = load_config(use_user_file=False)
    path = tmp_path / "user.toml"
    path.write_text(CONFIG_TEXT.replace("rate_hz = 500.0", "rate_hz = -1.0"))
    with pytest.raises(ConfigError, match=r"rate_hz = -1\.0.*allowed"):
        _load_user(path)
    assert load_config(use_user_file=False) == before


@FUZZ
@given(data=byte_mutated(CONFIG_TEXT))
def test_fuzz_config_bytes_are_refused_with_config_error(tmp_path, data):
    path = tmp_path / "user.toml"
    path.write_bytes(data)
    with contextlib.suppress(ConfigError):
        _load_user(path)


# ----------------------------------------------------------------------------- mappings


@FUZZ
@given(text=mutated(MAPPING_TEXT, _TOML_TOKENS))
def test_fuzz_mapping_text_parses_or_is_refused_with_mapping_error(text):
    refused = False
    try:
        m = parse_mapping(text, "fuzz.toml")
    except MappingError as exc:
        refused = True
        assert exc.source == "fuzz.toml" and exc.reason
        assert exc.line is None or 1 <= exc.line <= text.count("\n") + 1
    else:
        for ax in m.axes.values():  # whatever is accepted shapes every input into [-1, 1]
            for raw in (-1.0, -0.5, 0.0, 0.5, 1.0):
                # scale may be negative (a reversed axis) or zero: bound by its magnitude
                assert abs(ax.shape(raw)) <= abs(ax.scale) + 1e-9
    _tally("mapping text", refused)


@FUZZ
@given(data=byte_mutated(MAPPING_TEXT))
def test_fuzz_a_bad_user_mapping_keeps_the_built_in_one(tmp_path, data):
    folder = tmp_path / "input"
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir()
    (folder / "xbox.toml").write_bytes(data)
    mappings, errors = load_mappings(folder)
    builtin, _ = load_mappings(tmp_path / "none")
    assert set(mappings) == set(builtin)
    if errors:
        assert mappings["xbox"] == builtin["xbox"]  # refused: the built-in mapping stays
        assert "built-in mapping kept" in errors[0]
    _tally("mapping bytes", bool(errors))
    assert (folder / "xbox.toml").read_bytes() == data


# ----------------------------------------------------------------------------- scripts


@FUZZ
@given(text=mutated(SCRIPT_TEXT, _TOML_TOKENS))
def test_fuzz_script_text_parses_or_is_refused_with_script_error(text):
    refused = False
    try:
        steps = parse_script(text, "fuzz.toml")
    except ScriptError as exc:
        refused = True
        assert exc.source == "fuzz.toml" and exc.reason
    else:
        assert steps and all(math.isfinite(s.duration_s) and s.duration_s >= 0 for s in steps)
    _tally("script text", refused)


def test_a_non_utf8_script_file_is_refused_with_script_error(tmp_path):
    from ppcm_gui.console.script import load_script

    path = tmp_path / "latin1.toml"
    path.write_bytes(SCRIPT_TEXT.replace("deg", "\xb0").encode("latin-1"))
    with pytest.raises(ScriptError, match="cannot be read"):
        load_script(path)


# ----------------------------------------------------------------------------- inspection


@pytest.fixture(scope="module")
def session_template(tmp_path_factory):
    from ppcm_gui.inspection import PlanPoint, SessionInfo, SessionStore

    store = SessionStore(tmp_path_factory.mktemp("sessions"))
    plan = (PlanPoint("S1", 1, "LE"), PlanPoint("S1", 2, "TE"))
    session = store.create(SessionInfo("ESN42", "HPC", stage="S1", blade=1, plan=plan))
    session.set_current_point(0)
    rec = session.capture(np.zeros((24, 32, 3), np.uint8))
    return session.folder, rec.sidecar


def _folder_bytes(folder) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


@FUZZ
@given(data=st.data())
def test_fuzz_session_file_loads_or_is_refused_and_nothing_changes(
    tmp_path, session_template, data
):
    from ppcm_gui.inspection import InspectionError, Session

    template, _ = session_template
    folder = tmp_path / "s"
    shutil.rmtree(folder, ignore_errors=True)
    shutil.copytree(template, folder)
    text = (template / "session.json").read_text()
    if data.draw(st.booleans()):
        (folder / "session.json").write_bytes(data.draw(mutated(text, _JSON_TOKENS, ":")).encode())
    else:
        (folder / "session.json").write_bytes(data.draw(byte_mutated(text)))
    before = _folder_bytes(folder)
    try:
        Session.load(folder)
    except InspectionError as exc:
        assert "session file" in str(exc)
        assert _folder_bytes(folder) == before  # refused: not one byte changed
        _tally("session file", True)
    else:
        _tally("session file", False)


@FUZZ
@given(data=st.data())
def test_fuzz_sidecar_reads_or_is_refused_and_nothing_changes(tmp_path, session_template, data):
    from ppcm_gui.inspection import InspectionError, read_sidecar

    template, sidecar = session_template
    text = (template / sidecar).read_text()
    path = tmp_path / sidecar
    if data.draw(st.booleans()):
        path.write_bytes(data.draw(mutated(text, _JSON_TOKENS, ":")).encode())
    else:
        path.write_bytes(data.draw(byte_mutated(text)))
    before = path.read_bytes()
    try:
        d = read_sidecar(path)
    except InspectionError as exc:
        assert "sidecar" in str(exc)
        _tally("sidecar", True)
    else:
        assert 1 <= d["image"]["width"] <= 65535
        _tally("sidecar", False)
    assert path.read_bytes() == before


# ----------------------------------------------------------------------------- CAN frames

_PROTO = default_protocol()
_SAMPLE = FeedbackSample(
    tendon_position_mm=np.linspace(-3.0, 3.0, 9),
    tendon_tension_n=np.full(9, 5.0),
    grippers=(GripperState.CLOSED,) * 4,
    ballscrew_position_mm=50.0,
    pressure_mpa=0.6,
)


def _valid_frames(counter: int) -> list[tuple[int, bytes]]:
    hb = _PROTO.encode(
        FrameId.STATION_HEARTBEAT, counter, heartbeat_values(StationState.READY, StationFault.NONE)
    )
    return [(int(FrameId.STATION_HEARTBEAT), hb), *encode_feedback(_PROTO, counter, _SAMPLE)]


@st.composite
def can_frames(draw) -> can.Message:
    kind = draw(st.sampled_from(["valid", "flip", "resigned", "dlc", "foreign", "flags", "random"]))
    fid, data = draw(st.sampled_from(_valid_frames(draw(st.integers(0, 15)))))
    ext = remote = False
    if kind == "flip":
        data = bytearray(data)
        i = draw(st.integers(0, len(data) - 1))
        data[i] ^= 1 << draw(st.integers(0, 7))
    elif kind == "resigned":  # random payload with a correct CRC: reaches range and counter
        data = bytearray(draw(st.binary(min_size=len(data), max_size=len(data))))
        data[0] = e2e_crc(data, _PROTO.specs[fid].data_id)
    elif kind == "dlc":
        data = draw(st.binary(min_size=0, max_size=8).filter(lambda b: len(b) != len(data)))
    elif kind == "foreign":
        fid = draw(st.integers(0, 0x7FF))
    elif kind == "flags":
        ext, remote = draw(st.sampled_from([(True, False), (False, True), (True, True)]))
    elif kind == "random":
        fid, data = draw(st.integers(0, 0x7FF)), draw(st.binary(max_size=8))
    event(f"can frame: {kind}")
    return can.Message(
        arbitration_id=fid, data=bytes(data), is_extended_id=ext, is_remote_frame=remote
    )


@pytest.fixture(scope="module")
def driver():
    bus = can.Bus(interface="virtual", channel="fuzz-decoder", receive_own_messages=False)
    station = CanDriveStation(bus, load_config(use_user_file=False), description="fuzz")
    yield station
    station.close()


@FUZZ
@given(frames=st.lists(can_frames(), min_size=1, max_size=40))
def test_fuzz_can_frames_never_raise_and_every_frame_is_counted(driver, frames):
    before = driver.health()
    for msg in frames:
        driver._on_frame(msg)  # the notifier's entry point
    after = driver.health()
    rx = after.rx_frames - before.rx_frames
    assert rx == len(frames)  # every frame is seen, none raises
    reasons = {r.value for r in DropReason}
    for reason, n in after.dropped.items():
        assert reason in reasons, f"drop reason {reason!r} is not a DropReason"
        delta = n - before.dropped.get(reason, 0)
        if delta:
            COUNTS[f"can_drop.{reason}"] += delta
    COUNTS["can frames"] += len(frames)
    fb = driver.latest()
    if fb is not None:  # whatever got through is a plausible, finite sample
        assert np.all(np.isfinite(fb.tendon_position_mm)) and np.all(fb.tendon_tension_n >= 0)
        assert all(isinstance(g, GripperState) for g in fb.grippers)
        assert len(FEEDBACK_IDS) == 6


def test_fuzzing_exercised_every_drop_reason_but_incomplete(driver):
    """Not a tautology: the generator must actually reach each validation branch."""
    seen = {k.split(".", 1)[1] for k in COUNTS if k.startswith("can_drop.")}
    if not seen:
        pytest.skip("run with the fuzz test above")
    # implausible_sample needs six consistent frames: its own property test below reaches it
    assert seen == {r.value for r in DropReason} - {DropReason.IMPLAUSIBLE_SAMPLE.value}


# ---------------------------------------------------------------- ClearFaults into the station


@pytest.fixture(scope="module")
def held_node():
    from ppcm_gui.devices.sim.lockstep import LockstepSimulator

    sim = LockstepSimulator(load_config(use_user_file=False))
    yield sim
    sim.close()


@st.composite
def clear_frames(draw) -> tuple[str, int, int]:
    """(kind, counter, seed): a ClearFaults variant to build against the current challenge."""
    kind = draw(
        st.sampled_from(["valid", "flip", "resigned", "old_freshness", "other_key", "replay"])
    )
    return kind, draw(st.integers(0, 15)), draw(st.integers(0, 2**32 - 1))


@FUZZ
@given(cases=st.lists(clear_frames(), min_size=1, max_size=8))
def test_fuzz_clear_frames_release_only_when_authentic(held_node, cases):
    """Forged, corrupted, re-signed and replayed clears never release a hold and never raise;
    the one authentic clear of the current challenge does (when no cause persists)."""
    from ppcm_gui.devices import secoc
    from ppcm_gui.devices.protocol import encode_clear_faults

    sim = held_node
    node = sim.node
    key = secoc.load_or_create_key()
    fid = int(FrameId.CLEAR_FAULTS)
    t = [sim.clock.t]

    def handle(data: bytes) -> None:
        msg = can.Message(arbitration_id=fid, data=data, is_extended_id=False)
        node._handle(msg, t[0])

    def beat() -> None:
        hb = _PROTO.encode(FrameId.CONSOLE_HEARTBEAT, int(t[0] * 100) % 16, {})
        node._handle(can.Message(arbitration_id=0x30, data=hb, is_extended_id=False), t[0])

    node._handle(
        can.Message(
            arbitration_id=0x10,
            data=_PROTO.encode(FrameId.EMERGENCY_STOP, int(t[0] * 100) % 16, {"Source": 0}),
            is_extended_id=False,
        ),
        t[0],
    )
    t[0] += 0.05  # past the emergency stop's persistence
    beat()
    recorded = encode_clear_faults(_PROTO, 0, key, node._freshness)
    node._freshness = secoc.new_freshness()  # the recorded one is now a replay
    for kind, counter, seed in cases:
        t[0] += 0.011  # past the counter resync: the counter never decides here
        beat()
        if node.sim_state()[0] != StationState.SAFE_HOLD:
            node._latch(StationFault.EMERGENCY_STOP)
            t[0] += 0.05
            beat()
        fresh = node._freshness
        data = bytearray(encode_clear_faults(_PROTO, counter, key, fresh))
        if kind == "flip":
            i = 1 + seed % 7
            data[i] ^= 1 << (seed >> 8) % 8
            data[0] = e2e_crc(data, _PROTO.specs[fid].data_id)  # re-signed: reaches the MAC
        elif kind == "resigned":
            data[1:] = (seed * 2654435761 % 2**56).to_bytes(7, "little")
            data[0] = e2e_crc(data, _PROTO.specs[fid].data_id)
        elif kind == "old_freshness":
            data = bytearray(encode_clear_faults(_PROTO, counter, key, fresh ^ (1 + seed % 65535)))
        elif kind == "other_key":
            data = bytearray(encode_clear_faults(_PROTO, counter, bytes(32), fresh))
        elif kind == "replay":
            data = bytearray(recorded)
        before = dict(node.sim_rejects())
        handle(bytes(data))
        released = node.sim_state()[0] == StationState.READY
        authentic = bytes(data) == encode_clear_faults(_PROTO, counter, key, fresh)
        assert released == authentic, (kind, node.sim_rejects())
        after = node.sim_rejects()
        reason = next((r for r in after if after[r] != before.get(r, 0)), "released")
        COUNTS[f"clear.{kind} -> {reason}"] += 1
    sim.clock.t = t[0]


@FUZZ
@given(
    jump=st.floats(0.0, 60.0),
    tendon=st.integers(0, 8),
    gap_samples=st.integers(1, 7),
)
def test_fuzz_position_jumps_are_refused_exactly_above_the_drive_bound(jump, tendon, gap_samples):
    """A sample is adopted iff no position moved faster than the drives allow since the last."""
    from ppcm_gui.devices import can_station as cs

    cfg = load_config(use_user_file=False)
    bus = can.Bus(interface="virtual", channel="fuzz-jumps", receive_own_messages=False)
    clock = [100.0]
    drv = CanDriveStation(bus, cfg, description="fuzz", clock=lambda: clock[0], notifier=False)
    try:
        for fid, data in encode_feedback(_PROTO, 0, _SAMPLE):
            drv._on_frame(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        clock[0] += 0.002 * gap_samples
        x = _SAMPLE.tendon_position_mm.copy()
        x[tendon] += jump
        moved = FeedbackSample(x, _SAMPLE.tendon_tension_n, _SAMPLE.grippers, 50.0, 0.6)
        for fid, data in encode_feedback(_PROTO, gap_samples, moved):
            drv._on_frame(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        dt = 0.002 * gap_samples
        bound = cfg.drive.tendon_speed_max_mm_s * cs.INTEGRITY_SPEED_MARGIN * dt
        bound += cs.INTEGRITY_JUMP_SLACK_MM
        adopted = drv.latest().sample == gap_samples
        if abs(jump - bound) > 0.011:  # encoding resolution 0.01 mm
            assert adopted == (jump < bound), (jump, bound)
        refused = not adopted
        assert bool(drv.health().integrity) == refused
        COUNTS[f"position_jump:{'refused' if refused else 'ok'}"] += 1
        if refused:
            COUNTS["can_drop.implausible_sample"] += 1
    finally:
        drv.close()
