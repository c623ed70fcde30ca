"""Run a plan on the simulator in lock-step: the real worker, the CAN station, the plant.

For tests, the experiment scripts and the benchmarks: no thread and no wall clock, one control
period per step, so a run is deterministic and as fast as the machine allows. The executor sees
the worker's snapshots at the snapshot rate, as the console does; the figures come from the
plant's ground truth (``sim_configuration``), never from what the controller believes:
clearance of the true shape against the engine model along the run, contact samples (gap < 0),
time to reach the view.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ppcm_gui.planning.executor import PlanExecutor, State

if TYPE_CHECKING:
    from ppcm_gui.control.kinematics import ManipulatorModel
    from ppcm_gui.core.config import Config
    from ppcm_gui.core.snapshot import Snapshot
    from ppcm_gui.planning.engine_model import ConsoleEngine


@dataclass
class RunResult:
    state: State
    failure: str
    t_s: float  # simulated time from start to the end state
    min_clearance_mm: float  # true shape, whole run
    contact_samples: int  # control periods with a true gap < 0
    final_configuration: np.ndarray  # plant ground truth
    clearance_trace: list[tuple[float, float]] = field(default_factory=list)  # (t, gap)
    log: list[str] = field(default_factory=list)
    plant_contact_samples: int = 0  # trace samples where the plant itself touched its scene


class LockstepRig:
    """Worker + lock-step simulator; ``step()`` is one control period."""

    def __init__(self, config: Config, seed: int = 0) -> None:
        from ppcm_gui.control.worker import ControlWorker
        from ppcm_gui.devices.sim.lockstep import LockstepSimulator

        self.config = config
        self.sim = LockstepSimulator(config, seed=seed)
        self.worker = ControlWorker(
            config, self.sim.station, backend=self.sim.description, clock=self.sim.clock
        )
        self.period = 1.0 / config.control.rate_hz

    @property
    def now(self) -> float:
        return self.sim.now

    def step(self) -> None:
        self.sim.receive()
        self.worker.tick(self.sim.now)
        self.sim.respond()
        self.sim.clock.advance(self.period)

    def true_configuration(self) -> np.ndarray:
        return np.array(self.sim.plant.sim_configuration())

    def close(self) -> None:
        self.sim.close()

    def __enter__(self) -> LockstepRig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def run_executor(
    rig: LockstepRig,
    executor: PlanExecutor,
    engine: ConsoleEngine,
    model: ManipulatorModel,
    *,
    radius_mm: float,
    max_s: float = 300.0,
    settle_s: float = 0.5,
    trace_every_s: float = 0.1,
    on_snapshot: Callable[[float, Snapshot], None] | None = None,
) -> RunResult:
    """Step until the executor finishes (done / retracted / failed) or ``max_s`` passes."""
    t0 = rig.now
    snap_every = max(1, round(rig.config.control.rate_hz / rig.config.control.snapshot_rate_hz))
    trace_every = max(1, round(trace_every_s / rig.period))
    gaps: list[tuple[float, float]] = []
    contacts = 0
    touching = 0
    n = 0
    tail = None
    end_state = executor.state
    while rig.now - t0 < max_s:
        rig.step()
        n += 1
        if n % snap_every == 0:
            snap = rig.worker.latest_snapshot()
            for c in executor.update(snap):
                rig.worker.send(c)
            if on_snapshot is not None and snap is not None:
                on_snapshot(rig.now - t0, snap)
        if n % trace_every == 0:
            pts = np.asarray(model.backbone_points(rig.true_configuration(), 48)).reshape(-1, 3)
            g = float(engine.point_clearance(pts, radius_mm, radius_mm + 10.0).min())
            gaps.append((rig.now - t0, g))
            contacts += g < 0.0
            if rig.sim.plant.scene is not None:  # the plant in its world: its own contacts
                touching += bool(rig.sim.plant.sim_contacts())
        if executor.state in (State.DONE, State.RETRACTED, State.FAILED, State.MANUAL):
            if tail is None:
                tail = rig.now
                end_state = executor.state
                t_end = rig.now - t0
            elif rig.now - tail >= settle_s:
                break
    else:
        return RunResult(
            executor.state,
            f"not finished within {max_s:g} s (at waypoint {executor.index})",
            rig.now - t0,
            min(g for _, g in gaps) if gaps else float("nan"),
            contacts,
            rig.true_configuration(),
            gaps,
            executor.log,
            touching,
        )
    return RunResult(
        end_state,
        executor.failure,
        t_end,
        min(g for _, g in gaps) if gaps else float("nan"),
        contacts,
        rig.true_configuration(),
        gaps,
        executor.log,
        touching,
    )
