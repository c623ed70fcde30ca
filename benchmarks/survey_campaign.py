"""Blade-counting accuracy campaign on the simulator against ground truth.

For every survey view (``ppcm_gui/survey/simulated.py``: compressor R1 26 blades, turbine R2 46
blades, compressor R1 with 60 blades) and every speed, the simulated turning tool turns the
spool for ``--revs`` revolutions at 30 frames/s of simulated time while the counter counts from
a zero blade; every locked frame the count is compared with the tool's exact position. A
miscount is a whole-blade disagreement at any frame. Sensor noise (``--noise`` DN) and the
LED's inverse-square falloff are on. Prints one line per run and, per view, the lowest speed
at which counting failed. Cost is the rendering: ``--width 320`` (default) renders 320x180;
the counter works on the normalised region, so the width changes cost, not the method (check
with ``--width 1280``).

    .venv/bin/python benchmarks/survey_campaign.py            # full campaign (about an hour)
    .venv/bin/python benchmarks/survey_campaign.py --speeds 1 --revs 1 --width 1280
"""

from __future__ import annotations

import argparse
import time

import cv2

from ppcm_gui.survey.simulated import VIEWS, SimulatedSurveyRig, count_run

SWEEP = (32.0, 24.0, 16.0, 12.0, 8.0, 4.0, 2.0)  # above the target range: where does it fail?
TARGET = (1.0, 0.5, 0.35, 0.2, 0.1)  # the 0.1-1 rpm


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", nargs="*", default=list(VIEWS))
    ap.add_argument("--speeds", nargs="*", type=float, default=[*SWEEP, *TARGET])
    ap.add_argument("--revs", type=float, default=3.0)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--noise", type=float, default=3.0)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    print(
        f"counting campaign: {args.revs:g} revolutions, {args.width}x{round(args.width * 9 / 16)}, "
        f"noise sigma {args.noise:g} DN, LED falloff on, 30 frames/s simulated",
        flush=True,
    )
    fails: dict[str, list[float]] = {v: [] for v in args.views}
    for name in args.views:
        for rpm in args.speeds:
            rig = SimulatedSurveyRig(
                VIEWS[name], width=args.width, noise_sigma=args.noise, max_rpm=max(SWEEP)
            )
            t0 = time.perf_counter()
            r = count_run(rig, rpm, args.revs)
            faults = {k: v for k, v in r.faults.items() if k != "learning"}
            print(
                f"  {name:>17} {rpm:5.2f} rpm ({rig.blade_count * rpm / 60:5.2f} blades/s): "
                f"{r.frames:6d} frames, miscounts {r.miscounts:2d}, max |error| "
                f"{r.max_error:5.3f} blade, final {r.final_error:+6.3f}, locked after "
                f"{r.locked_after:4.2f} blades, flags {faults or '-'} "
                f"[{time.perf_counter() - t0:5.0f} s]",
                flush=True,
            )
            if not r.ok:
                fails[name].append(rpm)
    print("summary (lowest failing speed; '-' = none failed):")
    for name, bad in fails.items():
        n = VIEWS[name].blade_count or "scene"
        low = f"{min(bad):g} rpm" if bad else "-"
        print(f"  {name:>17} ({n} blades): fails from {low}; failed at {bad or 'none'}")


if __name__ == "__main__":
    main()
