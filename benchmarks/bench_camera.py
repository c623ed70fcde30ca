"""Per-frame cost of the simulated endoscope at 1280x720 on one core, and of scene.clearance.

Prints median and p95 per frame for representative inspection views, and the ratio against a
baseline timed in the same loop (interleaved, so both see the same machine load):
``cv2.GaussianBlur`` (sigma 2) of one 1280x720 BGR frame. The budget is 25 ms per frame.
Then ``Scene.clearance`` of 100 backbone points (budget 1 ms), against ``np.linalg.norm`` of
the same points as its baseline.

Then the per-pose caches, A/B in the same process (interleaved frame by frame, so both sides
see the same load): a renderer with ``cache=False`` (A) against one with the caches (B) at the
console's internal scale (0.35), for a still probe (frame cache: only the noise is redone) and
while the turning tool turns the rotors one degree per frame (hub/casing cache).

    .venv/bin/python benchmarks/bench_camera.py [--frames 60] [--scale 0.35]
"""

from __future__ import annotations

import argparse
import math
import time

import cv2
import numpy as np

from ppcm_gui.devices.sim.endoscope import EndoscopeRenderer, look_at
from ppcm_gui.devices.sim.scene import Scene


def _engine(x: float, r: float, ang_deg: float) -> np.ndarray:
    a = math.radians(ang_deg)
    return np.array([x, r * math.cos(a), r * math.sin(a)])


def _views(scene: Scene) -> dict[str, np.ndarray]:
    """Views an inspector takes: down the port, into a blade row, a close-up of a blade."""
    up = scene.to_base(_engine(0, 1e3, 0)) - scene.to_base(np.zeros(3))

    def view(eye, target):
        return look_at(scene.to_base(eye), scene.to_base(target), up=up)

    if scene.name == "compressor":
        nick = scene.to_engine(scene.defects[0].position)
        return {
            "down the port": look_at([0.0, 0.0, 2.0], [0.0, 0.0, 30.0]),
            "R1 row from gap": view(_engine(2, 46, 0), _engine(-11, 44, -4)),
            "nick at 14 mm": view(nick - np.array([14.0, 0, 0]), nick + np.array([0, 0, 0.5])),
        }
    return {
        "turbine from port": view(_engine(0, 75, 0), _engine(-55, 60, 0)),
        "R2 row at 30 mm": view(_engine(-20, 64, 0), _engine(-55, 64, 2)),
    }


def _interleaved(fn, base, n: int) -> tuple[np.ndarray, np.ndarray]:
    fn()
    base()
    ts, tb = np.empty(n), np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        base()
        t1 = time.perf_counter()
        fn()
        t2 = time.perf_counter()
        tb[i], ts[i] = t1 - t0, t2 - t1
    return ts * 1e3, tb * 1e3


def _report(label: str, ts: np.ndarray, tb: np.ndarray) -> None:
    """Median, p95 and min (the least-disturbed frame, a proxy for an idle core)."""
    med, p95, bm = np.median(ts), np.percentile(ts, 95), np.median(tb)
    print(
        f"  {label:>18}: median {med:6.2f} ms  p95 {p95:6.2f} ms  min {ts.min():6.2f} ms  "
        f"| baseline median {bm:5.2f} min {tb.min():5.2f} ms | ratio {med / bm:4.1f}x"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--scale", type=float, default=0.35, help="internal scale of the A/B part")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    frame = np.random.default_rng(0).integers(0, 255, (720, 1280, 3), dtype=np.uint8)

    def blur():
        cv2.GaussianBlur(frame, (0, 0), 2.0)

    all_ts, all_tb = [], []
    for name in ("compressor", "turbine"):
        scene = Scene.load(name)
        t0 = time.perf_counter()
        renderer = EndoscopeRenderer(scene, width=1280, height=720, seed=0)
        setup = time.perf_counter() - t0
        print(f"scene {name}: {len(scene.blades)} blades, renderer set-up {setup:.2f} s")
        for label, pose in _views(scene).items():
            counter = iter(range(10**9))
            ts, tb = _interleaved(
                lambda p=pose, c=counter, r=renderer: r.render(p, index=next(c)), blur, args.frames
            )
            all_ts.append(ts)
            all_tb.append(tb)
            _report(label, ts, tb)
    _report("all views", np.concatenate(all_ts), np.concatenate(all_tb))

    cache_ab(args.frames, args.scale)

    # Clearance of a 100-point backbone: 8 mm straight in through the compressor port, an
    # 8 mm-radius quarter arc turning forward, then 30 mm forward through R1's blade row.
    scene = Scene.load("compressor")
    straight = np.stack([np.zeros(20), np.zeros(20), np.linspace(0.0, 8.0, 20)], axis=1)
    phi = np.linspace(0.0, math.pi / 2, 30)
    arc = np.stack([-8.0 * (1 - np.cos(phi)), np.zeros(30), 8.0 + 8.0 * np.sin(phi)], axis=1)
    ahead = np.stack([np.linspace(-8.0, -38.0, 50), np.zeros(50), np.full(50, 16.0)], axis=1)
    pts = np.concatenate([straight, arc, ahead])
    ts, tb = _interleaved(
        lambda: scene.clearance(pts, 4.0), lambda: np.linalg.norm(pts, axis=1), 400
    )
    print(
        f"clearance, 100 points: median {np.median(ts) * 1e3:6.1f} us  "
        f"p95 {np.percentile(ts, 95) * 1e3:6.1f} us  baseline (norm) "
        f"{np.median(tb) * 1e3:5.1f} us  ratio {np.median(ts) / np.median(tb):5.1f}x"
    )


def cache_ab(frames: int, scale: float) -> None:
    from ppcm_gui.devices.sim.turning import SpoolRotation

    print(f"per-pose caches at internal scale {scale}: A = cache off, B = cache on")
    for name in ("compressor", "turbine"):
        scene = Scene.load(name)
        a = EndoscopeRenderer(scene, internal_scale=scale, cache=False)
        b = EndoscopeRenderer(scene, internal_scale=scale)
        spool = SpoolRotation(scene)
        for label, pose in _views(scene).items():
            for mode in ("still", "turning"):
                ta, tb = np.empty(frames), np.empty(frames)
                for i in range(frames):
                    if mode == "turning":
                        spool.set_position(float(i))
                    t0 = time.perf_counter()
                    a.render(pose, index=i)
                    t1 = time.perf_counter()
                    b.render(pose, index=i)
                    t2 = time.perf_counter()
                    ta[i], tb[i] = t1 - t0, t2 - t1
                ma, mb = np.median(ta[1:]) * 1e3, np.median(tb[1:]) * 1e3
                print(
                    f"  {label:>18} {mode:>7}: A {ma:6.2f} ms  B {mb:6.2f} ms  "
                    f"(min A {ta.min() * 1e3:5.2f} B {tb.min() * 1e3:5.2f})  A/B {ma / mb:4.1f}x"
                )
            spool.set_position(0.0)


if __name__ == "__main__":
    main()
