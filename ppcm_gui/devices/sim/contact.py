"""External loads on the simulated backbone: gravity sag and contact with the engine.

Both act on points of the backbone (``backbone.py``): gravity on the disk centres carrying the
lumped section masses, contact on closely spaced samples with the tube radius around each. They
enter the plant's energy minimum as

    E_g = - sum_j m_j g . p_j                               (g: gravity vector, m/s^2)
    E_c = k/2 sum_(i, object) max(0, r - d_i)^2             (d_i: distance to that object)

with exact gradients ``J_j^T`` (m_j g) and ``k (d - r) J_i^T n_i`` (``n_i`` the unit gradient of
the distance, ``J`` the complex-step Jacobian of the points), and the Gauss-Newton Hessian
``k J_i^T n_i n_i^T J_i`` of the penalty (gravity's Hessian is left out: it is small and the
line search absorbs it). A stiff penalty, not a hard constraint: at contact force F the tube
sinks F/k into the metal; the stiffness is the scene's ``sim.contact_stiffness_n_per_mm``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ppcm_gui.devices.sim.backbone import Backbone
from ppcm_gui.devices.sim.geometry import N_SECTIONS, PlantGeometry
from ppcm_gui.engine.clearance import KINDS, Nearest, contact_arrays, nearest

_AXIAL_FD_MM = 1e-4  # central difference of the contact energy in the section lengths


@dataclass(frozen=True, slots=True)
class SimContact:
    """One ground-truth contact: a backbone sample touching one object."""

    point_index: int  # into the backbone samples
    section: int  # 0 proximal, 1 middle, 2 distal
    kind: str  # "blade", "casing", "hub"
    stage: int | None
    blade: int | None
    depth_mm: float  # penetration of the tube surface into the object (> 0)
    force_n: float  # penalty force k * depth
    point: np.ndarray  # (3,) sample point on the backbone, base frame
    surface_point: np.ndarray  # (3,) nearest object point, base frame

    def as_dict(self) -> dict[str, Any]:
        """Plain values for telemetry and pipes."""
        return {
            "section": self.section,
            "kind": self.kind,
            "stage": self.stage,
            "blade": self.blade,
            "depth_mm": self.depth_mm,
            "force_n": self.force_n,
            "point": [float(x) for x in self.point],
            "surface_point": [float(x) for x in self.surface_point],
        }


class ExternalLoads:
    """Gravity and scene contact as energy terms of the curvature vector u at lengths s."""

    def __init__(
        self,
        geom: PlantGeometry,
        disk_mass_kg: np.ndarray,
        gravity_m_s2: np.ndarray,
        scene: Any | None = None,
        *,
        radius_mm: float = 4.0,
        stiffness_n_per_mm: float = 200.0,
    ) -> None:
        self.backbone = Backbone(geom)
        bb = self.backbone
        self.mass = np.asarray(disk_mass_kg, dtype=float)[bb.disk_section]  # (D,)
        self.gravity = np.asarray(gravity_m_s2, dtype=float).reshape(3)
        self.scene = scene
        self.radius = float(radius_mm)
        self.k = float(stiffness_n_per_mm)
        self._weight = self.mass[:, None] * self.gravity[None, :]  # (D, 3) force [N]
        self._has_gravity = bool(np.any(self.gravity != 0.0))

    @property
    def active(self) -> bool:
        return self._has_gravity or self.scene is not None

    def energy(self, u: np.ndarray, s: np.ndarray) -> float:
        if not self.active:
            return 0.0
        p = self.backbone.points(u, s)
        return self._gravity_energy(p) + self._contact_energy(p)

    def gravity_energy(self, u: np.ndarray, s: np.ndarray) -> float:
        return self._gravity_energy(self.backbone.points(u, s)) if self._has_gravity else 0.0

    def _gravity_energy(self, p: np.ndarray) -> float:
        if not self._has_gravity:
            return 0.0
        return -float(np.sum(self._weight * p[self.backbone.disk_index]))

    def _contact_energy(self, p: np.ndarray) -> float:
        if self.scene is None:
            return 0.0
        ca = contact_arrays(self.scene, p, self.radius)
        pen = np.minimum(ca.gap_mm, 0.0)
        return 0.5 * self.k * float(pen @ pen)

    def evaluate(self, u: np.ndarray, s: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """(energy, gradient (6,), Gauss-Newton Hessian (6, 6)) of gravity + contact."""
        n6 = 2 * N_SECTIONS
        if not self.active:
            return 0.0, np.zeros(n6), np.zeros((n6, n6))
        p, J = self.backbone.points_and_jacobian(u, s)
        energy = self._gravity_energy(p)
        grad = np.zeros(n6)
        hess = np.zeros((n6, n6))
        if self._has_gravity:
            grad -= np.einsum("dj,djl->l", self._weight, J[self.backbone.disk_index])
        if self.scene is not None:
            ca = contact_arrays(self.scene, p, self.radius, with_normals=True)
            hit = ca.gap_mm < 0.0
            if hit.any():
                gap = ca.gap_mm[hit]
                assert ca.normal is not None
                jn = np.einsum("kj,kjl->kl", ca.normal[hit], J[ca.point_index[hit]])  # (K, 6)
                energy += 0.5 * self.k * float(gap @ gap)
                grad += self.k * (gap @ jn)
                hess += self.k * (jn.T @ jn)
        return energy, grad, hess

    def contact_axial_forces(self, u: np.ndarray, s: np.ndarray) -> np.ndarray:
        """dE_c/ds_k at fixed u [N]: the metal's push back along each section (central
        differences; only computed while something touches)."""
        out = np.zeros(N_SECTIONS)
        if self.scene is None:
            return out
        s = np.asarray(s, dtype=float)
        if self._contact_energy(self.backbone.points(u, s)) == 0.0:
            return out
        for k in range(N_SECTIONS):
            ds = np.zeros(N_SECTIONS)
            ds[k] = _AXIAL_FD_MM
            e_p = self._contact_energy(self.backbone.points(u, s + ds))
            e_m = self._contact_energy(self.backbone.points(u, s - ds))
            out[k] = (e_p - e_m) / (2.0 * _AXIAL_FD_MM)
        return out

    def contacts(self, u: np.ndarray, s: np.ndarray) -> list[SimContact]:
        """Every penetrating (sample, object) pair, deepest first."""
        if self.scene is None:
            return []
        p = self.backbone.points(u, s)
        ca = contact_arrays(self.scene, p, self.radius)
        sec = self.backbone.section_of_point
        out = []
        for j in np.flatnonzero(ca.gap_mm < 0.0):
            i = int(ca.point_index[j])
            depth = -float(ca.gap_mm[j])
            out.append(
                SimContact(
                    i,
                    int(sec[i]),
                    KINDS[int(ca.kind[j])],
                    None if ca.stage[j] < 0 else int(ca.stage[j]),
                    None if ca.blade[j] < 0 else int(ca.blade[j]),
                    depth,
                    self.k * depth,
                    p[i].copy(),
                    ca.surface_point[j].copy(),
                )
            )
        out.sort(key=lambda c: -c.depth_mm)
        return out

    def clearance(self, u: np.ndarray, s: np.ndarray) -> Nearest | None:
        """The true minimum clearance of the tube to the scene (None without a scene)."""
        if self.scene is None:
            return None
        return nearest(self.scene, self.backbone.points(u, s), self.radius)
