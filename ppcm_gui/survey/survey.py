"""The automatic survey: one capture per blade at the same phase of its passage (no Qt).

:class:`BladeSurvey` is fed the counted frames while the spool turns. While a blade is within
``phase_window`` of the target phase (0 = framed like the zero blade was when it was marked) it
keeps that blade's sharpest frame (variance of the Laplacian, normalised by brightness); when
the blade leaves the window the kept frame is written with the blade's number (ESN, module,
stage, blade, location from the session and the plan). Blades already in the session at this
stage and location are skipped, so a survey started again after an interruption only takes
the blades still missing. It is done when every blade is captured, or after one revolution
past the lock (then the missing ones are listed for re-shooting by indexing to them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from ppcm_gui.inspection import LOCATIONS, CaptureRecord, InspectionError, Session
from ppcm_gui.survey.capture import survey_capture
from ppcm_gui.survey.counter import CountState

if TYPE_CHECKING:
    from ppcm_gui.core.snapshot import Snapshot


def sharpness(image: np.ndarray, fraction: float = 0.4) -> float:
    """Focus measure of the image centre: Laplacian variance over the squared mean brightness
    (so a brighter frame does not win by exposure alone)."""
    h, w = image.shape[:2]
    dh, dw = int(h * fraction / 2), int(w * fraction / 2)
    c = image[h // 2 - dh : h // 2 + dh, w // 2 - dw : w // 2 + dw]
    if c.ndim == 3:
        c = cv2.cvtColor(c, cv2.COLOR_RGB2GRAY)
    c = cv2.pyrDown(c)  # the sensor noise is finer than any blade detail
    _, sd = cv2.meanStdDev(cv2.Laplacian(c, cv2.CV_32F))
    mean = float(c.mean())
    return float(sd[0, 0]) ** 2 / max(mean, 1.0) ** 2


@dataclass(frozen=True, slots=True)
class SurveyPlan:
    """What to survey: a stage's blades at one location (LE, TE, PS, SS, tip, platform)."""

    stage: str
    blade_count: int
    location: str = "LE"
    target_phase: float = 0.0  # where in its passage a blade is captured, [-0.5, 0.5)
    phase_window: float = 0.12  # +- blades around the target phase the best frame is taken in

    def __post_init__(self) -> None:
        if not isinstance(self.stage, str) or not self.stage.strip():
            raise InspectionError(f"survey stage = {self.stage!r}: must not be empty")
        if not (isinstance(self.blade_count, int) and 1 <= self.blade_count <= 500):
            raise InspectionError(f"survey blade_count = {self.blade_count!r}: allowed [1, 500]")
        if self.location not in LOCATIONS:
            raise InspectionError(f"survey location = {self.location!r}: allowed {LOCATIONS}")
        if not -0.5 <= self.target_phase < 0.5:
            raise InspectionError(f"target_phase = {self.target_phase}: allowed [-0.5, 0.5)")
        if not 0.01 <= self.phase_window <= 0.45:
            raise InspectionError(f"phase_window = {self.phase_window}: allowed [0.01, 0.45]")


def surveyed(session: Session, stage: str, location: str) -> dict[int, CaptureRecord]:
    """Blade number -> first capture of that blade at this stage and location in the session."""
    out: dict[int, CaptureRecord] = {}
    for rec in session.captures:
        if rec.stage == stage and rec.location == location and rec.blade is not None:
            out.setdefault(rec.blade, rec)
    return out


@dataclass
class _Candidate:
    blade: int
    score: float
    image: np.ndarray
    state: CountState
    snapshot: Snapshot | None


@dataclass
class SurveyEvent:
    kind: str  # "captured", "done"
    blade: int | None = None
    record_frame: int | None = None  # frame index the capture was taken from
    record: CaptureRecord | None = None
    missing: tuple[int, ...] = ()


@dataclass
class BladeSurvey:
    """State machine of one survey of one stage and location (feed it counted frames)."""

    session: Session
    plan: SurveyPlan
    camera: dict[str, Any] = field(default_factory=dict)
    captured: dict[int, CaptureRecord] = field(init=False)
    done: bool = field(init=False, default=False)
    _best: _Candidate | None = field(init=False, default=None)
    _start_passes: int | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        self.captured = surveyed(self.session, self.plan.stage, self.plan.location)
        self.done = self.complete

    @property
    def complete(self) -> bool:
        return all(b in self.captured for b in range(self.plan.blade_count))

    def missing(self) -> tuple[int, ...]:
        return tuple(b for b in range(self.plan.blade_count) if b not in self.captured)

    def feed(
        self, image: np.ndarray, state: CountState, snapshot: Snapshot | None = None
    ) -> list[SurveyEvent]:
        """One counted frame; returns what happened (captures, done)."""
        if self.done:
            return []
        events: list[SurveyEvent] = []
        if not state.locked or state.fault:
            return self._flush(events) if state.fault == "probe moving" else events
        if self._start_passes is None:
            self._start_passes = state.passes
        blade = state.passes % self.plan.blade_count
        d = (state.phase - self.plan.target_phase + 0.5) % 1.0 - 0.5
        inside = abs(d) <= self.plan.phase_window
        if self._best is not None and (not inside or self._best.blade != blade):
            self._flush(events)
        if inside and blade not in self.captured:
            score = sharpness(image)
            if self._best is None or score > self._best.score:
                self._best = _Candidate(blade, score, np.array(image, copy=True), state, snapshot)
        if self.complete or state.passes - self._start_passes > self.plan.blade_count + 1:
            self._flush(events)
            self.done = True
            events.append(SurveyEvent("done", missing=self.missing()))
        return events

    def _flush(self, events: list[SurveyEvent]) -> list[SurveyEvent]:
        best, self._best = self._best, None
        if best is None or best.blade in self.captured:
            return events
        rec = survey_capture(
            self.session,
            best.image,
            best.snapshot,
            stage=self.plan.stage,
            blade=best.blade,
            location=self.plan.location,
            camera=self.camera,
            survey={
                "blade_count": self.plan.blade_count,
                "turns": best.state.turns,
                "phase": best.state.phase,
                "target_phase": self.plan.target_phase,
                "frame": best.state.frame,
                "sharpness": best.score,
                "contrast": best.state.contrast,
            },
        )
        self.captured[best.blade] = rec
        events.append(SurveyEvent("captured", best.blade, best.state.frame, rec))
        return events


def survey_duration_s(blade_count: int, rpm: float, learn_blades: float = 1.6) -> float:
    """Expected survey time: one revolution plus the blades the counter needs to lock."""
    return (1.0 + learn_blades / blade_count) * 60.0 / rpm if rpm > 0 else math.inf


LEAD_IN_BLADES = 2  # the counter locks after ~1.3-1.6 blades of motion


def resume_start(
    position_deg: float, zero_position_deg: float, blade_count: int, missing: tuple[int, ...]
) -> tuple[int, float]:
    """Where a survey resumes with a tool that reports its position.

    Returns ``(k, turn_deg)``: turn the spool by ``turn_deg`` (may be negative) to where blade
    ``k`` is framed exactly as the zero blade was, then set the count's reference there as
    blade ``k``. ``k`` is ``LEAD_IN_BLADES`` before the next missing blade at or after the
    current position, so the counter has locked again when that blade arrives.
    """
    if not missing:
        raise InspectionError("resume: no blade is missing, the survey is complete")
    pitch = 360.0 / blade_count
    q = (position_deg - zero_position_deg) / pitch  # blade coordinate now
    base = math.ceil(q - 1e-9)
    gaps = [(m - base) % blade_count for m in missing]
    target = base + min(gaps)  # next missing blade, as an absolute coordinate
    k = target - LEAD_IN_BLADES
    return k, zero_position_deg + k * pitch - position_deg
