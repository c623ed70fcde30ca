"""External loads on the simulated backbone: gravity sag and contact with the engine.

Both act on points of the backbone (``backbone.py``): gravity on the disk centres carrying the
lumped section masses, contact on closely spaced samples with the tube radius around each. They
enter the plant's energy minimum as

    E_g = - sum_j m_j g . p_j                               (g: gravity vector, m/s^2)
    E_c = k/2 sum_(i, object) max(0, r - d_i)^2             (d_i: distance to that object)

with exact gradients ``J_j^T`` (m_j g) and ``k (d - r) J_i^T n_i`` (``n_i`` the unit gradient of
the distance, ``J`` the closed-form Jacobian of the points, ``frames.py``), and the Gauss-Newton
Hessian ``k J_i^T n_i n_i^T J_i`` of the penalty (gravity's Hessian is left out: it is small and the
line search absorbs it). A stiff penalty, not a hard constraint: at contact force F the tube
sinks F/k into the metal; the stiffness is the scene's ``sim.contact_stiffness_n_per_mm``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ppcm_gui.devices.sim.backbone import Backbone
from ppcm_gui.devices.sim.frames import ChainState, SegmentChain
from ppcm_gui.devices.sim.geometry import N_SECTIONS, PlantGeometry
from ppcm_gui.devices.sim.sections import SectionChain, SectionState
from ppcm_gui.engine.clearance import (
    KINDS,
    ContactArrays,
    Nearest,
    contact_arrays,
    nearest,
)
from ppcm_gui.engine.contact_small import small_pairs

_AXIAL_FD_MM = 1e-4  # central difference of the contact energy in the section lengths
# broad phase: exact per-sample gaps up to the cut-off at each sample's reference state.
# _PAD_MM covers the casing distance not being exactly 1-Lipschitz where its port-bore pieces
# meet (a sample counts as a candidate _PAD_MM before the bound says it could touch).
_REF_CUTOFF_MM = 6.0
_PAD_MM = 0.05
# with mixed reference lengths (after push-pull), this many calls at unchanged lengths
# trigger one exact query of every sample, which brings the bound back to its fast path
_REBASE_AFTER = 25

# up to this many samples take the scalar per-section path (sections.py) for their points
# and Jacobians; more (the first query of all 231, a deep press) the vectorised segment chain
_SCALAR_SAMPLES = 32  # as contact_small.SMALL_MAX

# (sample indices, arrays) of the penetrating (sample, object) pairs, with normals; None if none
_Found = tuple[np.ndarray, ContactArrays] | None
# the frames of one evaluation: per section (the plant's path) or per segment (the reference)
_Frames = SectionState | ChainState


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


def _equal(a: np.ndarray, b: np.ndarray) -> bool:
    """``np.array_equal`` of two length-3 vectors, a few times faster."""
    same: bool = a.tolist() == b.tolist()
    return same


def _penalty(k: float, found: _Found) -> float:
    """k/2 sum of the squared penetrations of the pairs found."""
    if found is None:
        return 0.0
    pen = np.minimum(found[1].gap_mm, 0.0)
    return 0.5 * k * float(pen @ pen)


class ExternalLoads:
    """Gravity and scene contact as energy terms of the curvature vector u at lengths s.

    Gravity and the few samples the broad phase keeps come from the three section transforms
    (``sections.SectionChain``, scalar math), all samples at once from ``frames.SegmentChain``
    (closed form, vectorised; :class:`ReferenceExternalLoads` uses it throughout). A broad phase
    keeps the contact query to the samples that can touch: every sample's exact gap (capped at
    ``_REF_CUTOFF_MM``) is stored at a reference shape, and between references each sample can
    have moved at most ``sigma_i Theta + sum |ds|`` (``sigma_i`` its path length from the base,
    ``Theta`` the bound on the change of the tangent's rotation, see :meth:`_moved_bound`), so
    a sample whose reference gap exceeds that bound cannot touch and contributes exactly 0.
    """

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
        self.chain = SegmentChain(self.backbone)
        self.sections = SectionChain(self.backbone)
        bb = self.backbone
        # the mass of one disk, per section, and of every disk
        self._mass3 = np.asarray(disk_mass_kg, dtype=float).reshape(N_SECTIONS)
        self.mass = self._mass3[bb.disk_section]
        self.gravity = np.asarray(gravity_m_s2, dtype=float).reshape(3)
        self.scene = scene
        self.radius = float(radius_mm)
        self.k = float(stiffness_n_per_mm)
        self._weight = self.mass[:, None] * self.gravity[None, :]  # (D, 3) force [N]
        self._has_gravity = bool(np.any(self.gravity != 0.0))
        self._n_seg = geom.n_segments.astype(float)
        self._geom = geom
        # broad phase: per-sample reference state (u, s) and exact gap there (capped)
        self._ref_u = np.zeros((0, 2 * N_SECTIONS))
        self._ref_s = np.zeros((0, N_SECTIONS))
        self._ref_gap: np.ndarray | None = None
        self._rows = np.arange(self.backbone.size)
        self._sec = self.backbone.section_of_point
        self.refreshes = 0  # samples whose exact gap was computed (for the benchmarks)
        # the bound's fast path: while every reference has the same section lengths (no
        # push-pull since the last full refresh) it is sum_k W_ik |u_k - u_ref,ik|
        self._ref_s_common: np.ndarray | None = None
        self._weights: np.ndarray | None = None  # (N, 3) W at _ref_s_common
        self._last_s = np.zeros(N_SECTIONS)
        self._steady = 0  # calls at unchanged lengths while the references are mixed
        # the last (u, s) whose energy was computed: its frames and penetrating pairs, so the
        # gradient at an accepted line-search point costs no second query
        self._memo: tuple[bytes, _Frames, _Found] | None = None

    @property
    def active(self) -> bool:
        return self._has_gravity or self.scene is not None

    def points(self, u: np.ndarray, s: np.ndarray) -> np.ndarray:
        """(N, 3) backbone samples (closed form; ``backbone.Backbone.points`` is the reference)."""
        return self.chain.points(self.chain.state(u, s, jacobian=False))

    def energy(self, u: np.ndarray, s: np.ndarray) -> float:
        if not self.active:
            return 0.0
        u = np.asarray(u, dtype=float)
        s = np.asarray(s, dtype=float)
        st = self._frames(u, s)
        found = self._contact_arrays(u, s, st)
        self._memo = (u.tobytes() + s.tobytes(), st, found)
        return self._gravity_energy(st) + _penalty(self.k, found)

    def gravity_energy(self, u: np.ndarray, s: np.ndarray) -> float:
        if not self._has_gravity:
            return 0.0
        return self._gravity_energy(self._frames(u, s))

    # -- the frames and what is computed from them (overridden by the reference) -------------
    def _frames(self, u: np.ndarray, s: np.ndarray) -> _Frames:
        return self.sections.state(u, s)

    def _gravity_energy(self, st: _Frames) -> float:
        if not self._has_gravity:
            return 0.0
        assert isinstance(st, SectionState)
        return -self.sections.gravity_potential(st, self._mass3, self.gravity)

    def _gravity_gradient(self, st: _Frames) -> np.ndarray:
        """(6,) d/du of sum_j m_j g . p_j."""
        assert isinstance(st, SectionState)
        return self.sections.gravity_gradient(st, self._mass3, self.gravity)

    def _sample_points(
        self, u: np.ndarray, s: np.ndarray, st: _Frames, idx: np.ndarray
    ) -> np.ndarray:
        """(K, 3) the samples idx: scalar per sample for a few, else all frames at once."""
        if idx.size <= _SCALAR_SAMPLES and isinstance(st, SectionState):
            return self.sections.points(st, idx)
        chain_st = st if isinstance(st, ChainState) else self.chain.state(u, s, jacobian=False)
        return self.chain.points(chain_st, idx)

    def _normal_jacobian(
        self, u: np.ndarray, s: np.ndarray, st: _Frames, idx: np.ndarray, normal: np.ndarray
    ) -> np.ndarray:
        """(K, 6) n_i^T dp_i/du of the samples idx with unit normals (K, 3)."""
        if idx.size <= _SCALAR_SAMPLES and isinstance(st, SectionState):
            return self.sections.normal_jacobian(st, idx, normal)
        chain_st = st if isinstance(st, ChainState) else self.chain.state(u, s, jacobian=False)
        J = self.chain.jacobian(chain_st, idx)
        jn: np.ndarray = np.einsum("kj,kjl->kl", normal, J)  # (K, 6)
        return jn

    # -- broad phase --------------------------------------------------------------------------
    def _moved_bound(self, u: np.ndarray, s: np.ndarray) -> np.ndarray:
        """(N,) upper bound on how far each sample moved since its reference state: the
        general bound below, or, while every reference has the current lengths s, its value
        there, ``sum_k W_ik |u_k - u_ref,ik|`` with the per-sample weights
        ``W_ik = (sigma_i - sigma_k)+ n_k a_k`` kept between calls."""
        common = self._ref_s_common
        if common is None or not _equal(common, s):
            return self._moved_bound_general(u, s)
        if self._weights is None:
            sigma = self.chain.path_lengths(s)
            base = np.cumsum(s) - s
            a = self._geom.arc_lengths(s)
            self._weights = np.maximum(sigma[:, None] - base[None, :], 0.0) * (self._n_seg * a)
        du = u[None, :] - self._ref_u
        dnorm = np.hypot(du[:, 0::2], du[:, 1::2])
        bound: np.ndarray = np.einsum("ij,ij->i", self._weights, dnorm)
        return bound

    def _moved_bound_general(self, u: np.ndarray, s: np.ndarray) -> np.ndarray:
        """(N,) upper bound on how far each sample moved since its reference state.

        The tangent at a sample is R e_z, R the product of the rotations exp(t [w_k]x) of the
        sections before it (t the bent arc so far); exp is 1-Lipschitz on skew matrices
        (Duhamel) and products add their changes, so section k changes the tangent beyond its
        base by at most Theta_k = n_k (a_k |du_k| + |u_k| |da_k|). Integrating the tangent along
        the path (beyond section k's base: sigma_i - sigma_k; pieces longer by at most
        sum |ds_k| in all) bounds the sample's displacement.
        """
        u_ref, s_ref = self._ref_u, self._ref_s  # (N, 6), (N, 3)
        du = u[None, :] - u_ref
        dnorm = np.hypot(du[:, 0::2], du[:, 1::2])  # (N, 3)
        unorm = np.maximum(
            np.hypot(u[0::2], u[1::2])[None, :], np.hypot(u_ref[:, 0::2], u_ref[:, 1::2])
        )
        s_hi = np.maximum(s[None, :], s_ref)
        a = self._geom.arc_lengths(s)[None, :]
        a_ref = self._geom.arc_lengths(s_ref)
        theta = self._n_seg * (np.maximum(a, a_ref) * dnorm + unorm * np.abs(a - a_ref))
        sigma = self.chain.path_lengths(s_hi)
        base = np.cumsum(s_hi, axis=1) - s_hi
        beyond = np.maximum(sigma[:, None] - base, 0.0)  # (N, 3)
        stretch = np.cumsum(np.abs(s[None, :] - s_ref), axis=1)[self._rows, self._sec]
        bound: np.ndarray = np.einsum("ij,ij->i", beyond, theta) + stretch
        return bound

    def _contact_arrays(self, u: np.ndarray, s: np.ndarray, st: _Frames) -> _Found:
        """(sample indices, arrays with normals) of the penetrating (sample, object) pairs;
        None if none.

        Every sample keeps a reference state with its exact gap there (capped at
        ``_REF_CUTOFF_MM``); a sample is a candidate when its motion bound since then could
        have closed that gap. Candidates get their exact gaps now (one query out to the
        cut-off, which also yields the penetrating pairs and their normals) and this state as
        their new reference, so a sample that only passed near metal stops being one.
        """
        if self.scene is None:
            return None
        n = self.backbone.size
        if self._ref_gap is None:
            self._ref_u = np.tile(u, (n, 1))
            self._ref_s = np.tile(s, (n, 1))
            self._ref_gap = np.full(n, -1.0)  # everything is a candidate once
            self._ref_s_common, self._weights = s.copy(), None
        if self._ref_s_common is None:  # mixed lengths: rebase once they stay put a while
            same = _equal(s, self._last_s)
            self._steady = self._steady + 1 if same else 0
            self._last_s = s.copy()
            if self._steady >= _REBASE_AFTER:
                self._ref_gap[:] = -1.0
        cand = np.flatnonzero(self._ref_gap - self._moved_bound(u, s) < _PAD_MM)
        if cand.size == 0:
            return None
        lowest: list[float] | np.ndarray
        if cand.size <= _SCALAR_SAMPLES and isinstance(st, SectionState):
            lowest, found = self._query_few(st, cand)
        else:
            lowest, found = self._query(u, s, st, cand)
        self._ref_u[cand] = u
        self._ref_s[cand] = s
        self._ref_gap[cand] = lowest
        self.refreshes += cand.size
        if cand.size == n:  # every reference at these lengths: the bound's fast path
            if self._ref_s_common is None or not _equal(self._ref_s_common, s):
                self._ref_s_common, self._weights = s.copy(), None
            self._steady = 0
        elif self._ref_s_common is not None and not _equal(self._ref_s_common, s):
            self._ref_s_common, self._weights = None, None
            self._last_s = s.copy()
        return found

    def _query(
        self, u: np.ndarray, s: np.ndarray, st: _Frames, cand: np.ndarray
    ) -> tuple[np.ndarray, _Found]:
        """(lowest tube gap per candidate, capped at the cut-off; the penetrating pairs) by
        the vectorised query (``clearance.contact_arrays``)."""
        pc = self._sample_points(u, s, st, cand)
        assert self.scene is not None
        near = contact_arrays(self.scene, pc, self.radius + _REF_CUTOFF_MM, with_normals=True)
        gap = near.gap_mm + _REF_CUTOFF_MM  # gaps of the tube itself
        lowest = np.full(cand.size, _REF_CUTOFF_MM)
        np.minimum.at(lowest, near.point_index, gap)
        hit = np.flatnonzero(gap < 0.0)
        if hit.size == 0:
            return lowest, None
        assert near.normal is not None
        ca = ContactArrays(
            point_index=near.point_index[hit],
            kind=near.kind[hit],
            stage=near.stage[hit],
            blade=near.blade[hit],
            gap_mm=gap[hit],
            surface_point=near.surface_point[hit],
            normal=near.normal[hit],
        )
        return lowest, (cand[ca.point_index], ca)

    def _query_few(self, st: SectionState, cand: np.ndarray) -> tuple[list[float], _Found]:
        """:meth:`_query` of a few candidates in scalar math (``contact_small.small_pairs``):
        the same pairs, order, gaps, surface points and normals; the normals and base-frame
        arrays only for the penetrating pairs."""
        idx = cand.tolist()
        pts = [self.sections.point(st, i) for i in idx]
        if not math.isfinite(sum(x + y + z for x, y, z in pts)):  # any NaN or inf
            raise ValueError("points: contains non-finite values")
        scene = self.scene
        assert scene is not None
        pi, kind, blade, gap, surf, normals = small_pairs(
            scene, pts, self.radius + _REF_CUTOFF_MM, self.radius
        )
        lowest = [_REF_CUTOFF_MM] * len(idx)
        hits = []
        for j, (i, g) in enumerate(zip(pi, gap, strict=True)):
            tube = g + _REF_CUTOFF_MM  # the gap of the tube itself
            if tube < lowest[i]:
                lowest[i] = tube
            if tube < 0.0:
                hits.append((j, tube))
        if not hits:
            return lowest, None
        b = scene.blades
        rows = [j for j, _ in hits]
        ks = [blade[j] for j in rows]
        ca = ContactArrays(
            point_index=np.array([pi[j] for j in rows], dtype=np.int64),
            kind=np.array([kind[j] for j in rows], dtype=np.int64),
            stage=np.array([int(b.stage[k]) if k >= 0 else -1 for k in ks], dtype=np.int64),
            blade=np.array([int(b.index[k]) if k >= 0 else -1 for k in ks], dtype=np.int64),
            gap_mm=np.array([g for _, g in hits]),
            surface_point=scene.to_base(np.array([surf[j] for j in rows])),
            normal=scene.direction_to_base(np.array([normals[j] for j in rows])),
        )
        return lowest, (cand[ca.point_index], ca)

    def _contact_energy(self, u: np.ndarray, s: np.ndarray, st: _Frames) -> float:
        return _penalty(self.k, self._contact_arrays(u, s, st))

    def evaluate(self, u: np.ndarray, s: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """(energy, gradient (6,), Gauss-Newton Hessian (6, 6)) of gravity + contact."""
        n6 = 2 * N_SECTIONS
        if not self.active:
            return 0.0, np.zeros(n6), np.zeros((n6, n6))
        u = np.asarray(u, dtype=float)
        s = np.asarray(s, dtype=float)
        memo = self._memo
        if memo is not None and memo[0] == u.tobytes() + s.tobytes():
            _, st, found = memo  # the line search's accepted trial: same frames, same pairs
        else:
            st = self._frames(u, s)
            found = self._contact_arrays(u, s, st)
            self._memo = (u.tobytes() + s.tobytes(), st, found)
        energy = self._gravity_energy(st)
        grad = np.zeros(n6)
        hess = np.zeros((n6, n6))
        if self._has_gravity:
            grad -= self._gravity_gradient(st)
        if found is not None:
            idx, ca = found
            gap = ca.gap_mm
            assert ca.normal is not None
            jn = self._normal_jacobian(u, s, st, idx, ca.normal)  # (K, 6)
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
        u = np.asarray(u, dtype=float)
        s = np.asarray(s, dtype=float)
        frames = self._frames
        if self._contact_energy(u, s, frames(u, s)) == 0.0:
            return out
        for k in range(N_SECTIONS):
            ds = np.zeros(N_SECTIONS)
            ds[k] = _AXIAL_FD_MM
            e_p = self._contact_energy(u, s + ds, frames(u, s + ds))
            e_m = self._contact_energy(u, s - ds, frames(u, s - ds))
            out[k] = (e_p - e_m) / (2.0 * _AXIAL_FD_MM)
        return out

    def contacts(self, u: np.ndarray, s: np.ndarray) -> list[SimContact]:
        """Every penetrating (sample, object) pair, deepest first."""
        if self.scene is None:
            return []
        p = self.points(u, s)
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

    def clearance_lower_bound(self, u: np.ndarray, s: np.ndarray) -> float:
        """A lower bound of the true clearance from the broad phase's per-sample references
        (at most ``_REF_CUTOFF_MM``; inf before the first contact query or without a scene)."""
        if self.scene is None or self._ref_gap is None:
            return math.inf
        u = np.asarray(u, dtype=float)
        s = np.asarray(s, dtype=float)
        return float(np.min(self._ref_gap - self._moved_bound(u, s)))

    def clearance(self, u: np.ndarray, s: np.ndarray) -> Nearest | None:
        """The true minimum clearance of the tube to the scene (None without a scene)."""
        if self.scene is None:
            return None
        return nearest(self.scene, self.points(u, s), self.radius)


class ReferenceExternalLoads(ExternalLoads):
    """:class:`ExternalLoads` with its fast paths off: every call its own frames of all 28
    segments (``frames.SegmentChain``) and query, gravity from the disks' frames, the general
    motion bound. The previous formulation, kept for the tests that hold the fast paths equal
    to it and for the benchmark that measures what they save."""

    def _frames(self, u: np.ndarray, s: np.ndarray) -> _Frames:
        return self.chain.state(u, s, jacobian=False)

    def _gravity_energy(self, st: _Frames) -> float:
        if not self._has_gravity:
            return 0.0
        assert isinstance(st, ChainState)
        return -float(np.sum(self._weight * self.chain.disk_points(st)))

    def _gravity_gradient(self, st: _Frames) -> np.ndarray:
        assert isinstance(st, ChainState)
        return self.chain.gravity_gradient(st, self.mass, self.gravity)

    def evaluate(self, u: np.ndarray, s: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        self._memo = None
        return super().evaluate(u, s)

    def _moved_bound(self, u: np.ndarray, s: np.ndarray) -> np.ndarray:
        return self._moved_bound_general(u, s)
