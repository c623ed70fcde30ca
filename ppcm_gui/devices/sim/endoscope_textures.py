"""Blade textures of the simulated endoscope: seeded surface detail and ground-truth defects.

One (TILE_SPAN, TILE_CHORD) tile per blade (rows tip to hub, columns leading to trailing edge),
its mip levels packed in one atlas, and the casing/hub turning-mark map. Simulator-only truth:
the defects are painted at the scene's place and size, which the measurement campaign checks.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ppcm_gui.devices.sim.scene import Defect, Scene, Stage

TILE_SPAN = 224  # texture rows per blade (tip at row 0)
TILE_CHORD = 128  # texture columns per blade (leading edge at column 0)
_PAD = 2
MIP_LEVELS = 4


def _periodic_blur(img: np.ndarray, sigma_x: float, sigma_y: float) -> np.ndarray:
    """Gaussian blur with wrap-around borders (the FFT is periodic; cv2 has no wrap mode)."""
    fy = np.fft.fftfreq(img.shape[0])[:, None]
    fx = np.fft.rfftfreq(img.shape[1])[None, :]
    g = np.exp(-2 * math.pi**2 * ((sigma_x * fx) ** 2 + (sigma_y * fy) ** 2))
    return np.fft.irfft2(np.fft.rfft2(img) * g, s=img.shape).astype(np.float32)


def cylinder_noise(seed: int) -> np.ndarray:
    """Periodic (angle x axial) brightness map of casing and hub: fine turning marks that run
    round the circumference (vary along the axis, rows = angle), and slow blotches."""
    rng = np.random.default_rng([seed, 0xC71])
    n = rng.normal(0.0, 1.0, size=(512, 1024)).astype(np.float32)
    streak = _periodic_blur(n, 1.0, 12.0)
    blob = _periodic_blur(n, 40.0, 40.0)
    out = 1.0 + 0.10 * streak / (streak.std() + 1e-6) + 0.18 * blob / (blob.std() + 1e-6)
    noise: np.ndarray = np.clip(out, 0.4, 1.6).astype(np.float32)
    return noise


def build_atlas(scene: Scene, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """All blade textures and their mip levels in one image.

    Returns the 4-channel atlas (display-encoded BGR albedo, gloss) and per (level, blade)
    the tile geometry ``(x0, y0, columns, rows)``. Level k is the tile shrunk 2^k times; each
    tile is padded on its own, so sampling never bleeds into a neighbour.
    """
    b = scene.blades
    n = len(b)
    by_blade: dict[int, list[Defect]] = {}
    for dfx in scene.defects:
        by_blade.setdefault(scene.blade_id(dfx.stage, dfx.blade), []).append(dfx)
    tiles = []
    for k in range(n):
        st = scene.stages[int(b.stage[k])]
        rng = np.random.default_rng([scene.seed, seed, k])
        tiles.append(blade_texture(rng, st, scene.finish, by_blade.get(k, [])))
    geom = np.zeros((MIP_LEVELS, n, 4), dtype=np.float64)
    blocks, y_off, width = [], 0, 0
    for lev in range(MIP_LEVELS):
        tc, ts = TILE_CHORD >> lev, TILE_SPAN >> lev
        th, tw = ts + 2 * _PAD, tc + 2 * _PAD
        cols = max(1, min(n, 4096 // tw))
        rows = (n + cols - 1) // cols
        block = np.zeros((rows * th, cols * tw, 4), dtype=np.uint8)
        for k, tile in enumerate(tiles):
            small = tile if lev == 0 else cv2.resize(tile, (tc, ts), interpolation=cv2.INTER_AREA)
            r, c = divmod(k, cols)
            block[r * th : (r + 1) * th, c * tw : (c + 1) * tw] = cv2.copyMakeBorder(
                small, _PAD, _PAD, _PAD, _PAD, cv2.BORDER_REPLICATE
            )
            geom[lev, k] = (c * tw + _PAD, y_off + r * th + _PAD, tc, ts)
        blocks.append(block)
        y_off += block.shape[0]
        width = max(width, block.shape[1])
    atlas = np.zeros((y_off, width, 4), dtype=np.uint8)
    y = 0
    for block in blocks:
        atlas[y : y + block.shape[0], : block.shape[1]] = block
        y += block.shape[0]
    return atlas, geom


def blade_texture(
    rng: np.random.Generator, stage: Stage, finish: str, defects: list[Defect]
) -> np.ndarray:
    """One blade's (TILE_SPAN, TILE_CHORD, 4) uint8 texture: BGR albedo and gloss.

    Rows run tip (0) to hub, columns leading (0) to trailing edge. Machining marks are fine
    chordwise streaks, discolouration is low-frequency noise, defects are painted at their
    ground-truth (span, chord) with their size in mm.
    """
    hh, ww = TILE_SPAN, TILE_CHORD
    streak = cv2.GaussianBlur(
        rng.normal(0.0, 1.0, size=(hh, ww)).astype(np.float32), (0, 0), sigmaX=7.0, sigmaY=0.6
    )
    streak = streak / (streak.std() + 1e-6)  # not /=: cv2's MatLike may be an int array
    grain = cv2.GaussianBlur(
        rng.normal(0.0, 1.0, size=(hh, ww)).astype(np.float32), (0, 0), sigmaX=0.6
    )
    grain = (grain / (grain.std() + 1e-6))[..., None]
    low = cv2.resize(
        rng.normal(0.0, 1.0, size=(8, 5)).astype(np.float32),
        (ww, hh),
        interpolation=cv2.INTER_CUBIC,
    )
    low2 = cv2.resize(
        rng.normal(0.0, 1.0, size=(20, 12)).astype(np.float32),
        (ww, hh),
        interpolation=cv2.INTER_CUBIC,
    )
    if finish == "nickel":
        base = np.array([0.40, 0.50, 0.62], dtype=np.float32)  # warm, oxidised
        temper_blue = np.array([0.62, 0.38, 0.30], dtype=np.float32)
        temper_bronze = np.array([0.22, 0.42, 0.62], dtype=np.float32)
        heat = np.clip(low, 0.0, None)[..., None] * 0.2
        cold = np.clip(-low, 0.0, None)[..., None] * 0.2
        col = base * (1 - heat - cold) + temper_blue * heat + temper_bronze * cold
        col = col * (1.0 + 0.08 * low2[..., None]) * (1.0 + 0.05 * streak[..., None])
        col *= 1.0 + 0.06 * grain
        gloss = 0.35 + 0.12 * streak + 0.1 * low2
    else:
        base = np.array([0.62, 0.61, 0.58], dtype=np.float32)  # titanium grey
        col = np.broadcast_to(base, (hh, ww, 3)).copy()
        col *= (1.0 + 0.07 * low[..., None] + 0.05 * low2[..., None]) * (
            1.0 + 0.09 * streak[..., None] + 0.05 * grain
        )
        col[..., 1:] *= (1.0 + 0.03 * low[..., None]).astype(np.float32)  # faint straw tint
        gloss = 0.75 + 0.2 * streak + 0.08 * low
    col *= np.float32(rng.uniform(0.94, 1.06))
    # Leading edge polished by erosion, tip darkened by rub.
    edge = np.exp(-np.arange(ww, dtype=np.float32) / 3.0)[None, :, None]
    col = col * (1.0 + 0.15 * edge)
    tip = np.exp(-np.arange(hh, dtype=np.float32) / 4.0)[:, None, None]
    col = col * (1.0 - 0.35 * tip)
    gloss = np.broadcast_to(gloss, (hh, ww)).astype(np.float32).copy()
    col = np.ascontiguousarray(col, dtype=np.float32)
    for dfx in defects:
        _paint_defect(col, gloss, dfx, stage, finish, rng)
    out = np.empty((hh, ww, 4), dtype=np.uint8)
    out[..., :3] = np.clip(np.clip(col, 0.0, 1.0) ** (1 / 2.2) * 255.0, 0, 255).astype(np.uint8)
    out[..., 3] = np.clip(gloss * 255.0, 0, 255).astype(np.uint8)
    return out


def defect_pixel(dfx: Defect) -> tuple[float, float]:
    """(column, row) of a defect's centre in its blade tile."""
    return dfx.chord * (TILE_CHORD - 1), (1.0 - dfx.span) * (TILE_SPAN - 1)


def _paint_defect(
    col: np.ndarray,
    gloss: np.ndarray,
    dfx: Defect,
    st: Stage,
    finish: str,
    rng: np.random.Generator,
) -> None:
    sx = TILE_CHORD / st.chord_mm  # px per mm along the chord
    sy = TILE_SPAN / st.span_mm  # px per mm along the span
    cx, cy = defect_pixel(dfx)
    ax, ay = max(1.0, dfx.size_mm * sx), max(1.0, dfx.size_mm * sy)
    yy, xx = np.mgrid[0 : col.shape[0], 0 : col.shape[1]].astype(np.float32)
    r2 = ((xx - cx) / ax) ** 2 + ((yy - cy) / ay) ** 2
    if dfx.kind == "nick":
        # Missing material: a notch that looks straight through to the dark engine behind.
        inside = r2 <= 1.0
        rim = (r2 > 1.0) & (r2 <= 1.6)
        col[inside] = 0.02
        gloss[inside] = 0.0
        col[rim] *= 1.35
        gloss[rim] = 1.0
    elif dfx.kind == "crack":
        mask = np.zeros(col.shape[:2], dtype=np.uint8)
        direction = 1.0 if dfx.chord < 0.5 else -1.0
        length_px = dfx.size_mm * sx
        pts = [(cx, cy)]
        ang = rng.uniform(-0.5, 0.5)
        steps = max(4, int(length_px / 3))
        for _ in range(steps):
            ang += rng.normal(0.0, 0.35)
            x, y = pts[-1]
            pts.append((x + direction * 3 * math.cos(ang), y + 3 * math.sin(ang)))
        poly = np.rint(np.array(pts) * 4).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(mask, [poly], False, 255, thickness=1, lineType=cv2.LINE_AA, shift=2)
        m = mask.astype(np.float32)[..., None] / 255.0
        col *= 1.0 - 0.9 * m
        gloss *= 1.0 - m[..., 0]
    elif dfx.kind == "burn":
        w = np.exp(-r2 * 1.5)[..., None]
        core = np.array([0.05, 0.07, 0.09], dtype=np.float32)
        halo = np.array([0.12, 0.25, 0.45], dtype=np.float32)
        hw = np.exp(-r2 * 0.35)[..., None]
        col[:] = col * (1 - hw) + halo * hw
        col[:] = col * (1 - w) + core * w
        gloss *= 1.0 - 0.9 * hw[..., 0]
    else:  # coating loss: irregular patch of exposed substrate with a dark outline
        rough = cv2.resize(
            rng.normal(0.0, 1.0, size=(6, 6)).astype(np.float32),
            (col.shape[1], col.shape[0]),
            interpolation=cv2.INTER_CUBIC,
        )
        inside = r2 <= 1.0 + 0.35 * rough
        ring = (r2 <= 1.25 + 0.35 * rough) & ~inside
        exposed = (
            np.array([0.34, 0.37, 0.40], dtype=np.float32)
            if finish == "nickel"
            else np.array([0.85, 0.84, 0.80], dtype=np.float32)
        )
        col[inside] = exposed
        gloss[inside] = 0.9 if finish != "nickel" else 0.6
        col[ring] *= 0.5
