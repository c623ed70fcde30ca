"""Fault campaign rows "contact during each motion mode" (``faults/contact_rows.py``): guarded,
the robot stops before the metal; overridden, the plant resolves the contact, the tube is
stopped rather than driven through, the mode's limit trips and the robot holds.

CI runs one mode of each kind (a bend and a push) both ways; ``PPCM_FULL_CAMPAIGN=1`` runs
every mode (``benchmarks/fault_campaign.py --contact`` prints the table)."""

from __future__ import annotations

import os

import pytest

from faults.contact_rows import CONTACT_MODES, run_contact_case

FULL = os.environ.get("PPCM_FULL_CAMPAIGN") == "1"
CI_ROWS = [("bending", True), ("bending", False), ("push_pull_1", True), ("push_pull_1", False)]
FULL_ROWS = [(m, g) for m in CONTACT_MODES for g in (True, False) if (m, g) not in CI_ROWS]


def _ids(rows):
    return [f"{m}-{'guard' if g else 'override'}" for m, g in rows]


@pytest.mark.parametrize(("mode", "guarded"), CI_ROWS, ids=_ids(CI_ROWS))
def test_contact_row(mode, guarded):
    out = run_contact_case(mode, guarded=guarded)
    assert out.ok, out.row()


@pytest.mark.skipif(not FULL, reason="every mode: set PPCM_FULL_CAMPAIGN=1")
@pytest.mark.parametrize(("mode", "guarded"), FULL_ROWS, ids=_ids(FULL_ROWS))
def test_contact_row_full(mode, guarded):
    out = run_contact_case(mode, guarded=guarded)
    assert out.ok, out.row()
