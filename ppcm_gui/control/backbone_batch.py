"""Backbone points: the in-plane formula of a section, and many configurations at once.

``planar_backbone`` is the one in-plane formula (``ManipulatorModel.backbone_points`` uses it
for one configuration). The clearance guard differentiates a few backbone points near metal by
finite differences in all nine configuration parameters; one full ``backbone_points`` per
perturbation cost ~90 % of an evaluation (about 1 ms each on a loaded 2-core host), so
``points_at_many`` broadcasts the same formulas (and ``_section_transform``'s) over a batch of
configurations, evaluated only at the requested points.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from ppcm_gui.control.kinematics import ManipulatorModel


def points_at_many(
    model: ManipulatorModel, Cs: np.ndarray, section: np.ndarray, fraction: np.ndarray
) -> np.ndarray:
    """(B, m, 3) backbone points of B configurations at the arc-length ``fraction`` (0 base
    .. 1 tip) of ``section`` (m each), all at once: what ``model.backbone_points`` gives at
    those places, for the clearance guard's finite-difference Jacobians of the few points
    near metal (one vectorised pass instead of one full backbone per perturbation).
    ``Cs[0]`` is checked like any configuration; the others are meant to be small
    perturbations of it and are not."""
    Cs = np.asarray(Cs, dtype=float)
    if Cs.ndim != 3 or Cs.shape[1:] != (3, 3):
        raise ValueError(f"Cs has shape {Cs.shape}, expected (B, 3, 3)")
    model._rows(Cs[0])
    section = np.asarray(section, dtype=int)
    fraction = np.asarray(fraction, dtype=float)
    B = Cs.shape[0]
    out = np.empty((B, len(section), 3))
    base = np.broadcast_to(np.eye(4), (B, 4, 4))
    last = int(section.max()) if len(section) else -1
    for k in range(last + 1):
        kappa, phi, s = Cs[:, k, 0], Cs[:, k, 1], Cs[:, k, 2]
        n, _, h, nh = model._geo[k]
        a = (s - nh) / n
        beta = kappa * a
        m = section == k
        if m.any():
            cp, sp = np.cos(phi)[:, None], np.sin(phi)[:, None]
            r, z = planar_backbone(n, h, a[:, None], kappa[:, None], s[:, None], fraction[m])
            local = np.stack([r * cp, r * sp, z], axis=2)  # (B, m_k, 3)
            out[:, m] = np.einsum("bij,bmj->bmi", base[:, :3, :3], local) + base[:, None, :3, 3]
        if k < last:
            theta = n * beta
            c_seg = h * np.cos(0.5 * beta) + a * np.sinc(0.5 * beta / math.pi)
            rho = n * c_seg * np.sinc(0.5 * theta / math.pi) / np.sinc(0.5 * beta / math.pi)
            rr, zz = rho * np.sin(0.5 * theta), rho * np.cos(0.5 * theta)
            cp, sp, cs, ss = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
            T = np.zeros((B, 4, 4))
            T[:, 0, 0], T[:, 0, 1], T[:, 0, 2] = (
                cp * cp * cs + sp * sp,
                cp * sp * (cs - 1),
                cp * ss,
            )
            T[:, 1, 0], T[:, 1, 1], T[:, 1, 2] = (
                cp * sp * (cs - 1),
                sp * sp * cs + cp * cp,
                sp * ss,
            )
            T[:, 2, 0], T[:, 2, 1], T[:, 2, 2] = -cp * ss, -sp * ss, cs
            T[:, 0, 3], T[:, 1, 3], T[:, 2, 3], T[:, 3, 3] = rr * cp, rr * sp, zz, 1.0
            base = base @ T
    return out


def planar_backbone(
    n: int, h: float, a: Any, kappa: Any, s: Any, fractions: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """In-plane (r, z) of a section's backbone at arc lengths ``fractions * s``: per segment
    straight h/2, arc a, straight h/2 (disk centres on the chord circle). ``a``, ``kappa``, ``s``
    are floats, or (B, 1) columns for B configurations at once (``control/backbone_batch``)."""
    sigma = fractions * s
    seg = np.minimum(np.floor(sigma / (h + a)), n - 1)
    local = sigma - seg * (h + a)
    s1 = np.clip(local, 0.0, 0.5 * h)
    s2 = np.minimum(np.maximum(local - 0.5 * h, 0.0), a)
    s3 = np.clip(local - 0.5 * h - a, 0.0, 0.5 * h)
    beta = kappa * a
    sinc_half = np.sinc(0.5 * beta / math.pi)
    c_seg = h * np.cos(0.5 * beta) + a * sinc_half
    half = 0.5 * seg * beta
    rho = seg * c_seg * np.sinc(half / math.pi) / sinc_half
    start = seg * beta
    chord = s2 * np.sinc(0.5 * kappa * s2 / math.pi)
    ang2, ang3 = start + 0.5 * kappa * s2, start + kappa * s2
    r = rho * np.sin(half) + s1 * np.sin(start) + chord * np.sin(ang2) + s3 * np.sin(ang3)
    z = rho * np.cos(half) + s1 * np.cos(start) + chord * np.cos(ang2) + s3 * np.cos(ang3)
    return r, z
