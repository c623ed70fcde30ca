"""Blade counting: the phase counter against an independent formulation (a pattern moved by a
known amount) and, reduced in length, the simulator campaign against the scene's ground truth."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.survey.counter import BladeCounter, CounterError, TrackingRegion, profile
from ppcm_gui.survey.simulated import VIEWS, SimulatedSurveyRig, count_run

W, H = 320, 180
_X = np.arange(W, dtype=np.float64)
_Y = np.arange(H, dtype=np.float64)[:, None]
_NOISE = np.random.default_rng(7).normal(0.0, 3.0, (16, H, W))  # sensor noise, 16 frames


def blades(shift_px: float, pitch_px: float, *, seed: int = 0, frame: int = 0, gain=1.0):
    """Overlapping blades as a sawtooth moving right by ``shift_px``, under a static LED
    highlight and vignetting (what does not turn with the rotor), plus sensor noise."""
    saw = ((_X - shift_px) / pitch_px) % 1.0
    row = 50.0 + 110.0 * saw**1.5
    vignette = 1.0 - 0.5 * ((_X - W / 2) / W) ** 2 - 0.4 * ((_Y - H / 2) / H) ** 2
    highlight = 70.0 * np.exp(-(((_X - 0.4 * W) / 25.0) ** 2) - ((_Y - H / 2) / 30.0) ** 2)
    img = gain * (row[None, :] * vignette + highlight)
    img += _NOISE[(seed + frame) % len(_NOISE)]
    grey = np.clip(img, 0, 255).astype(np.uint8)
    return np.repeat(grey[:, :, None], 3, axis=2)


@settings(max_examples=12, deadline=None)
@given(
    pitch=st.floats(60.0, 150.0),
    # pitches per frame: 0.1 is 3 blades/s at 30 frames/s, 3 x a 60-blade stage at 1 rpm.
    # Above it the counter is outside its stated range: whole-blade misses were found at 0.297
    # pitches/frame (126 px pitch), 0.1875 (143 px) and 0.125 (105 px); a sweep of pitches
    # 60-150 px in 2.5 px steps at 0.05, 0.075 and 0.1 found none (docs/survey.md, limits).
    speed=st.floats(0.002, 0.1),
    back=st.booleans(),
    seed=st.integers(0, 1000),
)
def test_count_equals_the_known_motion_of_the_pattern(pitch, speed, back, seed):
    """Independent formulation: the pattern moved by s px, so s / pitch blades passed."""
    bc = BladeCounter(TrackingRegion(0.5, 0.5, 0.85, 0.2), blade_count=30)
    bc.set_zero(blades(0.0, pitch, seed=seed), 0)
    n = int(np.ceil(2.7 / speed)) if speed > 0.05 else 150
    shift = np.cumsum(np.full(n, speed * pitch))
    if speed <= 0.05:  # slow: first get past the learning stretch quickly, then crawl
        shift = np.concatenate([np.linspace(0, 1.8 * pitch, 40), 1.8 * pitch + shift])
    if back:  # and turn back for a while
        shift = np.concatenate(
            [shift, shift[-1] - np.cumsum(np.full(len(shift) // 2, 0.1 * pitch))]
        )
    worst = 0.0
    for k, s in enumerate(shift, start=1):
        gain = 1.0 + 0.2 * np.sin(k / 7.0)  # auto-gain breathing
        state = bc.update(blades(s, pitch, seed=seed, frame=k, gain=gain), k)
        if state.locked:
            worst = max(worst, abs(state.turns - s / pitch))
    assert state.locked
    assert worst < 0.5, worst  # never a whole blade off
    assert abs(state.passes - shift[-1] / pitch) <= 0.5 + worst
    assert state.blade == state.passes % 30


def test_rotated_region_counts_a_rotated_pattern():
    pitch = 90.0
    import cv2

    def rotated(s, k):
        img = blades(s, pitch, frame=k)
        m = cv2.getRotationMatrix2D((W / 2, H / 2), -20.0, 1.0)
        return cv2.warpAffine(img, m, (W, H), borderMode=cv2.BORDER_REFLECT)

    bc = BladeCounter(TrackingRegion(0.5, 0.5, 0.6, 0.1, angle_deg=20.0))
    bc.set_zero(rotated(0.0, 0), 0)
    for k in range(1, 121):
        state = bc.update(rotated(k * 0.05 * pitch, k), k)
    assert state.locked and state.passes == 6 and abs(state.turns - 6.0) < 0.4


def test_faults_no_zero_low_contrast_probe_moving_too_fast():
    bc = BladeCounter(TrackingRegion(), sensitivity=0.5)
    assert bc.update(blades(0, 80), 0).fault == "no zero blade"
    bc.set_zero(blades(0, 80), 0)
    flat = np.full((H, W, 3), 90, np.uint8)
    assert bc.update(flat, 1).fault == "low contrast"
    assert bc.update(blades(5, 80), 2, still=False).fault == "probe moving"
    for k in range(3, 60):
        state = bc.update(blades(4 * k, 80), k)
    assert state.locked and not state.fault and state.direction == 1
    state = bc.update(blades(4 * 59 + 35, 80), 60)  # 0.44 of a pitch in one frame
    assert state.fault == "too fast"
    with pytest.raises(CounterError, match="sensitivity"):
        bc.sensitivity = 1.5
    with pytest.raises(CounterError, match="length"):
        TrackingRegion(length=0.0)
    assert TrackingRegion(0.95, 0.5).moved(0.2, -0.1).cx == 1.0


def test_higher_sensitivity_accepts_fainter_patterns():
    faint = (blades(0, 80).astype(np.float32) * 0.04 + 100).astype(np.uint8)
    lo, hi = BladeCounter(sensitivity=0.0), BladeCounter(sensitivity=1.0)
    for bc in (lo, hi):
        bc.set_zero(faint, 0)
    assert lo.update(faint, 1).fault == "low contrast"
    assert hi.update(faint, 1).fault == "learning"
    assert profile(faint, TrackingRegion()).shape == (64,)


@pytest.mark.parametrize("view", list(VIEWS))
def test_reduced_campaign_on_the_simulator(view):
    """The campaign (benchmarks/survey_campaign.py) shortened: 2 rpm, 0.15 revolution and
    back, noise on, against the tool's exact position."""
    rig = SimulatedSurveyRig(VIEWS[view], width=320, noise_sigma=3.0)
    r = count_run(rig, 2.0, 0.15, reverse_after=0.1)
    assert r.miscounts == 0, r
    assert r.max_error < 0.45 and abs(r.final_error) < 0.45
    assert r.locked_after < 2.0


def test_orient_makes_the_tools_direction_forward():
    bc = BladeCounter(TrackingRegion(0.5, 0.5, 0.85, 0.2), blade_count=30)
    bc.set_zero(blades(0.0, 90.0), 0)
    for k in range(1, 40):
        state = bc.update(blades(-0.08 * 90.0 * k, 90.0, frame=k), k)  # pattern moves left
    assert state.locked and state.turns > 2.5  # the first motion counts as forward
    bc.orient(-1)  # ... but the tool was turning in reverse
    assert bc.state.turns < -2.5 and bc.state.direction == -1
    assert bc.state.blade == bc.state.passes % 30
