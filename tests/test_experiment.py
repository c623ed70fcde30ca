"""The paper's inspection experiment scripts, headless and reduced (lock-step simulator)."""

from __future__ import annotations

import json

import pytest

from ppcm_gui.core.resources import resource_path
from ppcm_gui.planning.experiment import load_experiment, run


def test_compressor_experiment_images_blades_of_both_rows_without_contact(tmp_path):
    summary = run(resource_path("scripts", "experiment_compressor.toml"), tmp_path, reduced=True)
    views = summary["views"]
    r1, s1, s0 = views
    for v in (r1, s1):
        assert v["planned"] and v["reached"], v
        assert v["contact_samples"] == 0
        assert v["min_clearance_mm"] >= summary["margin_mm"] - 0.05  # plant ground truth
        assert {"R1", "S1"} <= set(v["stages_seen"])  # blades of both stages in the lens
        assert (tmp_path / v["image"]).stat().st_size > 10_000
    assert 0 in r1["stages_seen"]["R1"] and 0 in s1["stages_seen"]["S1"]
    assert not s0["planned"] and "S0: too tight" in s0["reason"]
    assert json.loads((tmp_path / "results.json").read_text())["views"][2]["reason"] == s0["reason"]


def test_turbine_experiment_sees_r2_and_says_why_it_cannot_cross(tmp_path):
    summary = run(resource_path("scripts", "experiment_turbine.toml"), tmp_path, reduced=True)
    platform, through = summary["views"]
    assert platform["planned"] and platform["reached"] and platform["contact_samples"] == 0
    assert platform["stages_seen"].get("R2")  # the last rotor is in the lens
    assert not through["planned"]
    assert "passes the R2 gap along its channel" in through["reason"]


def test_a_bad_script_names_the_key(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('[experiment]\nengine = "turbine"\nspeed = 3\n[[view]]\nstage = 0\n')
    with pytest.raises(ValueError, match=r"experiment\.speed: unknown key"):
        load_experiment(p)
    p.write_text('[experiment]\nengine = "turbine"\n')
    with pytest.raises(ValueError, match=r"at least one \[\[view\]\]"):
        load_experiment(p)
