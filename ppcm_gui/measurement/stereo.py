"""Stereo from the robot's own motion: mark in view A, find along the epipolar curve in view B,
triangulate, with the uncertainty of every step carried along (``uncertainty.py``).

View A is taken at camera pose ``pose_a``; the tip then moves by a small known baseline to the
commanded camera pose ``pose_b`` and view B is taken. A marked pixel in A is a ray; its points
at depths ``depth_range_mm`` project into B on a curve (the fisheye bends epipolar lines). The
search compares a patch around the mark with patches along that curve (normalised
cross-correlation, one ``cv2.remap`` for all candidates), then refines in 2-D around the best
(``cv2.matchTemplate`` + parabola fits: sub-pixel). The curve is computed from the *measured*
poses, so a motion error moves the true match off it: the search covers a band around the
curve whose half-width is ``BAND_K`` sigma of the motion error's predicted image displacement
across the curve at each candidate depth (``band_sigma_px``), capped at ``BAND_MAX_PX``.
Rays are triangulated by the midpoint method in the camera-A frame; ``measure.PointSet`` does
so with view B at the pose corrected by the joint estimate of the motion error (``joint.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ppcm_gui.core.camera_model import FisheyeCamera, pose_inverse, rotation_vector_matrix

PATCH = 21  # px, odd
FLOOR_PX = 0.7  # matching floor per axis: appearance change between the views (docs/measurement.md)
AMBIGUOUS = 0.9  # second-best NCC above this fraction of the best (far from it): ambiguous
BAND_K = 3.0  # band half-width in sigma of the motion's displacement across the curve
BAND_SLACK_PX = 1.5  # plus the matcher's own localisation error
BAND_MAX_PX = 25.0  # cap: a wider band only finds more wrong places (the model is then wrong)


def gray32(img: np.ndarray) -> np.ndarray:
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    return img.astype(np.float32)


@dataclass(frozen=True)
class StereoPair:
    """Two views and what the robot says about them (everything a re-measurement needs)."""

    image_a: np.ndarray
    image_b: np.ndarray
    pose_a: np.ndarray  # camera A in the base frame
    pose_b: np.ndarray  # camera B in the base frame as commanded
    camera: FisheyeCamera
    motion_cov: np.ndarray  # 6x6, see uncertainty.MotionErrorModel
    noise_dn: float = 2.0

    @property
    def relative(self) -> np.ndarray:
        """Commanded camera-B pose in the camera-A frame."""
        rel: np.ndarray = pose_inverse(np.asarray(self.pose_a, float)) @ np.asarray(
            self.pose_b, float
        )
        return rel

    @property
    def baseline_mm(self) -> float:
        return float(np.linalg.norm(self.relative[:3, 3]))


@dataclass(frozen=True)
class Match:
    uv_b: np.ndarray  # (2,) pixel in B
    score: float  # NCC of the refined match
    cov_px: np.ndarray  # 2x2 localisation covariance (px^2)
    ambiguous: bool
    found: bool
    offset_px: float = 0.0  # distance of the match from the epipolar curve of the measured poses
    band_sigma_px: float = float("nan")  # predicted 1-sigma of that distance (motion error)
    rivals: tuple[tuple[float, float], ...] = ()  # centres of the separate in-band rivals
    lr_ok: bool = True  # False: the left-right check failed (ambiguous for that reason)

    @property
    def ok(self) -> bool:
        return self.found and not self.ambiguous and self.score > 0.6


def perturbed_relative(rel: np.ndarray, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) of camera B in A after a motion error ``delta`` (dt mm, rotation vector rad)."""
    r = rotation_vector_matrix(delta[3:6]) @ rel[:3, :3]
    return r, rel[:3, 3] + delta[:3]


def triangulate(da: np.ndarray, ob: np.ndarray, db: np.ndarray) -> np.ndarray:
    """Midpoint of the shortest segment between rays (0, da) and (ob, db) (N, 3 each)."""
    w0 = -ob
    a = np.einsum("ij,ij->i", da, da)
    b = np.einsum("ij,ij->i", da, db)
    c = np.einsum("ij,ij->i", db, db)
    d = np.einsum("ij,ij->i", da, w0)
    e = np.einsum("ij,ij->i", db, w0)
    den = np.maximum(a * c - b * b, 1e-15)
    s = (b * e - c * d) / den
    t = (a * e - b * d) / den
    mid: np.ndarray = 0.5 * (s[:, None] * da + ob + t[:, None] * db)
    return mid


def points_from(camera: FisheyeCamera, rel: np.ndarray, theta: np.ndarray, n: int) -> np.ndarray:
    """Triangulated points (n, 3), camera-A frame, from the parameter vector
    ``[motion error (6), uv_a (2n), uv_b (2n)]`` (the vector the uncertainty is propagated on)."""
    r, t = perturbed_relative(rel, theta[:6])
    uva = theta[6 : 6 + 2 * n].reshape(n, 2)
    uvb = theta[6 + 2 * n : 6 + 4 * n].reshape(n, 2)
    da = camera.unproject(uva)
    db = camera.unproject(uvb) @ r.T
    return triangulate(da, np.broadcast_to(t, (n, 3)), db)


def _patches(img: np.ndarray, centres: np.ndarray, size: int) -> np.ndarray:
    """(n, size, size) bilinear patches centred on float pixel positions (one remap)."""
    off = np.arange(size, dtype=np.float32) - (size - 1) / 2
    mx = (centres[:, 0, None, None] + off[None, None, :]).astype(np.float32)
    my = (centres[:, 1, None, None] + off[None, :, None]).astype(np.float32)
    mx = np.broadcast_to(mx, (len(centres), size, size)).reshape(len(centres), -1)
    my = np.broadcast_to(my, (len(centres), size, size)).reshape(len(centres), -1)
    out = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(len(centres), size, size)


def _ncc(template: np.ndarray, cands: np.ndarray) -> np.ndarray:
    a = template - template.mean()
    a /= np.linalg.norm(a) + 1e-9
    b = cands - cands.mean(axis=(1, 2), keepdims=True)
    b /= np.linalg.norm(b.reshape(len(b), -1), axis=1)[:, None, None] + 1e-9
    score: np.ndarray = np.einsum("ij,nij->n", a, b)
    return score


def epipolar_curve(
    pair: StereoPair,
    uv_a: np.ndarray,
    depth_range_mm: tuple[float, float],
    step_px: float = 0.7,
    margin: int = PATCH,
) -> np.ndarray:
    """Pixels in B (m, 2) of the A-ray's points over the depth range, about ``step_px`` apart."""
    return epipolar_samples(pair, uv_a, depth_range_mm, step_px, margin)[0]


def epipolar_samples(
    pair: StereoPair,
    uv_a: np.ndarray,
    depth_range_mm: tuple[float, float],
    step_px: float = 0.7,
    margin: int = PATCH,
) -> tuple[np.ndarray, np.ndarray]:
    """(pixels in B (m, 2), ray depths in A (m,)) of the epipolar curve, ``step_px`` apart."""
    cam = pair.camera
    rel = pair.relative
    d = cam.unproject(np.asarray(uv_a, float)[None])[0]
    t = np.geomspace(depth_range_mm[0], depth_range_mm[1], 4000)
    xb = (t[:, None] * d - rel[:3, 3]) @ rel[:3, :3]  # R^T (x - t)
    front = xb[:, 2] > 0.5
    uv = cam.project(xb[front])
    m = margin
    inside = (uv[:, 0] >= m) & (uv[:, 1] >= m) & (uv[:, 0] < cam.width - m)
    inside &= uv[:, 1] < cam.height - m
    uv = uv[inside]
    depth = t[front][inside]
    if len(uv) < 2:
        return uv, depth
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(uv, axis=0), axis=1))])
    s = np.arange(0.0, arc[-1], step_px)
    out = np.stack([np.interp(s, arc, uv[:, 0]), np.interp(s, arc, uv[:, 1])], 1)
    return out, np.interp(s, arc, depth)


def _cross(v: np.ndarray) -> np.ndarray:
    """(N, 3, 3) cross-product matrices [v]x."""
    z = np.zeros(len(v))
    return np.stack(
        [
            np.stack([z, -v[:, 2], v[:, 1]], 1),
            np.stack([v[:, 2], z, -v[:, 0]], 1),
            np.stack([-v[:, 1], v[:, 0], z], 1),
        ],
        1,
    )


def motion_pixel_jacobian(camera: FisheyeCamera, rel: np.ndarray, x_a: np.ndarray) -> np.ndarray:
    """d(pixel in B)/d(motion error) (N, 2, 6) of points ``x_a`` (N, 3, camera-A frame).

    The motion error is ``perturbed_relative``'s: B = (exp(dr) R, t + dt), so
    x_b = R^T exp(-dr) (x_a - t - dt) and, to first order, dx_b = -R^T dt + R^T [x_a - t]x dr.
    """
    r, t = rel[:3, :3], rel[:3, 3]
    v = np.atleast_2d(np.asarray(x_a, float)) - t
    xb = v @ r
    dxb = np.concatenate(
        [np.broadcast_to(-r.T, (len(v), 3, 3)), np.einsum("ij,njk->nik", r.T, _cross(v))], 2
    )
    jac: np.ndarray = np.einsum("nij,njk->nik", camera.project_jacobian(xb), dxb)
    return jac


def band_sigma_px(
    pair: StereoPair, uv_a: np.ndarray, curve: np.ndarray, depth: np.ndarray
) -> np.ndarray:
    """1-sigma displacement of the true match across the curve (m,) at each sample: the
    motion covariance projected through ``motion_pixel_jacobian`` onto the curve's normal."""
    if len(curve) < 2:
        return np.zeros(len(curve))
    d = pair.camera.unproject(np.asarray(uv_a, float)[None])[0]
    jac = motion_pixel_jacobian(pair.camera, pair.relative, depth[:, None] * d)
    tangent = np.gradient(curve, axis=0)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], 1)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True) + 1e-12
    jn = np.einsum("ni,nij->nj", normal, jac)
    var = np.einsum("nj,jk,nk->n", jn, np.asarray(pair.motion_cov, float), jn)
    sig: np.ndarray = np.sqrt(np.maximum(var, 0.0))
    return sig


def reversed_motion_cov(rel: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """The motion covariance of the reversed pair (A in the camera-B frame), first order:
    (R, t)^-1 perturbed is (exp(dr') R^T, -R^T t + dt') with dr' = -R^T dr,
    dt' = -R^T dt - R^T [t]x dr."""
    r, t = rel[:3, :3], rel[:3, 3]
    a = np.zeros((6, 6))
    a[:3, :3] = -r.T
    a[:3, 3:] = -r.T @ _cross(t[None])[0]
    a[3:, 3:] = -r.T
    out: np.ndarray = a @ np.asarray(cov, float) @ a.T
    return out


def find_match(
    pair: StereoPair,
    uv_a: np.ndarray,
    *,
    depth_range_mm: tuple[float, float] = (3.0, 200.0),
    patches: tuple[int, ...] = (31, 45, 61),
    back_range_mm: tuple[float, float] | None = None,
) -> Match:
    """The marked pixel's counterpart in B, with its localisation covariance.

    The smallest patch that gives an unambiguous, precise (< 0.35 px along the curve) match
    wins; weak texture gets a larger patch. A match must survive the left-right check: the
    search from B back into A lands within 1 px of the mark (over ``back_range_mm`` along the
    B-ray, default the whole 3-200 mm; a depth-windowed search restricts both).
    """
    ga, gb = gray32(pair.image_a), gray32(pair.image_b)
    uv_a = np.asarray(uv_a, float)
    best: Match | None = None
    for size in patches:
        m = _search(pair, ga, gb, uv_a, depth_range_mm, size)
        if m.found:
            back_range = back_range_mm or _reverse_range(pair, m)
            back = _search(_reverse(pair), gb, ga, m.uv_b, back_range, size)
            if not back.found or np.linalg.norm(back.uv_b - uv_a) > 1.0:
                m = Match(m.uv_b, m.score, m.cov_px, True, m.found, rivals=m.rivals, lr_ok=False)
        if best is None or (m.ok and (not best.ok or np.trace(m.cov_px) < np.trace(best.cov_px))):
            best = m
        if m.ok and np.sqrt(np.linalg.eigvalsh(m.cov_px).max()) < 0.35:
            break
    assert best is not None
    return best


def _reverse(pair: StereoPair) -> StereoPair:
    cov = reversed_motion_cov(pair.relative, pair.motion_cov)
    return StereoPair(
        pair.image_b, pair.image_a, pair.pose_b, pair.pose_a, pair.camera, cov, pair.noise_dn
    )


def _reverse_range(pair: StereoPair, m: Match) -> tuple[float, float]:
    return (3.0, 200.0)


def _search(
    pair: StereoPair,
    ga: np.ndarray,
    gb: np.ndarray,
    uv_a: np.ndarray,
    depth_range_mm: tuple[float, float],
    size: int,
) -> Match:
    """Best NCC in the band around the epipolar curve, sub-pixel by parabola fits.

    One ``cv2.matchTemplate`` over B (FFT), restricted to the band mask. Ambiguous when
    another separate peak (a local maximum more than 3 px away with a dip between, see
    ``_separate``) in the band reaches ``AMBIGUOUS`` of the best; not found when the best sits
    on the band's edge without being a peak of its own (the true match is farther off the
    curve than the band allows).
    """
    bad = Match(np.full(2, np.nan), 0.0, np.eye(2) * 1e6, True, False)
    curve, depth = epipolar_samples(pair, uv_a, depth_range_mm, margin=size)
    if len(curve) < 3:
        return bad
    tmpl = _patches(ga, uv_a[None], size)[0]
    if tmpl.std() < 1e-3:
        return bad
    sig = band_sigma_px(pair, uv_a, curve, depth)
    half_w = np.clip(BAND_K * sig + BAND_SLACK_PX, BAND_SLACK_PX, BAND_MAX_PX)
    res = cv2.matchTemplate(gb, tmpl, cv2.TM_CCOEFF_NORMED)
    h = size // 2
    mask = np.zeros(res.shape, np.uint8)
    for (u, v), w in zip(curve, half_w, strict=True):
        cv2.circle(mask, (round(u) - h, round(v) - h), int(np.ceil(w)), 1, -1)
    mask[[0, -1], :] = 0
    mask[:, [0, -1]] = 0
    inband = np.where(mask > 0, res, -np.inf)
    py, px = np.unravel_index(int(np.argmax(inband)), res.shape)
    best = float(res[py, px])
    if not np.isfinite(best):
        return bad
    peak = res >= cv2.dilate(res, np.ones((3, 3), np.uint8))
    centre_px = np.array([px + h, py + h], dtype=float)
    if not peak[py, px]:  # climbing out of the band: the match is outside it
        return Match(centre_px, best, np.eye(2) * 1e6, True, False)
    ys, xs = np.nonzero(peak & (mask > 0))
    rival = (np.hypot(xs - px, ys - py) > 3.0) & (res[ys, xs] > AMBIGUOUS * best)
    rivals = tuple(
        (float(x + h), float(y + h))
        for x, y in zip(xs[rival], ys[rival], strict=True)
        if np.hypot(x - px, y - py) > h or _separate(res, (int(px), int(py)), (int(x), int(y)))
    )
    ambiguous = bool(rivals)

    def vertex(m1: float, c0: float, p1: float) -> float:
        den = m1 - 2 * c0 + p1
        return 0.0 if den >= 0 else float(np.clip(0.5 * (m1 - p1) / den, -0.5, 0.5))

    dx = vertex(res[py, px - 1], res[py, px], res[py, px + 1])
    dy = vertex(res[py - 1, px], res[py, px], res[py + 1, px])
    uv_b = centre_px + np.array([dx, dy])
    k = int(np.argmin(np.linalg.norm(curve - uv_b, axis=1)))
    offset = float(np.linalg.norm(curve[k] - uv_b))
    cov = _localisation_cov(pair, tmpl, gb, uv_b)
    return Match(uv_b, best, cov, ambiguous, True, offset, float(sig[k]), rivals)


def _separate(res: np.ndarray, a: tuple[int, int], b: tuple[int, int]) -> bool:
    """Whether a rival peak ``b`` within half a patch of the best ``a`` is a separate lobe:
    the NCC dips on the straight line between them by more than ``1 - AMBIGUOUS`` of ``b``'s
    value. Local maxima along one short ridge are one lobe: their spread is in the match
    covariance (gradients across the ridge only), not an ambiguity. Rivals farther than half
    a patch are always separate (a long streak is an ambiguity)."""
    n = int(np.ceil(np.hypot(b[0] - a[0], b[1] - a[1]))) + 1
    xs = np.rint(np.linspace(a[0], b[0], n)).astype(int)
    ys = np.rint(np.linspace(a[1], b[1], n)).astype(int)
    return bool(res[ys, xs].min() < AMBIGUOUS * res[b[1], b[0]])


def _localisation_cov(
    pair: StereoPair, tmpl: np.ndarray, gb: np.ndarray, uv_b: np.ndarray
) -> np.ndarray:
    """Cramér-Rao covariance of a patch translation: 2 s^2 (sum g g^T)^-1, where s^2 is the
    larger of the sensor noise (plus quantisation) and the residual the match actually left
    (appearance change between the views counts as noise), plus a floor."""
    gx = cv2.Sobel(tmpl, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(tmpl, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    inner = (slice(1, -1), slice(1, -1))
    gx, gy = gx[inner], gy[inner]
    fisher = np.array([[np.sum(gx * gx), np.sum(gx * gy)], [np.sum(gx * gy), np.sum(gy * gy)]])
    got = _patches(gb, uv_b[None], tmpl.shape[0])[0]
    a = np.stack([tmpl.ravel(), np.ones(tmpl.size)], 1)
    coef, *_ = np.linalg.lstsq(a, got.ravel(), rcond=None)
    resid = got.ravel() - a @ coef
    s2 = max(pair.noise_dn**2 + 1.0 / 12.0, float(np.mean(resid**2)) / 2.0)
    # The residual is in B's brightness units: scale the gradients the same way.
    fisher *= coef[0] ** 2 if coef[0] > 0 else 1.0
    try:
        cov = 2.0 * s2 * np.linalg.inv(fisher + 1e-9 * np.eye(2))
    except np.linalg.LinAlgError:
        cov = np.eye(2) * 1e6
    return cov + FLOOR_PX**2 * np.eye(2)
