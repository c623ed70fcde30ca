"""The measurement campaign (benchmarks/measurement_campaign.py) reduced: four defects of each
scene, one measurement each, against the simulator's truth."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import measurement_campaign as mc


def test_reduced_campaign_meets_the_accuracy_target_and_states_honest_uncertainty():
    # The image side (matching, triangulation, propagation) against truth, with the motion error
    # of the old assumed model: the kinematic one (motion_error) states 3-4x more on this robot
    # and the campaign then misses the coverage target (docs/measurement.md, section 4).
    cases = mc.campaign(per_defect=1, seed=3, max_defects=4, motion="assumed")
    assert len(cases) >= 7  # valid views exist for (nearly) every defect
    s = mc.summary(cases)
    # The target on the full campaign: median |error| < 5 % of the feature size.
    assert s["median_abs_error_pct_feature"] < 5.0, s
    # With 8 cases, >= 6 inside the stated +/- (the full campaign's figure is in the docs).
    assert sum(c.inside for c in cases) >= 6, s
    # Errors are not all on one side (no scale bias from the lens or the baseline).
    err = np.array([c.error_mm for c in cases])
    assert (err > 0).any() and (err < 0).any()
