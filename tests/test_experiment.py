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
    assert summary["world"] == summary["guard"] == "compressor"  # as in the console's world
    for v in (r1, s1):
        assert v["planned"] and v["reached"], v
        assert v["contact_samples"] == 0 and v["plant_contact_samples"] == 0
        assert v["min_clearance_mm"] >= summary["margin_mm"] - 0.05  # plant ground truth
        assert {"R1", "S1"} <= set(v["stages_seen"])  # blades of both stages in the lens
        assert (tmp_path / v["image"]).stat().st_size > 10_000
    assert 0 in r1["stages_seen"]["R1"] and 0 in s1["stages_seen"]["S1"]
    assert not s0["planned"] and "S0: too tight" in s0["reason"]
    assert json.loads((tmp_path / "results.json").read_text())["views"][2]["reason"] == s0["reason"]


def test_turbine_experiment_crosses_r2_into_the_next_stage_and_refuses_the_tight_row(tmp_path):
    summary = run(resource_path("scripts", "experiment_turbine.toml"), tmp_path, reduced=True)
    through, tight = summary["views"]
    assert through["planned"] and through["reached"], through
    assert through["crossings"] == ["R2"]
    assert through["phases"] == [
        "feed proximal", "bend middle", "extend middle", "bend distal", "extend distal"
    ]  # fmt: skip
    # as in the console's world: the plant touches the scene and sags, the guard is on
    assert summary["world"] == summary["guard"] == "turbine"
    assert through["contact_samples"] == 0 and through["plant_contact_samples"] == 0
    assert through["min_clearance_mm"] >= summary["margin_mm"]  # plant ground truth
    assert 26 in through["stages_seen"].get("NGV2", [])  # the next stage's blade in the lens
    assert (tmp_path / through["image"]).stat().st_size > 10_000
    assert not tight["planned"]
    assert "row NGV2 must be crossed but is impassable: NGV2: too tight" in tight["reason"]


def test_a_bad_script_names_the_key(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('[experiment]\nengine = "turbine"\nspeed = 3\n[[view]]\nstage = 0\n')
    with pytest.raises(ValueError, match=r"experiment\.speed: unknown key"):
        load_experiment(p)
    p.write_text('[experiment]\nengine = "turbine"\n')
    with pytest.raises(ValueError, match=r"at least one \[\[view\]\]"):
        load_experiment(p)
