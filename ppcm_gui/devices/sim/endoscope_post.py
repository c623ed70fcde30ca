"""Image formation after shading: exposure, depth of field and seeded sensor noise.

Stateless functions of the shaded buffers, so the renderer can cache a frame before the noise
(the noise pattern is the only thing that changes while the probe is still).
"""

from __future__ import annotations

import cv2
import numpy as np


def expose(surf: np.ndarray, shade: np.ndarray) -> np.ndarray:
    """Stateless auto-gain on the bright end, display gamma, uint8.

    Albedo is stored display-encoded, so only the one-channel irradiance needs the
    gamma: (a_lin s)^(1/2.2) = a_disp s^(1/2.2).
    """
    lum = (surf[::8, ::8, :3].max(axis=2).astype(np.float32) * (1.0 / 255.0)) ** 2.2
    lum = (lum * shade[::8, ::8]).ravel()
    q = int(0.985 * (lum.size - 1))
    p = float(np.partition(lum, q)[q])
    gain = float(np.clip(0.85 / max(p, 1e-9), 0.01, 4.0))
    sg = cv2.pow(cv2.multiply(shade, gain), 1.0 / 2.2)
    out = cv2.multiply(surf, cv2.merge([sg, sg, sg, sg]), dtype=cv2.CV_8U)
    return cv2.cvtColor(out, cv2.COLOR_BGRA2BGR)


def depth_of_field(
    img: np.ndarray,
    depth: np.ndarray,
    focus_range_mm: tuple[float, float],
    scale: float,
) -> np.ndarray:
    """Blend the sharp frame with a blurred one whose strength follows the depth.

    Everything blurred is made at half resolution (pyrDown already blurs by ~1 px): there
    the medium and strong blur are mixed by the blur map, then one upsample and one blend
    with the sharp frame.
    """
    near, far = focus_range_mm
    h, w = img.shape[:2]
    lw, lh = (w + 1) // 2, (h + 1) // 2  # what cv2.pyrDown makes
    d = cv2.resize(depth, (lw, lh), interpolation=cv2.INTER_NEAREST)
    # Sigma in output px: 8 px at 200 mm (80 mm beyond a 120 mm far limit), 6 px at 0 mm.
    k_far = scale * 8.0 / (2.0 / 3.0 * far)
    k_near = scale * 6.0 / near
    sig = np.maximum(np.maximum((d - far) * k_far, (near - d) * k_near), 0.0)
    if float(sig.max()) <= 0.05:
        return img
    # Erode first: an in-focus edge in front of a blurred background must stay sharp.
    sig = cv2.blur(cv2.erode(np.minimum(sig, 8.0), np.ones((5, 5), np.uint8)), (3, 3))
    s1, s2 = 1.2, 3.8  # internal-px sigma of the two blurred layers
    small = cv2.pyrDown(img)
    w2 = np.clip((sig - s1) * (1.0 / (s2 - s1)), 0.0, 1.0)
    blurred = cv2.blendLinear(small, cv2.GaussianBlur(small, (0, 0), 1.8), 1.0 - w2, w2)
    size = (w, h)
    blurred = cv2.resize(blurred, size, interpolation=cv2.INTER_LINEAR)
    w1 = cv2.resize(np.clip(sig * (1.0 / s1), 0.0, 1.0), size, interpolation=cv2.INTER_LINEAR)
    return cv2.blendLinear(img, blurred, 1.0 - w1, w1)


def make_noise(seed: int, sigma: float, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Two saturating uint8 planes (positive, negative) of seeded Gaussian read noise."""
    rng = np.random.default_rng([seed, 0x0015E])
    shape = (height + 64, width + 64, 3)
    n = np.rint(rng.normal(0.0, sigma, size=shape)).astype(np.int16)
    pos = np.clip(n, 0, 255).astype(np.uint8)
    neg = np.clip(-n, 0, 255).astype(np.uint8)
    return pos, neg


def add_noise(
    img: np.ndarray, index: int, seed: int, sigma: float, noise: tuple[np.ndarray, np.ndarray]
) -> np.ndarray:
    if sigma <= 0:
        return img.copy()  # never hand out the cached frame itself
    rng = np.random.default_rng([seed, index & 0x7FFFFFFF])
    ox1, oy1, ox2, oy2 = (int(v) for v in rng.integers(0, 64, size=4))
    pos, neg = noise
    hh, ww = img.shape[:2]
    out = cv2.add(img, pos[oy1 : oy1 + hh, ox1 : ox1 + ww])
    return cv2.subtract(out, neg[oy2 : oy2 + hh, ox2 : ox2 + ww])
