"""Matching across the views of multi-baseline stereo (``multiview.py``): each view's marks as
a pair first (``joint.joint_matches``), then a mark trusted in one view gates the search in
the others at its A-ray depth (``windowed_match``), and a mark trusted in no view is resolved
by depth hypotheses (``_hypotheses``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from ppcm_gui.measurement.joint import _posterior_pair as posterior_pair
from ppcm_gui.measurement.joint import joint_matches
from ppcm_gui.measurement.stereo import (
    AMBIGUOUS,
    Match,
    StereoPair,
    find_match,
    motion_pixel_jacobian,
    perturbed_relative,
    triangulate,
)

WINDOW_K = 3.0  # depth window half-width in sigma (depth_window)
MAX_CANDIDATES = 6  # depth hypotheses (best and rivals) of a mark trusted in no view


def depth_sigma(
    pair: StereoPair,
    uv_a: np.ndarray,
    uv_b: np.ndarray,
    cov_px: np.ndarray,
    *,
    with_motion: bool = True,
) -> tuple[float, float]:
    """(depth, sigma) on the A-ray of the match ``uv_b`` in ``pair``: the midpoint depth at the
    measured pose, its 1-sigma from the pair's motion covariance (unless ``with_motion`` is
    False) and the match covariance (first order, numeric)."""
    cam = pair.camera
    da = cam.unproject(np.asarray(uv_a, float)[None])
    da = da / np.linalg.norm(da)

    def z(delta: np.ndarray, uv: np.ndarray) -> float:
        r, t = perturbed_relative(pair.relative, delta)
        db = cam.unproject(np.asarray(uv, float)[None]) @ r.T
        return float(triangulate(da, t[None], db)[0] @ da[0])

    cov = np.asarray(pair.motion_cov, float) if with_motion else np.zeros((6, 6))
    sd = np.sqrt(np.maximum(np.diag(np.asarray(pair.motion_cov, float)), 1e-30))
    z0 = z(np.zeros(6), uv_b)
    jd = np.zeros(6)
    for j in range(6):
        h = np.zeros(6)
        h[j] = 0.1 * sd[j]
        jd[j] = (z(h, uv_b) - z(-h, uv_b)) / (0.2 * sd[j])
    ju = np.zeros(2)
    for a in range(2):
        h2 = np.zeros(2)
        h2[a] = 0.1
        ju[a] = (z(np.zeros(6), uv_b + h2) - z(np.zeros(6), uv_b - h2)) / 0.2
    return z0, float(np.sqrt(jd @ cov @ jd + ju @ np.asarray(cov_px, float) @ ju))


def depth_window(
    pair: StereoPair, uv_a: np.ndarray, uv_b: np.ndarray, cov_px: np.ndarray
) -> tuple[float, float, float]:
    """(depth, low, high): ``depth_sigma`` +- ``WINDOW_K`` sigma."""
    z0, sig = depth_sigma(pair, uv_a, uv_b, cov_px)
    return z0, max(z0 - WINDOW_K * sig, 1.0), z0 + WINDOW_K * sig


def _back_range(pair: StereoPair, uv_a: np.ndarray, lo: float, hi: float) -> tuple[float, float]:
    """Distances along the B-rays of the A-ray's points at ``lo`` and ``hi``, widened 20 %."""
    d = pair.camera.unproject(np.asarray(uv_a, float)[None])[0]
    d = d / np.linalg.norm(d)
    t = pair.relative[:3, 3]
    dist = [float(np.linalg.norm(z * d - t)) for z in (lo, hi)]
    return 0.8 * min(dist), 1.2 * max(dist)


def _ranged(pair: StereoPair, uv_a: np.ndarray, lo: float, hi: float, kw: dict[str, Any]) -> Match:
    return find_match(
        pair, uv_a, depth_range_mm=(lo, hi), back_range_mm=_back_range(pair, uv_a, lo, hi), **kw
    )


GATE_CHI2 = 13.8  # chi-square(2) 0.999: a candidate farther from the predicted place is out


def windowed_match(
    pair: StereoPair, uv_a: np.ndarray, z: float, sigma_z: float, **kw: Any
) -> Match:
    """The match in ``pair`` of a mark whose A-ray depth another view gives as ``z`` +-
    ``sigma_z``: the point at that depth predicts a place in this view (covariance: the depth's
    sigma along the curve, this pair's own motion, 1.5 px), the search covers the depths whose
    candidates can pass the gate, and of the best and its rivals exactly one may lie within
    the gate (chi-square(2) 0.999 of the predicted place); a rival at another depth then no
    longer makes the match ambiguous."""
    cam = pair.camera
    d = cam.unproject(np.asarray(uv_a, float)[None])[0]
    d = d / np.linalg.norm(d)
    rel = pair.relative
    x = z * d
    uv_pred = cam.project(((x - rel[:3, 3]) @ rel[:3, :3])[None])[0]
    jz = (
        cam.project((((z + 1e-3) * d - rel[:3, 3]) @ rel[:3, :3])[None])[0]
        - cam.project((((z - 1e-3) * d - rel[:3, 3]) @ rel[:3, :3])[None])[0]
    ) / 2e-3
    jm = motion_pixel_jacobian(cam, rel, x[None])[0]
    cov = np.outer(jz, jz) * sigma_z**2 + jm @ np.asarray(pair.motion_cov, float) @ jm.T
    cov_inv = np.linalg.inv(cov + 1.5**2 * np.eye(2))
    _, own = depth_sigma(pair, uv_a, uv_pred, np.zeros((2, 2)))
    half = math.sqrt(GATE_CHI2) * math.hypot(sigma_z, own)
    m = _ranged(pair, uv_a, max(z - half, 1.0), z + half, kw)

    def gated(uv: np.ndarray) -> bool:
        e = np.asarray(uv, float) - uv_pred
        return bool(e @ cov_inv @ e < GATE_CHI2)

    if not m.found or m.score <= 0.6:
        return m
    if m.ok:
        return m if gated(m.uv_b) else replace(m, found=False)
    cands = [np.asarray(m.uv_b, float), *(np.asarray(r, float) for r in m.rivals)]
    inside = [c for c in cands if gated(c)]
    if len(inside) != 1:
        return m
    # the one candidate at the predicted place: search again round its depth (+-2 px along
    # the curve; the left-right check then runs over the same narrow range)
    c = inside[0]
    zc, per_px = depth_sigma(pair, uv_a, c, np.eye(2), with_motion=False)
    again = _ranged(pair, uv_a, max(zc - 2.0 * per_px, 1.0), zc + 2.0 * per_px, kw)
    if again.ok and np.linalg.norm(again.uv_b - c) < 2.0 and gated(again.uv_b):
        return again
    return m


def multi_matches(
    views: Sequence[StereoPair],
    uv_a: np.ndarray,
    known: Sequence[list[Match] | None] = (),
    **kw: Any,
) -> list[list[Match]]:
    """Matches [view][mark] of all marks in all views (see the module docstring); ``known``
    the pair matches (``joint.joint_matches``) of the first views, if already found."""
    uv = np.atleast_2d(np.asarray(uv_a, float)).reshape(-1, 2)
    pre = list(known) + [None] * (len(views) - len(known))
    out: list[list[Match]] = []
    for k, p in enumerate(views):
        given_k = pre[k]
        out.append(list(given_k) if given_k is not None else joint_matches(p, uv, **kw))
    if len(views) < 2:
        return out
    for _ in range(2):  # a mark gained in one view can narrow that view's band for others
        searched = [
            posterior_pair(p, uv, out[k]) if any(mt.ok for mt in out[k]) else p
            for k, p in enumerate(views)
        ]
        gained = False
        for i in range(len(uv)):
            ok = [out[k][i].ok for k in range(len(views))]
            if all(ok):
                continue
            if any(ok):
                j = ok.index(True)
                z, sig = depth_sigma(searched[j], uv[i], out[j][i].uv_b, out[j][i].cov_px)
                for kk in np.flatnonzero(~np.asarray(ok)):
                    k = int(kk)
                    got = windowed_match(searched[k], uv[i], z, sig, **kw)
                    if got.ok:
                        out[k][i] = got
                        gained = True
            else:
                got_all = _hypotheses(searched, uv[i], [out[k][i] for k in range(len(views))], kw)
                if got_all is not None:
                    for k, mt in enumerate(got_all):
                        out[k][i] = mt
                    gained = True
        if not gained:
            break
    return out


def _hypotheses(
    views: Sequence[StereoPair], uv: np.ndarray, matches: list[Match], kw: dict[str, Any]
) -> list[Match] | None:
    """A mark trusted in no view: each candidate of the view with the fewest rivals is a depth
    hypothesis; every other view is searched at that depth (``windowed_match``), and the view
    itself again at the depth of the others' matches (found within 2 px of the candidate).
    Exactly one surviving depth, or one whose summed NCC beats every other by ``AMBIGUOUS``,
    is taken."""
    cand = [k for k, mt in enumerate(matches) if mt.found and mt.score > 0.6]
    if not cand:
        return None
    k = min(cand, key=lambda c: len(matches[c].rivals))
    mk = matches[k]
    options = [np.asarray(mk.uv_b, float), *(np.asarray(r, float) for r in mk.rivals)]
    survivors: list[tuple[float, float, list[Match]]] = []
    for c in options[:MAX_CANDIDATES]:
        z, sig = depth_sigma(views[k], uv, c, mk.cov_px)
        trial: list[Match] = list(matches)
        good = True
        for j, p in enumerate(views):
            if j == k:
                continue
            got = windowed_match(p, uv, z, sig, **kw)
            if not got.ok:
                good = False
                break
            trial[j] = got
        if not good:
            continue
        # the others' depth (inverse-variance mean), back in view k
        zs = [depth_sigma(views[j], uv, trial[j].uv_b, trial[j].cov_px) for j in range(len(views))
              if j != k]  # fmt: skip
        wts = np.array([1.0 / s**2 for _, s in zs])
        zo = float(np.sum(wts * np.array([zz for zz, _ in zs])) / wts.sum())
        again = windowed_match(views[k], uv, zo, float(1.0 / np.sqrt(wts.sum())), **kw)
        if not again.ok or np.linalg.norm(again.uv_b - c) > 2.0:
            continue
        trial[k] = again
        if any(abs(z - s[0]) < 1e-6 + 0.02 * z for s in survivors):
            continue  # the same depth reached from two candidates
        survivors.append((z, float(sum(t.score for t in trial)), trial))
    if not survivors:
        return None
    survivors.sort(key=lambda s: -s[1])
    if len(survivors) == 1 or survivors[1][1] < AMBIGUOUS * survivors[0][1]:
        return survivors[0][2]
    return None
