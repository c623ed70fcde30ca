"""Script parsing (line numbers, reasons), the runner's timing, telemetry, headless arguments."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ppcm_gui.console.script import (
    RESEND_S,
    ScriptError,
    ScriptRunner,
    load_script,
    parse_script,
)
from ppcm_gui.core import commands as cmd
from ppcm_gui.core.resources import resource_path

GOOD = """\
# a comment
[[step]]
label = "bend"
section = "proximal"
kappa_dot = 0.002
duration_s = 4

[[step]]
wait_s = 1

[[step]]
grippers = "close_all"

[[step]]
section = "middle"
phi_dot_deg = 90
duration_s = 0.5

[[step]]
compensation = false
compensation_mode = "per_tendon"

[[step]]
params = { kp_mm_s_per_n = 0.8 }

[[step]]
straighten = true
timeout_s = 5
"""


def test_good_script_parses():
    steps = parse_script(GOOD)
    assert [s.kind for s in steps] == [
        "section",
        "wait_s",
        "grippers",
        "section",
        "compensation",
        "params",
        "straighten",
    ]
    assert steps[0].section == 0 and steps[0].kappa_dot == 0.002 and steps[0].label == "bend"
    assert steps[3].phi_dot == pytest.approx(math.pi / 2)
    assert steps[2].grippers == (True, True, True, True)
    assert steps[4].compensation is False and steps[4].compensation_mode == "per_tendon"
    assert steps[0].line == 2 and steps[1].line == 8


def test_shipped_validation_script_is_valid():
    steps = load_script(resource_path("scripts", "validation.toml"))
    labels = {s.label for s in steps}
    assert {"extend", "a", "b", "c"} <= labels


@pytest.mark.parametrize(
    ("text", "line", "reason"),
    [
        ('[[step]]\nsection = "elbow"\nduration_s = 1\n', 2, "section = 'elbow'"),
        ("[[step]]\nwait_s = 1\n\n[[step]]\nwait_s = -2\n", 5, "out of range"),
        ('[[step]]\nsection = "distal"\nkappa_dot = 0.1\n', 1, "duration_s is required"),
        ("[[step]]\nwait_s = 1\nkappa_dot = 0.1\n", 3, "does not belong"),
        ("[[step]]\nwait_s = 1\ngrippers = 'close_all'\n", 3, "exactly one action"),
        ("[[step]]\nlabel = 'x'\n", 1, "exactly one action"),
        ("[[step]]\ngrippers = 'open_sesame'\n", 2, "grippers = 'open_sesame'"),
        ("[[step]]\ncompensation = 'yes'\n", 2, "expected true or false"),
        ("[[step]]\nwait_s = true\n", 2, "expected a number"),
        ("[[step]]\nwait_s = 1\n[[step]\n", 3, "not valid TOML"),
        ("speed = 3\n[[step]]\nwait_s = 1\n", 1, "unknown top-level key"),
        ("[[step]]\ncompensation = true\ncompensation_mode = 'fuzzy'\n", 3, "fuzzy"),
        ('[[step]]\nsection = "distal"\nuntil_s_mm = 100\nduration_s = 5\n', 3, "non-zero s_dot"),
    ],
)
def test_bad_script_names_line_and_reason(text, line, reason):
    with pytest.raises(ScriptError) as err:
        parse_script(text, "moves.toml")
    assert err.value.line == line, str(err.value)
    assert reason in str(err.value)
    assert str(err.value).startswith(f"moves.toml:{line}")


def test_empty_script_is_refused():
    with pytest.raises(ScriptError, match="nothing to run"):
        parse_script("# nothing\n")


def test_missing_file_is_refused(tmp_path):
    with pytest.raises(ScriptError, match="cannot be read"):
        load_script(tmp_path / "nope.toml")


def _drive(runner: ScriptRunner, until: float, dt: float = 0.01) -> list[tuple[float, object]]:
    out = []
    t = 0.0
    while t <= until and not runner.done:
        out += [(t, c) for c in runner.update(t, None)]
        t = round(t + dt, 10)
    return out


def test_runner_times_steps_and_refreshes_velocity():
    steps = parse_script(
        '[[step]]\nsection = "distal"\nkappa_dot = 0.003\nduration_s = 1\n'
        "[[step]]\nwait_s = 0.5\n[[step]]\ncompensation = false\n"
    )
    runner = ScriptRunner(steps)
    sent = _drive(runner, 3.0)
    vel = [t for t, c in sent if isinstance(c, cmd.SetSectionVelocity)]
    assert vel[0] == 0.0 and all(c.section == 2 for _, c in sent[:1])
    gaps = np.diff(vel)
    assert gaps.max() <= RESEND_S + 0.011 < cmd.VELOCITY_TIMEOUT_S
    stop = [t for t, c in sent if isinstance(c, cmd.StopMotion)]
    assert stop == [pytest.approx(1.0)]
    comp = [t for t, c in sent if isinstance(c, cmd.SetCompensation)]
    assert comp == [pytest.approx(1.5)] and runner.done


def test_runner_times_out_a_straighten_that_never_finishes():
    runner = ScriptRunner(parse_script("[[step]]\nstraighten = true\ntimeout_s = 0.3\n"))
    _drive(runner, 1.0)
    assert runner.done and "timed out" in runner.failure


def test_telemetry_recorder_writes_every_tick(tmp_path):
    from ppcm_gui.control.telemetry import TelemetryRecorder, columns, read_telemetry
    from ppcm_gui.control.worker import TickRecord
    from ppcm_gui.core.station import GripperState

    truth = np.arange(9.0).reshape(3, 3)
    rec = TelemetryRecorder(tmp_path / "t.csv", truth=lambda: truth)
    for i in range(1000):
        rec.phase = "a" if i < 500 else "b"
        rec.put(
            TickRecord(
                t=i * 0.002,
                commanded=np.full((3, 3), 0.5),
                measured=np.full((3, 3), 0.25),
                tension_n=np.full(9, 5.0),
                position_mm=np.arange(9.0),
                velocity_mm_s=np.zeros(9),
                grippers=(GripperState.CLOSED,) * 4,
                ballscrew_mm=12.5,
                station_faults=0,
                safe_stop="",
                period_s=0.002,
                compute_s=1e-4,
                compensation=True,
            )
        )
    rec.close()
    data = read_telemetry(tmp_path / "t.csv")
    assert set(columns()) == set(data)
    assert len(data["t_s"]) == 1000 and rec.dropped == 0
    assert data["middle_phi_true"][0] == 4.0 and data["position_9_mm"][3] == 8.0
    assert list(data["phase"][[0, 999]]) == ["a", "b"]
    assert data["gripper_d"][0] == "CLOSED"


def _tick(i: int):
    from ppcm_gui.control.worker import TickRecord
    from ppcm_gui.core.station import GripperState

    return TickRecord(
        t=i * 0.002,
        commanded=np.full((3, 3), 0.5),
        measured=np.full((3, 3), 0.25),
        tension_n=np.full(9, 5.0),
        position_mm=np.arange(9.0),
        velocity_mm_s=np.zeros(9),
        grippers=(GripperState.CLOSED,) * 4,
        ballscrew_mm=12.5,
        station_faults=0,
        safe_stop="",
        period_s=0.002,
        compute_s=1e-4,
        compensation=True,
    )


def test_telemetry_recorder_on_a_full_disk_keeps_every_complete_row(tmp_path):
    import errno
    import os

    from ppcm_gui.control.telemetry import TelemetryRecorder, read_telemetry

    used = [0]

    def disk(fd, data):  # 60 kB left, then ENOSPC after a short write
        room = 60_000 - used[0]
        if room <= 0:
            raise OSError(errno.ENOSPC, "No space left on device")
        n = os.write(fd, bytes(data[:room]))
        used[0] += n
        return n

    rec = TelemetryRecorder(tmp_path / "t.csv", write=disk)
    for i in range(2000):
        rec.put(_tick(i))
    rec.close()  # does not raise
    assert "No space left on device" in rec.failure and "complete rows kept" in rec.failure
    assert 0 < rec.written < 2000 and rec.written + rec.dropped == 2000
    raw = (tmp_path / "t.csv").read_bytes()
    assert raw.endswith(b"\r\n") and len(raw) <= 60_000
    data = read_telemetry(tmp_path / "t.csv")
    assert len(data["t_s"]) == rec.written
    np.testing.assert_allclose(data["t_s"], np.arange(rec.written) * 0.002)


def test_headless_refuses_a_bad_script_before_opening_anything(tmp_path, capsys):
    from ppcm_gui.headless import main

    bad = tmp_path / "bad.toml"
    bad.write_text("[[step]]\nwait_s = 1\n[[step]]\nsection = 'tip'\nduration_s = 1\n")
    assert main(["--headless", "--script", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "bad.toml:4" in err and "section = 'tip'" in err


# ----------------------------------------------------------------- numbers at parse time (issue 13)


@pytest.mark.parametrize(
    ("body", "reason"),
    [
        ("calibrate = true\nsection_lengths_mm = [nan, 50, 80]", r"\[0\] \(proximal\) = nan"),
        ("calibrate = true\nsection_lengths_mm = [40, inf, 80]", r"\[1\] \(middle\) = inf"),
        ("calibrate = true\nsection_lengths_mm = [40, 50, 1e308]", r"\[2\] \(distal\) = 1e\+308"),
        ("calibrate = true\nsection_lengths_mm = [40, 50, true]", "expected a number"),
        ("params = { kp_mm_s_per_n = nan }", r"kp_mm_s_per_n = nan: out of range"),
        ("params = { kp_mm_s_per_n = inf }", r"kp_mm_s_per_n = inf: out of range"),
        ("params = { tension_ceiling_n = 1e308 }", r"tension_ceiling_n = 1e\+308: out of range"),
        ("params = { rate_hz = 'fast' }", r"rate_hz = 'fast': expected a number"),
        ("params = { elbow_gain = 1 }", "control.elbow_gain: unknown key"),
        ("params = { compensation_mode = 'fuzzy' }", "compensation_mode = 'fuzzy'"),
    ],
)
def test_non_finite_and_out_of_range_numbers_are_refused_at_parse_time(body, reason):
    with pytest.raises(ScriptError, match=reason) as err:
        parse_script(f"[[step]]\nwait_s = 1\n[[step]]\n{body}\n", "s.toml")
    assert err.value.line is not None and err.value.line >= 3


def test_with_a_config_lengths_and_params_are_checked_against_it():
    from ppcm_gui.core.config import load_config

    config = load_config(use_user_file=False)
    ok = "[[step]]\ncalibrate = true\nsection_lengths_mm = [38, 50, 80]\n"
    assert parse_script(ok, "s.toml", config)[0].section_lengths_mm == (38.0, 50.0, 80.0)
    with pytest.raises(ScriptError, match=r"\[0\] \(proximal\) = 30: out of range, allowed \[38"):
        parse_script(ok.replace("38", "30"), "s.toml", config)
    with pytest.raises(ScriptError, match=r"tension_ref_n = 70\.0: must be below tension_ceiling"):
        parse_script("[[step]]\nparams = { tension_ref_n = 70 }\n", "s.toml", config)


def test_a_step_the_worker_refuses_fails_the_run():
    from dataclasses import replace

    from test_inspection import make_snapshot

    runner = ScriptRunner(
        parse_script("[[step]]\nparams = { kp_mm_s_per_n = 0.8 }\n[[step]]\nwait_s = 1\n")
    )
    snap = make_snapshot()
    assert isinstance(runner.update(0.0, snap)[0], cmd.UpdateControlParams)
    runner.update(0.01, replace(snap, seq=2, messages=("SetGrippers refused: not ours",)))
    assert runner.failure is None  # a command this script never sent
    refused = replace(snap, seq=3, messages=("UpdateControlParams refused: rule X",))
    assert runner.update(0.02, refused) == []
    assert runner.done and runner.failure == (
        "step 1 (params): UpdateControlParams refused: rule X"
    )


def test_headless_run_with_a_refused_step_exits_non_zero(tmp_path, capsys):
    """Motion on an uncalibrated robot is refused by the worker: the run fails (exit 1)."""
    from ppcm_gui.headless import main

    script = tmp_path / "s.toml"
    script.write_text('[[step]]\nsection = "distal"\nkappa_dot = 0.002\nduration_s = 0.5\n')
    user = tmp_path / "user.toml"
    user.write_text("[control]\nlink_timeout_s = 0.5\n")
    argv = ["--headless", "--script", str(script), "--config", str(user), "--uncalibrated"]
    assert main([*argv, "--quiet"]) == 1
    assert "SetSectionVelocity refused: not calibrated" in capsys.readouterr().err
