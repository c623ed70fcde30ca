"""Survey benchmarks: counting cost per frame, a 60-blade survey, video rate while counting.

1. Counting cost at 1280x720 on one core (``cv2.setNumThreads(1)``): ``BladeCounter.update``
   on rendered frames of the survey views, timed interleaved with a baseline measured in the
   same process (``cv2.GaussianBlur`` sigma 2 of a 1280x720 frame, as ``bench_camera.py``), so
   the ratio compares between machines. Target: < 5 ms per frame.
2. A full survey of a 60-blade stage (compressor R1 with 60 blades) at 1280x720 and
   ``--rpm``, on simulated time: every blade captured exactly once with the right number, in
   < 1.2x the time of one revolution at that speed.
3. Video rate during a survey: a ``CameraThread`` on the simulated endoscope at 1280x720 with
   and without a ``CountingService`` on its frames (frames/s over ``--seconds``, same process).
   Target: >= 29 frames/s during a survey (on an idle core; the renderer itself needs one).

    .venv/bin/python benchmarks/bench_survey.py [--frames 120] [--rpm 1] [--seconds 10]
"""

from __future__ import annotations

import argparse
import tempfile
import time

import cv2
import numpy as np

from ppcm_gui.devices.camera import CameraThread
from ppcm_gui.devices.camera_pattern import TestPatternSource
from ppcm_gui.devices.camera_rendered import RenderedSource
from ppcm_gui.inspection import SessionInfo, SessionStore
from ppcm_gui.survey.counter import BladeCounter
from ppcm_gui.survey.service import CountingService
from ppcm_gui.survey.simulated import VIEWS, SimulatedSurveyRig, run_survey
from ppcm_gui.survey.survey import BladeSurvey, SurveyPlan


def counting_cost(frames: int) -> None:
    base = np.random.default_rng(0).integers(0, 255, (720, 1280, 3), dtype=np.uint8)
    print(f"1. counting cost per frame at 1280x720, one core, {frames} frames per view")
    all_c, all_b = [], []
    for name in ("compressor R1", "turbine R2", "compressor R1x60"):
        rig = SimulatedSurveyRig(VIEWS[name], width=1280)
        rig.tool.set_speed(2.0)
        imgs = [rig.render()]
        rig.tool.start()
        imgs += [rig.step() for _ in range(frames - 1)]
        bc = BladeCounter(rig.view.region, blade_count=rig.blade_count)
        bc.set_zero(imgs[0], 0)
        tc, tb = np.empty(frames), np.empty(frames)
        for k, img in enumerate(imgs):
            t0 = time.perf_counter()
            cv2.GaussianBlur(base, (0, 0), 2.0)
            t1 = time.perf_counter()
            bc.update(img, k)
            t2 = time.perf_counter()
            tb[k], tc[k] = t1 - t0, t2 - t1
        all_c.append(tc[1:])
        all_b.append(tb[1:])
        _line(name, tc[1:], tb[1:], bc.state.locked)
    _line("all views", np.concatenate(all_c), np.concatenate(all_b), True)


def _line(label: str, tc: np.ndarray, tb: np.ndarray, locked: bool) -> None:
    mc, mb = np.median(tc) * 1e3, np.median(tb) * 1e3
    print(
        f"  {label:>17}: median {mc:5.2f} ms  p95 {np.percentile(tc, 95) * 1e3:5.2f} ms  "
        f"min {tc.min() * 1e3:5.2f} ms | baseline median {mb:5.2f} ms | ratio {mc / mb:4.2f}x"
        f"{'' if locked else '  (not locked)'}"
    )


def survey_60(rpm: float) -> None:
    print(f"2. survey of a 60-blade stage at {rpm:g} rpm, 1280x720, simulated time")
    rig = SimulatedSurveyRig(VIEWS["compressor R1x60"], width=1280)
    with tempfile.TemporaryDirectory() as d:
        session = SessionStore(d).create(SessionInfo("BENCH", "HPC"))
        survey = BladeSurvey(session, SurveyPlan("R1", 60, "TE"))
        t0 = time.perf_counter()
        run = run_survey(rig, survey, rpm)
        wall = time.perf_counter() - t0
        once = sum(1 for v in run.captures.values() if v == 1)
        print(
            f"  captured {len(run.captures)}/60 blades, exactly once {once}, wrong numbers "
            f"{len(run.wrong_numbers)}, missing {len(run.missing)}; survey "
            f"{run.duration_s:.1f} s for a {run.revolution_s:.0f} s revolution: ratio "
            f"{run.time_ratio:.3f} (target < 1.2); "
            f"{run.frames} frames, {wall:.0f} s wall ({wall / run.frames * 1e3:.0f} ms/frame, "
            f"rendering included)"
        )


def video_rate(seconds: float) -> None:
    print(f"3. video rate at 1280x720 over {seconds:g} s, counting off / on (same process)")
    rig = SimulatedSurveyRig(VIEWS["compressor R1"], width=1280)
    rig.tool._clock = time.monotonic  # real time for this part
    rig.tool.connect()
    rig.tool.set_speed(1.0)
    rig.tool.start()

    def render(pose, t):
        rig.tool.update()
        return rig.renderer.render(pose, t)

    sources = {
        "test pattern (paced 30/s, cheap)": lambda: TestPatternSource(1280, 720, 30.0),
        "simulated endoscope": lambda: RenderedSource(render, fps=30.0),
    }
    for label, make in sources.items():
        for counting in (False, True):
            cam = CameraThread(make())
            cam.set_tip_pose(rig.pose)
            cam.start()
            svc = None
            if counting:
                svc = CountingService(
                    cam.latest, counter=BladeCounter(rig.view.region), require_still=False
                )
                svc.start()
                while cam.latest() is None:
                    time.sleep(0.01)
                svc.set_zero()
            time.sleep(1.0)
            n0, t0 = cam.stats().frames, time.perf_counter()
            time.sleep(seconds)
            fps = (cam.stats().frames - n0) / (time.perf_counter() - t0)
            extra = ""
            if svc is not None:
                v = svc.view()
                extra = f", counting median {v.frame_ms:.2f} ms/frame"
                svc.stop()
            cam.stop()
            on = "on " if counting else "off"
            print(f"  {label:>32}, counting {on}: {fps:5.1f} frames/s{extra}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--rpm", type=float, default=1.0)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--skip", nargs="*", default=[], choices=["cost", "survey", "video"])
    args = ap.parse_args()
    cv2.setNumThreads(1)
    if "cost" not in args.skip:
        counting_cost(args.frames)
    if "survey" not in args.skip:
        survey_60(args.rpm)
    if "video" not in args.skip:
        video_rate(args.seconds)


if __name__ == "__main__":
    main()
