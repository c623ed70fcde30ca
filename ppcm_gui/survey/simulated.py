"""Survey views of the simulated engines and the counting check against ground truth (no Qt).

The campaign (``benchmarks/survey_campaign.py``), the survey benchmark and the tests use the
same views: a still probe looking at a rotor row, a tracking region across it, the simulated
turning tool running at a constant speed. Ground truth is the tool's exact position: the
blade coordinate ``position / pitch`` (``SimulatedTurningTool`` turns so that blade numbers
pass in increasing order), so the check needs nothing from the image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import cv2
import numpy as np

from ppcm_gui.devices.sim.endoscope import EndoscopeRenderer, look_at
from ppcm_gui.devices.sim.scene import Scene
from ppcm_gui.devices.sim.turning import SimulatedTurningTool, SpoolRotation
from ppcm_gui.devices.turning_tool import Direction
from ppcm_gui.survey.counter import BladeCounter, CountState, TrackingRegion
from ppcm_gui.survey.survey import resume_start

FPS = 30.0


def _engine(x: float, r: float, ang_deg: float) -> np.ndarray:
    a = math.radians(ang_deg)
    return np.array([x, r * math.cos(a), r * math.sin(a)])


@dataclass(frozen=True, slots=True)
class SurveyView:
    """A still probe pose on a rotor row and the tracking region an inspector would place."""

    name: str
    scene: str
    stage: int
    eye_e: tuple[float, float, float]  # engine frame, mm
    target_e: tuple[float, float, float]
    region: TrackingRegion
    blade_count: int | None = None  # override the scene's (a stage of a real engine's count)

    def load_scene(self) -> Scene:
        s = Scene.load(self.scene)
        if self.blade_count is None:
            return s
        stages = list(s.stages)
        stages[self.stage] = replace(stages[self.stage], blade_count=self.blade_count)
        return Scene(
            name=s.name,
            description=s.description,
            casing_radius_mm=s.casing_radius_mm,
            hub_radius_mm=s.hub_radius_mm,
            hub_extent_mm=s.hub_extent_mm,
            port=s.port,
            stages=stages,
            seed=s.seed,
            finish=s.finish,
            defect_count=0,
        )

    def pose(self, scene: Scene) -> np.ndarray:
        up = scene.to_base(_engine(0, 1e3, 0)) - scene.to_base(np.zeros(3))
        eye = scene.to_base(np.asarray(self.eye_e))
        return look_at(eye, scene.to_base(np.asarray(self.target_e)), up=up)


_REGION = TrackingRegion(0.5, 0.5, 0.8, 0.1)
VIEWS = {
    # From the port gap, 11 mm aft of R1, looking forward at its trailing-edge side.
    "compressor R1": SurveyView(
        "compressor R1", "compressor", 1, (0.0, 45.0, 0.0), (-11.0, 45.0, 0.0), _REGION
    ),
    # From the exhaust side, 20 mm aft of R2, looking forward at it.
    "turbine R2": SurveyView(
        "turbine R2", "turbine", 3, (-35.0, 64.0, 0.0), (-55.0, 64.0, 0.0), _REGION
    ),
    # The compressor's R1 row with 60 blades (a real HPC stage's count, the survey target).
    "compressor R1x60": SurveyView(
        "compressor R1x60",
        "compressor",
        1,
        (0.0, 45.0, 0.0),
        (-11.0, 45.0, 0.0),
        _REGION,
        blade_count=60,
    ),
}


class SimulatedSurveyRig:
    """Scene + spool + tool + renderer at one view, stepped frame by frame on simulated time."""

    def __init__(
        self,
        view: SurveyView,
        *,
        width: int = 1280,
        noise_sigma: float = 2.0,
        seed: int = 0,
        has_encoder: bool = True,
        max_rpm: float = 5.0,
    ) -> None:
        self.view = view
        self.scene = view.load_scene()
        self.stage = self.scene.stages[view.stage]
        self.blade_count = self.stage.blade_count
        self.pitch_deg = 360.0 / self.blade_count
        self.pose = view.pose(self.scene)
        self.renderer = EndoscopeRenderer(
            self.scene,
            width=width,
            height=round(width * 9 / 16),
            seed=seed,
            noise_sigma=noise_sigma,
        )
        self.spool = SpoolRotation(self.scene)
        self.t = 0.0
        self.frame = 0
        self.tool = SimulatedTurningTool(
            self.spool, clock=lambda: self.t, has_encoder=has_encoder, max_rpm=max_rpm
        )
        self.tool.connect()

    def render(self) -> np.ndarray:
        """The current frame as RGB (what ``CameraThread`` hands out)."""
        self.tool.update()
        bgr = self.renderer.render(self.pose, index=self.frame)
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def step(self) -> np.ndarray:
        """Advance one frame period and render."""
        self.frame += 1
        self.t = self.frame / FPS
        return self.render()

    def truth_turns(self, zero_position_deg: float) -> float:
        """Ground-truth blades passed since the zero blade (forward > 0)."""
        return (self.tool.true_position_deg - zero_position_deg) / self.pitch_deg


@dataclass(frozen=True, slots=True)
class CountResult:
    view: str
    rpm: float
    revolutions: float
    frames: int
    miscounts: int  # whole-blade disagreements at the end or anywhere on the way (max |round|)
    max_error: float  # max |counted - true| blade coordinate over locked frames
    final_error: float
    faults: dict[str, int]
    locked_after: float  # blades the pattern moved before the counter locked

    @property
    def ok(self) -> bool:
        return self.miscounts == 0


def count_run(
    rig: SimulatedSurveyRig,
    rpm: float,
    revolutions: float,
    *,
    counter: BladeCounter | None = None,
    reverse_after: float | None = None,
) -> CountResult:
    """Turn at ``rpm`` for ``revolutions`` and compare the count with the truth every frame.

    ``reverse_after`` (revolutions): turn back from there on (tests the direction).
    """
    bc = counter or BladeCounter(rig.view.region, blade_count=rig.blade_count)
    tool = rig.tool
    tool.set_speed(rpm)
    zero = tool.true_position_deg
    bc.set_zero(rig.render(), rig.frame)
    tool.start()
    frames = max(1, round(revolutions * 60.0 / rpm * FPS))
    worst, locked_after = 0.0, math.nan
    faults: dict[str, int] = {}
    st: CountState | None = None
    for k in range(frames):
        if reverse_after is not None and k == round(reverse_after * 60.0 / rpm * FPS):
            tool.set_direction(Direction.REVERSE)
        st = bc.update(rig.step(), rig.frame)
        if st.fault:
            faults[st.fault] = faults.get(st.fault, 0) + 1
        if not st.locked:
            continue
        if math.isnan(locked_after):
            locked_after = rig.truth_turns(zero)
            bc.orient(1)  # the tool turned forward while it learned
            st = bc.state if bc.state is not None else st
        worst = max(worst, abs(st.turns - rig.truth_turns(zero)))
    final = math.nan if st is None or not st.locked else st.turns - rig.truth_turns(zero)
    tool.stop()
    miscounts = round(worst) if math.isfinite(worst) else -1
    if math.isnan(final):
        miscounts = -1  # never locked
    return CountResult(
        rig.view.name, rpm, revolutions, frames, miscounts, worst, final, faults, locked_after
    )


__all__ = [
    "FPS",
    "VIEWS",
    "CountResult",
    "CountState",
    "SimulatedSurveyRig",
    "SurveyView",
    "count_run",
]


@dataclass
class SurveyRun:
    """Outcome of a simulated survey, checked against the tool's exact position."""

    blade_count: int
    rpm: float
    frames: int
    duration_s: float  # simulated time from the start of turning to "done"
    revolution_s: float
    captures: dict[int, int]  # blade number -> how many captures of it this run wrote
    wrong_numbers: list[tuple[int, int]]  # (number written, true number) disagreements
    missing: tuple[int, ...]

    @property
    def time_ratio(self) -> float:
        return self.duration_s / self.revolution_s


def run_survey(
    rig: SimulatedSurveyRig,
    survey: Any,
    rpm: float,
    *,
    stop_after_frames: int | None = None,
    zero_position_deg: float | None = None,
) -> SurveyRun:
    """Run ``survey`` (a :class:`~ppcm_gui.survey.survey.BladeSurvey`) on the rig.

    The blade now in view is the zero blade unless ``zero_position_deg`` (tool position at the
    zero blade) says otherwise (a resumed survey): then the tool first turns to the nearest
    position framed like the zero blade and the count restarts there with that blade's number.
    ``stop_after_frames`` interrupts the run (the crash in the resume test).
    """
    tool, pitch = rig.tool, rig.pitch_deg
    tool.set_speed(rpm)
    bc = BladeCounter(rig.view.region, blade_count=rig.blade_count)
    p0 = tool.true_position_deg if zero_position_deg is None else zero_position_deg
    k, delta = 0, 0.0
    if zero_position_deg is not None:  # turn to where blade k is framed like the zero blade
        k, delta = resume_start(tool.true_position_deg, p0, rig.blade_count, survey.missing())
    if abs(delta) > 1e-9:
        tool.turn_by(delta)
        while tool.state().indexing:
            rig.step()
    bc.set_zero(rig.render(), rig.frame, blade=k)
    t_start = rig.t
    tool.start()
    frames = 0
    wrong: list[tuple[int, int]] = []
    counts: dict[int, int] = {}
    truth_at: dict[int, float] = {}
    while not survey.done:
        if stop_after_frames is not None and frames >= stop_after_frames:
            break
        img = rig.step()
        frames += 1
        truth_at[rig.frame] = (tool.true_position_deg - p0) / pitch
        bc.update(img, rig.frame)
        for ev in survey.feed(img, bc.state):
            if ev.kind != "captured":
                continue
            counts[ev.blade] = counts.get(ev.blade, 0) + 1
            true = round(truth_at[ev.record_frame]) % rig.blade_count
            if true != ev.blade:
                wrong.append((ev.blade, true))
        if frames > 3 * 60.0 / rpm * FPS:  # a survey must never run away
            break
    tool.stop()
    return SurveyRun(
        rig.blade_count,
        rpm,
        frames,
        rig.t - t_start,
        60.0 / rpm,
        counts,
        wrong,
        survey.missing(),
    )
