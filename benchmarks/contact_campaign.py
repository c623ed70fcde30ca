"""Stop-before-contact campaign: randomized approaches toward blades at the highest
commandable speed, the real control worker (with its clearance guard) in lock-step with the
simulator's plant over the CAN codec (``LockstepSimulator``); the plant's ground truth decides.

Scene: a wide radial port (the robot's whole length inside the engine) with a staggered blade
row in front of it along the engine axis, so every section can bend into the row. Every
approach runs on a fresh simulator and worker (next seed; a latched safe stop is counted by
cause, and one stuck state cannot swallow the rest of the run, as it did when approaches
chained from the last one's pose) and a row drawn anew (position, stagger, rotor or stator,
clocking): a random section bends toward it at the maximum curvature rate
(``control.kappa_rate_max_per_mm_s``), another at a random fraction of it, until the guard has
stopped them (or the section's curvature limit). Reported: penetrations (target 0), the
closest true gap, the true gap at which the guard stopped each approach, how many approaches
reached the guard's margin, the shape-estimation error of the console inside the margin
(estimated minus true clearance: what the stop gap has to cover) and the cost.

    .venv/bin/python benchmarks/contact_campaign.py [approaches] [seed] [stop_gap_mm] [out.json]

(``out.json``: the raw per-approach figures, so runs in parallel processes can be pooled with
``benchmarks/contact_campaign.py --pool a.json b.json ...``.)
"""

from __future__ import annotations

import json
import math
import os
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ppcm_gui.control.clearance_guard import ClearanceGuard
from ppcm_gui.control.worker import ControlWorker
from ppcm_gui.core.commands import SetConfigurationVelocity, StopMotion
from ppcm_gui.core.config import load_config
from ppcm_gui.devices.sim.lockstep import LockstepSimulator
from ppcm_gui.engine.clearance import clearance

SCENE_TOML = """
name = "campaign-row"
description = "wide radial port, one staggered blade row 17 mm in front of the straight robot"
[engine]
casing_radius_mm = 220.0
hub_radius_mm = 0.0
hub_start_mm = 0.0
hub_end_mm = 0.0
[port]
axial_mm = 0.0
angle_deg = 0.0
tilt_deg = 0.0
diameter_mm = 60.0
[sim]
gravity_m_s2 = 9.81
[[stage]]
name = "ROW"
kind = "rotor"
axial_mm = 25.0
blade_count = 120
hub_radius_mm = 20.0
tip_radius_mm = 205.0
chord_mm = 20.0
stagger_deg = 40.0
thickness_mm = 1.0
"""

PERIOD_S = 0.002
POLL_TICKS = 5  # the operator's command is refreshed every 10 ms (the input poller)
SETTLE_S = 0.1  # after start-up: link up and nominal calibration


@dataclass
class CampaignResult:
    approaches: int = 0
    reached_margin: int = 0  # approaches that came within the guard's margin
    penetrations: int = 0  # ticks with a true contact (target 0)
    closest_gap_mm: float = math.inf  # smallest true gap (plant ground truth) over the run
    gaps: list[float] = field(default_factory=list)  # closest true gap per approach
    stop_gaps: list[float] = field(default_factory=list)  # true gap when the guard stopped
    est_errors: list[float] = field(default_factory=list)  # estimated - true gap near metal
    safe_stops: dict[str, int] = field(default_factory=dict)  # latched causes (restarted)
    restarts: int = 0
    sim_seconds: float = 0.0
    wall_seconds: float = 0.0
    ticks: int = 0


class Campaign:
    """The worker, its guard and the plant on one virtual clock."""

    def __init__(
        self, seed: int = 0, stop_gap_mm: float | None = None, *, fixed_row: bool = False
    ) -> None:
        fd, path = tempfile.mkstemp(suffix=".toml", prefix="ppcm-campaign-")
        with os.fdopen(fd, "w") as f:
            f.write(SCENE_TOML)
        self._path = path
        guard: dict[str, object] = {"engine_model": path}
        if stop_gap_mm is not None:
            guard["stop_gap_mm"] = stop_gap_mm
        self.config = load_config(
            use_user_file=False, overrides={"sim": {"scene": path}, "guard": guard}
        )
        self.seed = seed
        self._fixed_row = fixed_row  # keep SCENE_TOML as it is (the reduced test's row)
        self.rng = np.random.default_rng(seed)
        self.result = CampaignResult()
        self.kappa_rate = self.config.control.kappa_rate_max_per_mm_s
        self.margin = self.config.guard.margin_mm
        self.progress = False
        self._start(seed)

    def _row(self) -> None:
        """Draw the row anew (written to the scene file both the plant and the guard load):
        axial position (straight robot 4.8-6.3 mm clear), stagger 25-50 deg, rotor or stator,
        clocking within one pitch."""
        if self._fixed_row:
            return
        text = (
            SCENE_TOML.replace("axial_mm = 25.0", f"axial_mm = {self.rng.uniform(17.0, 18.5):.3f}")
            .replace("stagger_deg = 40.0", f"stagger_deg = {self.rng.uniform(25.0, 50.0):.2f}")
            .replace('kind = "rotor"', f'kind = "{self.rng.choice(["rotor", "stator"])}"')
        )
        text += f"clocking_deg = {self.rng.uniform(0.0, 3.0):.3f}\n"
        tmp = Path(self._path + ".tmp")
        tmp.write_text(text)
        tmp.replace(self._path)

    def _start(self, seed: int) -> None:
        """A fresh simulator and worker on a new virtual clock, linked up and calibrated."""
        self._row()
        self.sim = LockstepSimulator(self.config, seed=seed)
        self.worker = ControlWorker(
            self.config, self.sim.station, backend="lock-step campaign", clock=self.sim.clock
        )
        assert isinstance(self.worker.guard, ClearanceGuard) and self.worker.guard.active
        self.settle(SETTLE_S)  # link up, nominal calibration

    def save(self, out: str) -> None:
        data = {**asdict(self.result), "margin": self.margin}
        data["stop_gap"] = self.config.guard.stop_gap_mm
        tmp = Path(out + ".tmp")
        tmp.write_text(json.dumps(data))
        tmp.replace(out)

    def restart(self) -> None:
        self.sim.close()
        self.result.restarts += 1
        self._start(self.seed + 1000 * self.result.restarts)

    def close(self) -> None:
        self.sim.close()
        Path(self._path).unlink(missing_ok=True)

    def tick(self) -> float:
        """One control period; returns the plant's true clearance after it."""
        self.sim.receive()
        self.worker.tick(self.sim.now)
        self.sim.respond()
        self.sim.clock.advance(PERIOD_S)
        self.result.ticks += 1
        plant = self.sim.plant
        # exact ground truth wherever it can matter: the broad phase's lower bound of the true
        # gap (never above it) rules out the rest of the ticks
        gap = plant.sim_clearance_bound()
        if gap < self.margin + 1.0:
            near = plant.sim_clearance()
            gap = near.gap_mm if near is not None else math.inf
        if gap < 0.0:
            self.result.penetrations += 1
        self.result.closest_gap_mm = min(self.result.closest_gap_mm, gap)
        guard = self.worker.guard
        if gap < self.margin and self.result.ticks % POLL_TICKS == 0:
            # the guard's view: the console's estimated (measured) shape against the model
            shape = guard.points(self.worker.controller.measured)
            est = clearance(guard.engine, shape, guard.radius)
            self.result.est_errors.append(est - gap)
        return gap

    def settle(self, seconds: float) -> None:
        for _ in range(round(seconds / PERIOD_S)):
            self.tick()

    def approach(self) -> float:
        """One randomized approach toward the row from a fresh, straight robot (the row itself
        drawn anew: see ``_row``); its closest true gap. A random section bends toward the row
        at the maximum curvature rate while another bends the same way at a random fraction of
        it, until the guard has held the motion for 50 ms (or the section's curvature limit)."""
        self._restart_if_stopped()
        section = int(self.rng.choice([0, 1, 2], p=[0.3, 0.3, 0.4]))
        other = int(self.rng.choice([k for k in range(3) if k != section]))
        cdot = np.zeros((3, 3))
        cdot[section, 0] = self.kappa_rate
        cdot[other, 0] = float(self.rng.uniform(0.0, 0.5)) * self.kappa_rate
        command = SetConfigurationVelocity(tuple(tuple(float(x) for x in row) for row in cdot))
        guard = self.worker.guard
        stopped = 0
        kappa_max = self.config.sections[section].kappa_max_per_mm
        stop_gap = math.nan
        lowest = math.inf
        for _ in range(250):  # at most 2.5 s
            self.worker.send(command)
            for _ in range(POLL_TICKS):
                lowest = min(lowest, self.tick())
            stopped = stopped + 1 if guard.scale < 0.05 else 0
            if stopped == 1 and math.isnan(stop_gap):
                near = self.sim.plant.sim_clearance()
                stop_gap = near.gap_mm if near is not None else math.inf
            if stopped >= 5 or self.worker.controller.commanded[section, 0] >= 0.97 * kappa_max:
                break
        self.worker.send(StopMotion())
        self.settle(0.05)
        if not math.isnan(stop_gap):
            self.result.stop_gaps.append(stop_gap)
        return min(lowest, self.result.closest_gap_mm)

    def _restart_if_stopped(self) -> None:
        """A latched safe stop refuses motion: count its cause, start afresh."""
        stop = self.worker.safe_stop
        if stop is None:
            return
        key = f"{stop.cause.value}: {stop.detail}"
        self.result.safe_stops[key] = self.result.safe_stops.get(key, 0) + 1
        if self.progress:
            print(f"safe stop latched ({key}); restarting the simulator", flush=True)
        self.restart()

    def run(self, approaches: int, out: str | None = None) -> CampaignResult:
        """``out``: the raw figures are written there (temp file + rename) after every
        approach, so a run cut short still leaves its data."""
        t0 = time.perf_counter()
        for i in range(approaches):
            if i:
                self.restart()  # every approach on a fresh simulator and worker
            before = self.result.closest_gap_mm
            self.result.closest_gap_mm = math.inf
            gap = self.approach()
            if self.worker.safe_stop is not None:  # latched during it: not a valid approach
                self.result.closest_gap_mm = min(before, self.result.closest_gap_mm)
                self._restart_if_stopped()
                continue
            self.result.gaps.append(self.result.closest_gap_mm)
            self.result.closest_gap_mm = min(before, self.result.closest_gap_mm)
            self.result.approaches += 1
            if gap < self.margin:
                self.result.reached_margin += 1
            if out is not None:
                self.result.wall_seconds = time.perf_counter() - t0
                self.result.sim_seconds = self.result.ticks * PERIOD_S
                self.save(out)
            if self.progress:
                print(
                    f"approach {i + 1}: closest true gap {self.result.gaps[-1]:.3f} mm, "
                    f"penetrating ticks so far {self.result.penetrations}, "
                    f"{time.perf_counter() - t0:.0f} s wall",
                    flush=True,
                )
        self.result.wall_seconds = time.perf_counter() - t0
        self.result.sim_seconds = self.result.ticks * PERIOD_S
        return self.result


def _pool(paths: list[str]) -> None:
    rows = [json.loads(Path(p).read_text()) for p in paths]
    r = CampaignResult()
    for d in rows:
        for key in ("approaches", "reached_margin", "penetrations", "restarts", "ticks"):
            setattr(r, key, getattr(r, key) + d[key])
        for key in ("gaps", "stop_gaps", "est_errors"):
            getattr(r, key).extend(d[key])
        for cause, count in d["safe_stops"].items():
            r.safe_stops[cause] = r.safe_stops.get(cause, 0) + count
        r.wall_seconds = max(r.wall_seconds, d["wall_seconds"])
    r.closest_gap_mm = min(d["closest_gap_mm"] for d in rows)
    r.sim_seconds = r.ticks * PERIOD_S
    print(f"pooled {len(rows)} runs: {', '.join(paths)}")
    _report(r, rows[0]["margin"], rows[0]["stop_gap"])


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--pool":
        _pool(sys.argv[2:])
        return
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 200
    seed = int(sys.argv[2]) if len(sys.argv) > 2 else 0
    stop_gap = float(sys.argv[3]) if len(sys.argv) > 3 else None
    out = sys.argv[4] if len(sys.argv) > 4 else None
    print(f"load average at the start: {os.getloadavg()}")
    camp = Campaign(seed, stop_gap)
    camp.progress = True
    try:
        r = camp.run(n, out)
    finally:
        camp.close()
    print(f"load average at the end: {os.getloadavg()}")
    _report(r, camp.margin, camp.config.guard.stop_gap_mm)


def _report(r: CampaignResult, margin: float, stop_gap_mm: float) -> None:
    gaps = np.array(r.gaps)
    stops = np.array(r.stop_gaps)
    err = np.array(r.est_errors)
    print(
        f"guard: margin {margin} mm, stop gap {stop_gap_mm} mm; "
        f"restarts {r.restarts}; latched safe stops {r.safe_stops or 'none'}"
    )
    print(f"approaches {r.approaches}, reached the {margin} mm margin: {r.reached_margin}")
    print(f"penetrating ticks (plant ground truth): {r.penetrations}")
    print(f"closest true gap: {r.closest_gap_mm:.3f} mm")
    print(
        f"per-approach closest gap: min {gaps.min():.3f}, p5 {np.percentile(gaps, 5):.3f}, "
        f"median {np.median(gaps):.3f}, max {gaps.max():.3f} mm"
    )
    if stops.size:
        print(
            f"true gap when the guard stopped ({stops.size} approaches): min {stops.min():.3f}, "
            f"p5 {np.percentile(stops, 5):.3f}, median {np.median(stops):.3f}, "
            f"max {stops.max():.3f} mm"
        )
    if err.size:
        print(
            f"estimated - true clearance inside the margin ({err.size} "
            f"samples): max {err.max():.3f}, p99 {np.percentile(err, 99):.3f}, median "
            f"{np.median(err):.3f}, min {err.min():.3f} mm"
        )
    print(
        f"{r.ticks} ticks = {r.sim_seconds:.1f} s simulated in {r.wall_seconds:.1f} s wall "
        f"({1e3 * r.wall_seconds / max(r.ticks, 1):.2f} ms per tick, worker + plant + truth)"
    )


if __name__ == "__main__":
    main()
