"""Stop-before-contact campaign: randomized approaches toward blades at the highest
commandable speed, the real control worker (with its clearance guard) in lock-step with the
simulator's plant over the CAN codec (``LockstepSimulator``); the plant's ground truth decides.

Scene: a wide radial port (the robot's whole length inside the engine) with a staggered blade
row in front of it along the engine axis, so every section can bend into the row. Each approach
starts from where the previous one left the robot, bends a random section at the maximum
curvature rate (``control.kappa_rate_max_per_mm_s``) in a random plane facing the row until the
guard has stopped it (or a time-out), then retreats at the same speed (moving away is always
allowed) to a random gap 1-6 mm beyond the margin (or a straight section). Reported:
penetrations (target 0), the closest true gap, how many approaches reached the guard's margin,
and the cost.

    .venv/bin/python benchmarks/contact_campaign.py [approaches] [seed]
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ppcm_gui.control.clearance_guard import ClearanceGuard
from ppcm_gui.control.worker import ControlWorker
from ppcm_gui.core.commands import SetSectionVelocity, StopMotion
from ppcm_gui.core.config import load_config
from ppcm_gui.devices.sim.lockstep import LockstepSimulator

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


@dataclass
class CampaignResult:
    approaches: int = 0
    reached_margin: int = 0  # approaches that came within the guard's margin
    penetrations: int = 0  # ticks with a true contact (target 0)
    closest_gap_mm: float = math.inf  # smallest true gap (plant ground truth) over the run
    gaps: list[float] = field(default_factory=list)  # closest true gap per approach
    sim_seconds: float = 0.0
    wall_seconds: float = 0.0
    ticks: int = 0


class Campaign:
    """The worker, its guard and the plant on one virtual clock."""

    def __init__(self, seed: int = 0) -> None:
        fd, path = tempfile.mkstemp(suffix=".toml", prefix="ppcm-campaign-")
        with os.fdopen(fd, "w") as f:
            f.write(SCENE_TOML)
        self._path = path
        self.config = load_config(
            use_user_file=False,
            overrides={"sim": {"scene": path}, "guard": {"engine_model": path}},
        )
        self.sim = LockstepSimulator(self.config, seed=seed)
        self.worker = ControlWorker(
            self.config, self.sim.station, backend="lock-step campaign", clock=self.sim.clock
        )
        assert isinstance(self.worker.guard, ClearanceGuard) and self.worker.guard.active
        self.rng = np.random.default_rng(seed)
        self.result = CampaignResult()
        self.kappa_rate = self.config.control.kappa_rate_max_per_mm_s
        self.margin = self.config.guard.margin_mm
        self.progress = False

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
        near = self.sim.plant.sim_clearance()
        gap = near.gap_mm if near is not None else math.inf
        if gap < 0.0:
            self.result.penetrations += 1
        self.result.closest_gap_mm = min(self.result.closest_gap_mm, gap)
        return gap

    def settle(self, seconds: float) -> None:
        for _ in range(round(seconds / PERIOD_S)):
            self.tick()

    def drive(self, section: int, kappa_dot: float, phi_dot: float, until) -> float:
        """Hold a section velocity (refreshed at 100 Hz) until ``until(gap)``; min gap seen."""
        lowest = math.inf
        for _ in range(250):  # at most 2.5 s
            self.worker.send(SetSectionVelocity(section, kappa_dot=kappa_dot, phi_dot=phi_dot))
            for _ in range(POLL_TICKS):
                lowest = min(lowest, self.tick())
            if until(lowest):
                break
        self.worker.send(StopMotion())
        return lowest

    def approach(self) -> float:
        """One randomized approach toward the row and the retreat; its closest true gap."""
        stop = self.worker.safe_stop
        if stop is not None:  # a latched stop refuses motion: the rest would not be approaches
            raise RuntimeError(f"safe stop latched ({stop.cause.value}: {stop.detail})")
        section = int(self.rng.choice([0, 1, 2], p=[0.3, 0.3, 0.4]))
        # bend plane facing the row (+x of the base frame), +-60 deg
        phi_target = float(self.rng.uniform(-math.pi / 3, math.pi / 3))
        meas = self.worker.controller.measured
        # turn the (nearly straight) section's plane first: free while kappa ~ 0
        dphi = (phi_target - meas[section, 1] + math.pi) % (2 * math.pi) - math.pi
        if meas[section, 0] < 2e-3 and abs(dphi) > 0.05:
            self.drive(section, 0.0, math.copysign(0.7, dphi), lambda g: True)
        guard = self.worker.guard
        stopped = [0]

        kappa_max = self.config.sections[section].kappa_max_per_mm

        def done(gap: float) -> bool:
            # the guard has held (or all but held) motion for 10 polls (100 ms), or the
            # section reached its curvature limit without meeting the row
            stopped[0] = stopped[0] + 1 if guard.scale < 0.05 else 0
            at_limit = self.worker.controller.commanded[section, 0] >= 0.97 * kappa_max
            return stopped[0] >= 10 or at_limit

        gap = self.drive(section, self.kappa_rate, 0.0, done)
        self.settle(0.05)
        gap = min(gap, self.result.closest_gap_mm)
        # back off to a random gap beyond the margin (the next approach starts from there)
        clear_to = self.margin + float(self.rng.uniform(1.0, 6.0))

        def backed_off(_gap: float) -> bool:
            view = guard.view()
            kappa = self.worker.controller.measured[section, 0]
            return kappa < 2e-3 or (view is not None and view.gap_mm > clear_to)

        self.drive(section, -self.kappa_rate, 0.0, backed_off)
        self.settle(0.05)
        return gap

    def run(self, approaches: int) -> CampaignResult:
        t0 = time.perf_counter()
        self.settle(0.2)  # link up, nominal calibration
        for i in range(approaches):
            before = self.result.closest_gap_mm
            self.result.closest_gap_mm = math.inf
            gap = self.approach()
            self.result.gaps.append(self.result.closest_gap_mm)
            self.result.closest_gap_mm = min(before, self.result.closest_gap_mm)
            self.result.approaches += 1
            if gap < self.margin:
                self.result.reached_margin += 1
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


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 200
    seed = int(sys.argv[2]) if len(sys.argv) > 2 else 0
    camp = Campaign(seed)
    camp.progress = True
    try:
        r = camp.run(n)
    finally:
        camp.close()
    gaps = np.array(r.gaps)
    print(f"load average at the end: {os.getloadavg()}")
    print(f"approaches {r.approaches}, reached the {camp.margin} mm margin: {r.reached_margin}")
    print(f"penetrating ticks (plant ground truth): {r.penetrations}")
    print(f"closest true gap: {r.closest_gap_mm:.3f} mm")
    print(
        f"per-approach closest gap: median {np.median(gaps):.3f} mm, "
        f"p5 {np.percentile(gaps, 5):.3f} mm, max {gaps.max():.3f} mm"
    )
    print(
        f"{r.ticks} ticks = {r.sim_seconds:.1f} s simulated in {r.wall_seconds:.1f} s wall "
        f"({1e3 * r.wall_seconds / max(r.ticks, 1):.2f} ms per tick, worker + plant + truth)"
    )


if __name__ == "__main__":
    main()
