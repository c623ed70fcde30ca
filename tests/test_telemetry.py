"""The one telemetry format: the control loop's recorder and the console's snapshot recorder
write the same columns, the same way, and read back through the one reader."""

from __future__ import annotations

import csv
import io

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from ppcm_gui.control.publisher import TickRecord
from ppcm_gui.control.telemetry import _csv, _row, columns, samples_rows
from ppcm_gui.core.config import SECTION_NAMES
from ppcm_gui.core.snapshot import Samples
from ppcm_gui.core.station import GripperState

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


def _parse(data: bytes) -> list[list[str]]:
    return list(csv.reader(io.StringIO(data.decode("utf-8"))))


def _record(t: float, tension: np.ndarray, kappa: np.ndarray, kappa_cmd: np.ndarray):
    measured = np.zeros((3, 3))
    measured[:, 0] = kappa
    commanded = np.zeros((3, 3))
    commanded[:, 0] = kappa_cmd
    return TickRecord(
        t=t,
        commanded=commanded,
        measured=measured,
        tension_n=tension,
        position_mm=np.zeros(9),
        velocity_mm_s=np.zeros(9),
        grippers=(GripperState.CLOSED,) * 4,
        ballscrew_mm=0.0,
        station_faults=0,
        safe_stop="",
        period_s=0.002,
        compute_s=1e-4,
        compensation=True,
    )


SHARED = (
    ["t_s"]
    + [f"tension_{i}_n" for i in range(1, 10)]
    + [f"{n}_kappa_{k}" for n in SECTION_NAMES for k in ("meas", "cmd")]
)


@settings(max_examples=60, deadline=None)
@given(
    k=st.integers(1, 12),
    t0=st.floats(0, 1e6, allow_nan=False),
    tension=arrays(float, (12, 9), elements=finite),
    kappa=arrays(float, (12, 3), elements=st.floats(-0.05, 0.05, allow_nan=False)),
    kappa_cmd=arrays(float, (12, 3), elements=st.floats(-0.05, 0.05, allow_nan=False)),
)
def test_both_producers_write_the_same_cells_for_the_same_tick(k, t0, tension, kappa, kappa_cmd):
    t = t0 + np.arange(k) * 0.002
    samples = Samples(t, tension[:k], kappa[:k], kappa_cmd[:k])
    console = _parse(samples_rows(samples))
    loop = _parse(
        _csv(_row(_record(t[i], tension[i], kappa[i], kappa_cmd[i]), None, "") for i in range(k))
    )
    cols = columns()
    assert all(len(r) == len(cols) for r in console + loop)
    for name in SHARED:
        j = cols.index(name)
        assert [r[j] for r in console] == [r[j] for r in loop], name
    for name in set(cols) - set(SHARED) - {"phase", "safe_stop"}:  # unknown to a snapshot
        j = cols.index(name)
        assert all(r[j] in ("nan", "") for r in console), name


def test_an_empty_batch_writes_nothing():
    empty = Samples(np.zeros(0), np.zeros((0, 9)), np.zeros((0, 3)), np.zeros((0, 3)))
    assert samples_rows(empty) == b""
