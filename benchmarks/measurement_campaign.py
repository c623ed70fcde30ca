"""Stereo-from-motion measurement against the simulator's truth, over the seeded defects.

For every seeded defect of both scenes, views from random poses within the depth of field
(12-40 mm from the defect, up to 25 deg off the blade normal, random roll; the defect's ends
visible on their blade, the tip clear of the metal): the ends of the defect's span-wise extent
are marked in view A (with the inspector's marking noise), the tip moves sideways by a baseline
chosen with the scene's clearance, the robot's real motion differs from the commanded one by a
draw from the motion-error model, view B is rendered at the real pose, and the length is
measured with the commanded pose (the motion error: `--motion kinematic`, the default, draws it from
motion_error's model for a robot configuration that makes the move; `assumed` is the old
constant model). Truth: the exact distance of the two blade points. Feature
size: the defect's extent (2 x size_mm).

    .venv/bin/python benchmarks/measurement_campaign.py [--per-defect 3] [--seed 0]
"""

from __future__ import annotations

import argparse
import math
import os
import time
from dataclasses import dataclass

import numpy as np

from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.core.camera_model import pose_inverse, rotation_vector_matrix
from ppcm_gui.core.config import load_config
from ppcm_gui.devices.sim.endoscope import EndoscopeRenderer, look_at
from ppcm_gui.devices.sim.scene import Defect, Scene
from ppcm_gui.measurement.baseline import baseline_length, plan_baseline
from ppcm_gui.measurement.baseline_move import baseline_configuration
from ppcm_gui.measurement.measure import MARK_PX, PointSet
from ppcm_gui.measurement.motion_error import KinematicMotionError, TendonErrorModel
from ppcm_gui.measurement.multiview import MultiPointSet
from ppcm_gui.measurement.stereo import StereoPair
from ppcm_gui.measurement.uncertainty import MotionErrorModel

TIP_RADIUS_MM = 1.0  # the endoscope tip (the camera end of the manipulator)
SETTLE_SAMPLES = 50  # snapshots averaged per view (1 s at 50 Hz, as measure mode does)


class KinematicMotion:
    """The motion covariance of ``motion_error`` for a robot that makes the campaign's move:
    a random bent configuration of the manipulator, the same sideways move in its camera frame
    (``baseline_move``), tendon tensions at ``ratio`` x F_ref with the change between the views
    the tension PID leaves (+-0.5 N)."""

    def __init__(self) -> None:
        cfg = load_config(use_user_file=False)
        self.cfg = cfg
        self.model = ManipulatorModel(cfg)
        self.motion = KinematicMotionError(self.model, TendonErrorModel.from_config(cfg))

    def pair_covariance(
        self, move_cam: np.ndarray, ratio: float, rng: np.random.Generator
    ) -> np.ndarray:
        s = [sec.s_min_mm for sec in self.cfg.sections]
        for _ in range(20):
            c = np.array(
                [[rng.uniform(0.001, 0.006), rng.uniform(-np.pi, np.pi), s[k] + rng.uniform(0, 30)]
                 for k in range(3)]
            )  # fmt: skip
            pose = self.model.tip_pose(c)
            try:
                cb = baseline_configuration(self.model, c, pose[:3, :3] @ move_cam)
            except ValueError:
                continue
            ta = self.cfg.control.tension_ref_n * ratio * (1.0 + rng.uniform(0.0, 0.3, 9))
            tb = ta + rng.uniform(-0.5, 0.5, 9)
            return self.motion.covariance(c, cb, ta, tb, n_samples=SETTLE_SAMPLES)
        raise RuntimeError("no configuration makes the move")


@dataclass(frozen=True)
class Case:
    scene: str
    defect: int
    kind: str
    distance_mm: float
    baseline_mm: float
    true_mm: float
    feature_mm: float
    measured_mm: float
    sigma_mm: float
    reliable: bool
    found: bool
    attempt: int = 1  # 1 = first view; more = the advice was followed
    views: int = 2  # 2: A and B; 3: a third view C across the first baseline was taken

    @property
    def error_mm(self) -> float:
        return self.measured_mm - self.true_mm

    @property
    def inside(self) -> bool:
        return abs(self.error_mm) <= 2.0 * self.sigma_mm


def _endpoints(scene: Scene, d: Defect) -> tuple[np.ndarray, np.ndarray, float]:
    st = scene.stages[d.stage]
    ds = d.size_mm / st.span_mm
    chord = float(np.clip(d.chord, 0.08, 0.92))  # keep the marks' patches on the blade
    s0, s1 = max(d.span - ds, 0.03), min(d.span + ds, 0.97)
    p0 = scene.blade_point(d.stage, d.blade, s0, chord)
    p1 = scene.blade_point(d.stage, d.blade, s1, chord)
    return p0, p1, 2.0 * d.size_mm


def _view(
    scene: Scene,
    r: EndoscopeRenderer,
    d: Defect,
    rng: np.random.Generator,
    dist_range: tuple[float, float] = (12.0, 40.0),
):
    """A random valid camera pose looking at the defect, or None."""
    p0, p1, _ = _endpoints(scene, d)
    centre = 0.5 * (p0 + p1)
    k = scene.blade_id(d.stage, d.blade)
    n = scene.T_base_engine[:3, :3] @ scene.blades.normal[k]
    for _ in range(40):
        dist = rng.uniform(*dist_range)
        side = 1.0 if rng.uniform() < 0.5 else -1.0
        tilt = rotation_vector_matrix(rng.normal(0, 1, 3) * math.radians(25.0) / math.sqrt(3))
        eye = centre + dist * (tilt @ (side * n))
        if scene.clearance(eye[None], TIP_RADIUS_MM) < 0.5:
            continue
        up = rng.normal(0, 1, 3)
        pose = look_at(eye, centre, up=up)
        ok = True
        for p in (p0, p1):
            hit = scene.blade_at_ray(eye, p - eye)
            if hit is None or (hit.stage, hit.blade) != (d.stage, d.blade):
                ok = False
                break
            if abs(hit.distance - np.linalg.norm(p - eye)) > 0.05:
                ok = False
                break
            uv = r.project(((p - eye) @ pose[:3, :3])[None])[0]
            if not (40 <= uv[0] < r.width - 40 and 40 <= uv[1] < r.height - 40):
                ok = False
                break
        if ok:
            return pose, dist
    return None


def measure_case(
    scene: Scene,
    r: EndoscopeRenderer,
    d: Defect,
    rng: np.random.Generator,
    model: MotionErrorModel | KinematicMotion,
    index: int,
    attempts: int = 3,
    third_view: bool = True,
) -> Case | None:
    """One measurement as an inspector makes it: when the console says unreliable, follow its
    advice (closer, larger baseline) from a new view, up to ``attempts`` times in all."""
    case = None
    for k in range(attempts):
        dist_range = (12.0, 40.0) if k == 0 else (12.0, 22.0)
        ratio = 0.12 if k == 0 else 0.2
        got = _view(scene, r, d, rng, dist_range)
        if got is None:
            continue
        case = _measure_once(scene, r, d, rng, model, 10 * index + k, got, ratio, k + 1, third_view)
        if case.reliable:
            break
    return case


def _other_view(scene, r, rng, model, pose_a, plan, b, index):
    """View B (or C) of ``plan``: the motion model's covariance for that move, a draw from it
    as the true motion, the view rendered at the true pose; the pair has the commanded one."""
    pose_b = pose_a.copy()
    pose_b[:3, 3] += plan.move_base
    tension = rng.uniform(0.6, 1.2)
    if isinstance(model, KinematicMotion):
        cov = model.pair_covariance(pose_a[:3, :3].T @ plan.move_base, tension, rng)
    else:
        cov = model.covariance(b, tension)
    delta = rng.multivariate_normal(np.zeros(6), cov)
    rel = pose_inverse(pose_a) @ pose_b
    true_rel = np.eye(4)
    true_rel[:3, :3] = rotation_vector_matrix(delta[3:]) @ rel[:3, :3]
    true_rel[:3, 3] = rel[:3, 3] + delta[:3]
    return pose_b, cov, r.render(pose_a @ true_rel, index=index)


def _measure_once(scene, r, d, rng, model, index, got, ratio, attempt, third_view=True) -> Case:
    """One view pair; when the result is unreliable, first a third view C from the same view A,
    displaced about perpendicular to the A-B baseline (``MultiPointSet``), as the console's
    measure mode does before the inspector takes a new view pair."""
    pose_a, dist = got
    p0, p1, feature = _endpoints(scene, d)
    truth = float(np.linalg.norm(p1 - p0))
    img_a = r.render(pose_a, index=2 * index)
    uv_true = r.project((np.stack([p0, p1]) - pose_a[:3, 3]) @ pose_a[:3, :3])
    marks = uv_true + rng.normal(0.0, MARK_PX, uv_true.shape)
    b = baseline_length(dist, ratio)
    plan = plan_baseline(
        pose_a, scene.clearance, length_mm=b, radius_mm=TIP_RADIUS_MM, image=img_a, marks=marks
    )
    pose_b, cov, img_b = _other_view(scene, r, rng, model, pose_a, plan, b, 2 * index + 1)
    cam = r.intrinsics().camera
    pair = StereoPair(img_a, img_b, pose_a, pose_b, cam, cov, r.noise_sigma)
    ps = PointSet.mark(pair, marks)
    res = ps.length(0, 1)
    found, views = ps.all_found, 2
    if third_view and not res.reliable:
        try:
            plan_c = plan_baseline(
                pose_a, scene.clearance, length_mm=b, radius_mm=TIP_RADIUS_MM, image=img_a,
                marks=marks, across=plan.move_base,
            )  # fmt: skip
        except ValueError:
            plan_c = None
        if plan_c is not None:
            pose_c, cov_c, img_c = _other_view(scene, r, rng, model, pose_a, plan_c, b,
                                               1_000_000 + index)  # fmt: skip
            pair_c = StereoPair(img_a, img_c, pose_a, pose_c, cam, cov_c, r.noise_sigma)
            mps = MultiPointSet.mark((pair, pair_c), marks, known=[ps.matches])
            res, found, views = mps.length(0, 1), mps.all_found, 3
    return Case(
        scene.name, d.id, d.kind, dist, b, truth, feature, res.value, res.sigma, res.reliable,
        found, attempt, views,
    )  # fmt: skip


def campaign(
    per_defect: int = 3,
    seed: int = 0,
    scenes: tuple[str, ...] = ("compressor", "turbine"),
    max_defects: int | None = None,
    motion: str = "kinematic",
    third_view: bool = True,
) -> list[Case]:
    rng = np.random.default_rng(seed)
    model: MotionErrorModel | KinematicMotion = (
        KinematicMotion() if motion == "kinematic" else MotionErrorModel()
    )
    cases: list[Case] = []
    for name in scenes:
        scene = Scene.load(name)
        r = EndoscopeRenderer(scene)
        for d in scene.defects[:max_defects]:
            for _ in range(per_defect):
                c = measure_case(scene, r, d, rng, model, len(cases), third_view=third_view)
                if c is not None:
                    cases.append(c)
    return cases


def summary(cases: list[Case]) -> dict[str, float]:
    rel = np.array([abs(c.error_mm) / c.feature_mm for c in cases])
    err = np.array([c.error_mm for c in cases])
    return {
        "n": len(cases),
        "median_abs_error_mm": float(np.median(np.abs(err))),
        "median_abs_error_pct_feature": 100.0 * float(np.median(rel)),
        "p90_abs_error_pct_feature": 100.0 * float(np.percentile(rel, 90)),
        "mean_error_mm": float(err.mean()),
        "inside_pm_pct": 100.0 * float(np.mean([c.inside for c in cases])),
        "reliable_pct": 100.0 * float(np.mean([c.reliable for c in cases])),
        "inside_pm_reliable_pct": 100.0
        * float(np.mean([c.inside for c in cases if c.reliable] or [np.nan])),
        "median_pm_mm": float(np.median([2 * c.sigma_mm for c in cases])),
        # A refused match (ambiguous, outside the band, failed left-right check) is reported to
        # the inspector as "not found", not as a size: these two say how often and how honest
        # the sizes that were given are.
        "matched_pct": 100.0 * float(np.mean([c.found for c in cases])),
        "inside_pm_matched_pct": 100.0
        * float(np.mean([c.inside for c in cases if c.found] or [np.nan])),
        "first_view_reliable_pct": 100.0
        * float(np.mean([c.attempt == 1 and c.reliable for c in cases])),
        "third_view_pct": 100.0 * float(np.mean([c.views == 3 for c in cases])),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-defect", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--motion",
        choices=("kinematic", "assumed"),
        default="kinematic",
        help="motion error: motion_error's kinematic model (default) or the old assumed one",
    )
    ap.add_argument(
        "--no-third-view",
        action="store_true",
        help="follow the advice with new view pairs only (the m16 policy, for comparison)",
    )
    args = ap.parse_args()
    t0 = time.perf_counter()
    cases = campaign(
        args.per_defect, args.seed, motion=args.motion, third_view=not args.no_third_view
    )
    for c in cases:
        print(
            f"  {c.scene:>10} defect {c.defect:2d} {c.kind:>12} at {c.distance_mm:4.1f} mm, "
            f"baseline {c.baseline_mm:3.1f}: true {c.true_mm:5.2f} measured {c.measured_mm:5.2f} "
            f"± {2 * c.sigma_mm:4.2f} mm  err {c.error_mm:+5.2f}"
            f"{'' if c.inside else '  OUTSIDE'}{'' if c.reliable else '  unreliable'}"
            f"{'' if c.found else '  (no match)'}"
            f"{f'  (attempt {c.attempt})' if c.attempt > 1 else ''}"
            f"{'  (view C)' if c.views == 3 else ''}"
        )
    print({k: round(v, 3) for k, v in summary(cases).items()})
    print(f"wall {time.perf_counter() - t0:.0f} s, load average {os.getloadavg()}")


if __name__ == "__main__":
    main()
