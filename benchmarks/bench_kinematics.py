"""Per-call cost of the kinematics methods, against baselines measured in the same process.

Target: ``tendon_lengths + configuration + jacobian`` together under 100 us, i.e. under 5 % of
a 2 ms tick at 500 Hz. Run: ``.venv/bin/python benchmarks/bench_kinematics.py``.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import numpy as np

from ppcm_gui.control.kinematics import ManipulatorModel

REPEATS = 15
TARGET_US = 100.0


def per_call_us(fn: Callable[[], object], calls: int) -> float:
    """Median over REPEATS of the mean time of ``calls`` back-to-back calls, in microseconds."""
    fn()
    samples = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        samples.append((time.perf_counter() - t0) / calls * 1e6)
    return statistics.median(samples)


def numpy_tendon_lengths(model: ManipulatorModel) -> Callable[[np.ndarray], np.ndarray]:
    """The same L(C) vectorised over the 3 x 9 section-tendon pairs: the design alternative."""
    n = np.array([g.n for g in model.sections], dtype=float)[:, None]
    d, h = model.sections[0].d, model.sections[0].h
    through = np.arange(9)[None, :] < np.array([9, 6, 3])[:, None]
    t = np.asarray(model.hole_angles)[None, :]

    def lengths(c: np.ndarray) -> np.ndarray:
        kappa, phi, s = c[:, 0:1], c[:, 1:2], c[:, 2:3]
        ell = s - n * h
        u = kappa * ell / (2 * n)
        part = n * h + ell * np.sinc(u / np.pi) - 2 * n * d * np.sin(u) * np.cos(t - phi)
        return np.where(through, part, 0.0).sum(axis=0)

    return lengths


def main() -> None:
    model = ManipulatorModel()
    c = np.array([[0.012, 0.4, 110.0], [0.018, -1.9, 100.0], [0.015, 2.8, 130.0]])
    lengths = model.tendon_lengths(c)
    hint = np.zeros(3)
    vectorised = numpy_tendon_lengths(model)
    assert np.allclose(vectorised(c), lengths, rtol=0, atol=1e-9)
    a, b = np.eye(3), np.ones((3, 3))

    def empty() -> None:
        return None

    def one_tick() -> None:
        model.tendon_lengths(c)
        model.configuration(lengths, hint)
        model.jacobian(c)

    cases: list[tuple[str, Callable[[], object], int]] = [
        ("baseline: empty Python call", empty, 200_000),
        ("baseline: numpy 3x3 matmul", lambda: a @ b, 100_000),
        ("tendon_lengths", lambda: model.tendon_lengths(c), 20_000),
        ("  alternative: numpy-vectorised L, no checks", lambda: vectorised(c), 20_000),
        ("configuration", lambda: model.configuration(lengths, hint), 20_000),
        ("jacobian", lambda: model.jacobian(c), 20_000),
        ("tendon_lengths + configuration + jacobian", one_tick, 10_000),
        ("bend_angles", lambda: model.bend_angles(c), 20_000),
        ("section_frames", lambda: model.section_frames(c), 10_000),
        ("tip_pose", lambda: model.tip_pose(c), 10_000),
        ("disk_frames", lambda: model.disk_frames(c), 5_000),
        ("backbone_points(per_section=32)", lambda: model.backbone_points(c), 5_000),
    ]
    results = {name: per_call_us(fn, calls) for name, fn, calls in cases}
    matmul = results["baseline: numpy 3x3 matmul"]
    print(f"{'method':44s} {'us/call':>9s} {'x matmul':>9s}")
    for name, us in results.items():
        print(f"{name:44s} {us:9.2f} {us / matmul:9.1f}")
    tick = results["tendon_lengths + configuration + jacobian"]
    verdict = "OK" if tick < TARGET_US else "OVER TARGET"
    print(
        f"\none tick (L + C + J): {tick:.1f} us = {tick / 2000 * 100:.2f} % of a 2 ms tick; "
        f"target < {TARGET_US:.0f} us: {verdict}"
    )


if __name__ == "__main__":
    main()
