"""Per-tick cost of the push-pull sequencer and the calibration (both run in the 500 Hz loop).

Prints medians in microseconds and ratios against baselines measured in the same process
(an empty call with the same arguments; one ``np.clip`` of a 9-vector). Budget: < 20 us each.
Run: ``.venv/bin/python benchmarks/bench_actuation.py``
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from ppcm_gui.control.calibration import Calibration
from ppcm_gui.control.grippers import ActuatorState, BackboneActuator
from ppcm_gui.core.config import load_config
from ppcm_gui.core.station import GripperState as G

N = 20000
CFG = load_config(use_user_file=False)
LENGTHS = np.array([80.0, 100.0, 120.0])
CLOSED = (G.CLOSED,) * 4
AREA_I_DRIVE = (G.OPEN, G.OPEN, G.OPEN, G.CLOSED)


def median_us(fn) -> float:
    times = []
    for i in range(N):
        t0 = time.perf_counter()
        fn(i)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e6


def main() -> None:
    def noop(now, grippers, pos, lengths, pressure):
        return None

    base_call = median_us(lambda i: noop(0.0, CLOSED, 50.0, LENGTHS, 0.6))
    vec = np.zeros(9)
    base_clip = median_us(lambda i: np.clip(vec, -1.0, 1.0))

    idle = BackboneActuator(CFG.drive, CFG.sections)
    idle_us = median_us(lambda i: idle.step(i * 0.002, CLOSED, 50.0, LENGTHS, 0.6))

    drive = BackboneActuator(CFG.drive, CFG.sections)
    for i in range(10):  # all closed confirmed, then Table I row 1 confirmed: DRIVING
        drive.request(0, 3.0)
        drive.step(i * 0.002, CLOSED, 30.0, LENGTHS, 0.6)
    drive.step(0.03, AREA_I_DRIVE, 30.0, LENGTHS, 0.6)
    assert drive.state is ActuatorState.DRIVING, drive.state

    def driving(i):
        drive.request(0, 3.0)
        drive.step(0.04 + i * 1e-6, AREA_I_DRIVE, 30.0, LENGTHS, 0.6)

    drive_us = median_us(driving)

    cal = Calibration(CFG.control, CFG.sections, timeout_s=1e9)
    cal.start(0.0)
    tensions, positions = np.full(9, 3.0), np.zeros(9)
    cal.step(0.0, np.zeros(9), positions)  # relaxed: the constant-force phase starts
    cal_us = median_us(lambda i: cal.step(i * 0.002, tensions, positions))

    print(f"baseline empty call          {base_call:7.2f} us")
    print(f"baseline np.clip(9)          {base_clip:7.2f} us")
    print(f"actuator step, idle       {idle_us:7.2f} us  ({idle_us / base_call:5.1f}x empty call)")
    print(
        f"actuator step, driving    {drive_us:7.2f} us  ({drive_us / base_call:5.1f}x empty call)"
    )
    print(f"calibration step, tension    {cal_us:7.2f} us  ({cal_us / base_clip:5.1f}x np.clip)")


if __name__ == "__main__":
    main()
