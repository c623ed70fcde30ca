"""The paper's decoupling validation (Sec. IV-A) on the simulator, with ground truth.

The worker and the simulator's plant run in lock-step (no threads, simulated time), so the whole
experiment runs faster than real time and deterministically; one short run goes through the
real-time headless path (threads, CAN, recorder). ``python tests/test_validation.py`` prints
the table of docs/validation.md and writes the curvature plots.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from fakes import PlantStation

from ppcm_gui.console.script import Step, load_script, parse_script, run_lockstep
from ppcm_gui.control.worker import ControlWorker
from ppcm_gui.core.config import Config, load_config
from ppcm_gui.core.resources import resource_path

# A faster ballscrew only shortens the gripper-d repositioning between areas (pure waiting);
# the tendon, curvature and push-pull rates of the experiment are unchanged.
FAST_D = {"drive": {"ballscrew_speed_max_mm_s": 100.0, "ballscrew_accel_max_mm_s2": 1000.0}}
PHASES = ("extend", "a", "b", "c", "home")


@dataclass
class Run:
    t: np.ndarray
    phase: np.ndarray  # str per tick
    cmd: np.ndarray  # (n, 3, 3)
    meas: np.ndarray
    true: np.ndarray
    tension: np.ndarray  # (n, 9) true tensions
    tip_z: np.ndarray  # (n, 3) true tip tangent (z axis of the tip frame)
    failure: str | None


def config(compensation_mode: str = "group", **control) -> Config:
    over = {"control": {"compensation_mode": compensation_mode, **control}, **FAST_D}
    return load_config(use_user_file=False, overrides=over)


def run(cfg: Config, steps: list[Step], *, compensation: bool = True, seed: int = 0) -> Run:
    from ppcm_gui.core.commands import SetCompensation
    from ppcm_gui.devices.sim.plant import Plant

    plant = Plant(cfg, seed=seed)
    clock = [0.0]
    station = PlantStation(plant, lambda: clock[0])
    worker = ControlWorker(cfg, station, backend="lock-step plant")
    model = worker.model
    worker.send(SetCompensation(compensation))
    rows: dict[str, list] = {k: [] for k in ("t", "phase", "cmd", "meas", "true", "ten", "tip")}

    tip = np.array([0.0, 0.0, 1.0])

    def sample(now: float, runner) -> None:
        nonlocal tip
        clock[0] = now
        true = plant.sim_configuration()
        rows["t"].append(now)
        rows["phase"].append(runner.label)
        rows["cmd"].append(worker.controller.commanded)
        rows["meas"].append(worker.controller.measured)
        rows["true"].append(true)
        rows["ten"].append(plant.sim_tensions())
        if len(rows["t"]) % 10 == 1 or not rows["tip"]:  # the tip pose is the costly part
            tip = model.tip_pose(true)[:3, 2]
        rows["tip"].append(tip)

    runner = run_lockstep(worker, steps, station.advance, on_step=sample)
    return Run(
        np.array(rows["t"]),
        np.array(rows["phase"]),
        np.array(rows["cmd"]),
        np.array(rows["meas"]),
        np.array(rows["true"]),
        np.array(rows["ten"]),
        np.array(rows["tip"]),
        runner.failure,
    )


def angle_between(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(float(np.clip(np.dot(a, b), -1.0, 1.0))))


def tip_rotation_deg(r: Run) -> float:
    """Largest tip-tangent angle from the port axis reached (geometric, from ground truth)."""
    z0 = np.array([0.0, 0.0, 1.0])
    return max(angle_between(z0, z) for z in r.tip_z)


def planar_tip_turn_deg(r: Run) -> float:
    """Total turn of the tip in the bending plane: sum of true bend angles at the end of (b)."""
    idx = np.flatnonzero(r.phase == "b")[-1]
    c = r.true[idx]
    nh = np.array([8, 8, 12]) * 3.0
    return float(np.degrees(np.sum(c[:, 0] * (c[:, 2] - nh))))


def metrics(r: Run, slack_n: float = 0.5) -> dict[str, float]:
    """The numbers of docs/validation.md (curvatures in 1/mm, angles in deg)."""
    out: dict[str, float] = {}
    a = r.phase == "a"
    b = r.phase == "b"
    a0, b0 = np.flatnonzero(a)[0], np.flatnonzero(b)[0]
    # (a): middle and distal stay straight while the proximal bends
    out["a_max_dkappa_mid_dist"] = float(np.max(np.abs(r.true[a][:, 1:, 0] - r.true[a0, 1:, 0])))
    # (b): the proximal curvature does not change while middle and distal bend
    out["b_max_dkappa_prox"] = float(np.max(np.abs(r.true[b][:, 0, 0] - r.true[b0, 0, 0])))
    out["kappa_prox_end_a"] = float(r.true[b0, 0, 0])
    out["tip_turn_deg"] = planar_tip_turn_deg(r)
    out["tip_angle_from_axis_deg"] = tip_rotation_deg(r)
    moving = (r.phase == "a") | (r.phase == "b") | (r.phase == "c")
    err = np.abs(r.cmd[moving][:, :, 0] - r.true[moving][:, :, 0])
    out["rms_kappa_error"] = float(np.sqrt(np.mean(err**2)))
    out["max_kappa_error"] = float(np.max(err))
    dt = float(np.median(np.diff(r.t)))
    slack = r.tension[moving] < slack_n
    out["slack_tendon_s"] = float(slack.sum() * dt)  # tendon-seconds below the slack threshold
    out["min_tension_n"] = float(r.tension[moving].min())
    return out


# ------------------------------------------------------------------------------------ tests

SHORT = """
[[step]]
label = "a"
section = "proximal"
kappa_dot = 0.01
duration_s = 1.0
[[step]]
label = "a"
wait_s = 0.2
[[step]]
label = "b"
section = "middle"
kappa_dot = 0.01
duration_s = 1.0
[[step]]
label = "b"
wait_s = 0.2
"""


@pytest.fixture(scope="module")
def short_off() -> dict[str, float]:
    return metrics(run(config(), parse_script(SHORT), compensation=False))


def compress(steps: list[Step], cfg: Config, factor: float) -> list[Step]:
    """The same experiment ``factor`` times faster where the rate limits allow it.

    Every motion keeps its travel (rate x duration); rates are capped at the configured
    limits; waits shrink. Only used so the unit test stays fast; docs/validation.md reports the
    script at its own speed.
    """
    from dataclasses import replace

    c = cfg.control
    out = []
    for st in steps:
        if st.kind == "section" and st.until_s_mm is None:
            k = factor
            if st.kappa_dot:
                k = min(k, c.kappa_rate_max_per_mm_s / abs(st.kappa_dot))
            if st.phi_dot:
                k = min(k, math.radians(c.phi_rate_max_deg_s) / abs(st.phi_dot))
            st = replace(
                st, kappa_dot=st.kappa_dot * k, phi_dot=st.phi_dot * k, duration_s=st.duration_s / k
            )
        elif st.kind == "section":
            st = replace(st, s_dot=math.copysign(c.s_rate_max_mm_s, st.s_dot))
        elif st.kind == "wait_s":
            st = replace(st, duration_s=min(st.duration_s, 0.5))
        out.append(st)
    return out


@pytest.fixture(scope="module")
def paper_run() -> Run:
    # quasi-static plant: a faster push-pull (25 mm/s, tendons up to 40 mm/s) only saves time
    cfg = load_config(
        use_user_file=False,
        overrides={
            "control": {"s_rate_max_mm_s": 25.0},
            "drive": {**FAST_D["drive"], "tendon_speed_max_mm_s": 40.0},
        },
    )
    steps = load_script(resource_path("scripts", "validation.toml"))
    return run(cfg, compress(steps, cfg, 4.0))


def test_validation_script_runs_to_the_end(paper_run):
    assert paper_run.failure is None
    assert set(PHASES) <= set(paper_run.phase)
    assert np.all(np.isfinite(paper_run.true))


def test_a_proximal_bend_leaves_middle_and_distal_straight(paper_run):
    m = metrics(paper_run)
    assert m["kappa_prox_end_a"] > 0.02  # a real bend: > 60 deg at s = 76 mm
    assert m["a_max_dkappa_mid_dist"] < 0.1 * m["kappa_prox_end_a"]


def test_b_proximal_curvature_holds_and_the_tip_turns_past_180_deg(paper_run):
    m = metrics(paper_run)
    assert m["b_max_dkappa_prox"] < 0.1 * m["kappa_prox_end_a"]
    assert m["tip_turn_deg"] > 180.0
    assert m["tip_angle_from_axis_deg"] > 150.0  # past perpendicular, curling back


def test_c_rotating_planes_makes_a_spatial_curve(paper_run):
    """After (b) the backbone is planar; after (c) it leaves every plane (3-D geometry)."""
    from ppcm_gui.control.kinematics import ManipulatorModel

    model = ManipulatorModel(config())

    def out_of_plane_mm(c: np.ndarray) -> float:
        pts = model.backbone_points(c).reshape(-1, 3)
        return float(np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)[2])

    end_b = paper_run.true[np.flatnonzero(paper_run.phase == "b")[-1]]
    end_c = paper_run.true[np.flatnonzero(paper_run.phase == "c")[-1]]
    assert out_of_plane_mm(end_b) < 1.0
    assert out_of_plane_mm(end_c) > 10.0
    phis = end_c[:, 1]
    assert abs(math.remainder(phis[1] - phis[0], 2 * math.pi)) > math.radians(45)


def test_home_returns_straight(paper_run):
    end = paper_run.true[-1]
    assert np.all(end[:, 0] < 0.002)


def test_d_curvature_plot(paper_run, tmp_path):
    import cv2

    from ppcm_gui.control.telemetry import curvature_plot

    img = curvature_plot(paper_run.t, paper_run.true[:, :, 0], paper_run.cmd[:, :, 0])
    path = tmp_path / "curvature.png"
    assert cv2.imwrite(str(path), img)
    back = cv2.imread(str(path))
    assert back.shape == img.shape
    # each section's colour is drawn
    for bgr in ((40, 40, 220), (60, 170, 60), (220, 120, 40)):
        assert np.any(np.all(np.abs(back.astype(int) - bgr) < 30, axis=2))


@pytest.mark.parametrize("mode", ["group", "per_tendon"])
def test_compensation_modes_against_no_compensation(mode, short_off):
    """Group mode keeps the bend and the tendons taut; the paper's per-tendon PID fights it."""
    on = metrics(run(config(mode), parse_script(SHORT)))
    off = short_off
    if mode == "group":
        assert on["rms_kappa_error"] <= off["rms_kappa_error"] * 1.5
        assert on["min_tension_n"] > 2.0
    else:
        assert on["rms_kappa_error"] > 1.5 * off["rms_kappa_error"]


def test_short_real_time_headless_run(tmp_path):
    """The real path: threads, CAN to the embedded simulator, CSV recorder, plot."""
    from ppcm_gui.control.telemetry import read_telemetry
    from ppcm_gui.headless import main

    script = tmp_path / "short.toml"
    script.write_text(
        '[[step]]\nlabel = "bend"\nsection = "distal"\nkappa_dot = 0.006\nduration_s = 1.0\n'
        "[[step]]\nwait_s = 0.3\n"
    )
    csv_path, png = tmp_path / "run.csv", tmp_path / "k.png"
    user = tmp_path / "user.toml"  # a loaded CI box can miss a 0.1 s heartbeat: not under test
    user.write_text("[control]\nlink_timeout_s = 0.5\n")
    status = main(
        [
            "--headless",
            "--script",
            str(script),
            "--record",
            str(csv_path),
            "--plot",
            str(png),
            "--config",
            str(user),
            "--quiet",
        ]
    )
    assert status == 0
    data = read_telemetry(csv_path)
    t = data["t_s"]
    assert len(t) > 100 and t[-1] - t[0] > 1.2
    # every tick is recorded: the recorded periods add up to the recorded time span
    assert np.sum(data["period_ms"][1:]) / 1e3 == pytest.approx(t[-1] - t[0], rel=1e-3)
    # how far it bends in 1 s of wall time depends on the host (ride-through pauses on a busy
    # one); that the robot does what was commanded does not
    k_cmd, k_true = data["distal_kappa_cmd"], data["distal_kappa_true"]
    assert k_cmd[-1] > 0.0003  # it bent (0.00095 /mm of the nominal 0.006 with two hogs)
    # ... and the plant is where the command says, within 15 % (0.5e-3 /mm at most)
    assert abs(k_true[-1] - k_cmd[-1]) <= min(0.0005, 0.15 * k_cmd[-1] + 2e-4)
    assert np.nanmax(np.abs(data["distal_kappa_meas"] - data["distal_kappa_true"])) < 0.002
    assert png.exists() and png.stat().st_size > 1000


if __name__ == "__main__":  # the docs/validation.md table and figures
    import cv2

    from ppcm_gui.control.telemetry import curvature_plot

    steps = load_script(resource_path("scripts", "validation.toml"))
    out_dir = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("/tmp")
    for name, cfg, comp in (
        ("group", config("group"), True),
        ("per_tendon", config("per_tendon"), True),
        ("off", config(), False),
    ):
        r = run(cfg, steps, compensation=comp)
        m = metrics(r)
        print(name, r.failure, {k: round(v, 5) for k, v in m.items()})
        img = curvature_plot(r.t, r.true[:, :, 0], r.cmd[:, :, 0], title=f"compensation {name}")
        cv2.imwrite(str(out_dir / f"validation_{name}.png"), img)
