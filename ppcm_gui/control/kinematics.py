"""Exact kinematics of the three-section PPCM: tendon lengths, forward map, Jacobian, shape.

Model (derivation and the paper's errata in ``docs/kinematics.md``): a section of ``n`` segments
has a guide disk of height ``h`` at both ends of every segment; between two disk faces the
backbone is an arc of length ``a = (s - n h) / n`` and curvature ``kappa`` in the bending plane
``phi``. A tendon at hole angle ``t`` on the pitch circle of radius ``d`` runs straight through
the disks and as a straight chord between faces, so one section adds

    L(t) = n h + ell sinc(u) - 2 n d sin(u) cos(t - phi),   ell = s - n h,  u = kappa ell / (2 n)

to every tendon passing through it. Frames are torsion-free, so ``t`` is the same in every
section's base frame and ``phi`` of each section is measured from that frame's X axis.

Configurations ``C`` are (3, 3) arrays: rows proximal, middle, distal; columns kappa [1/mm],
phi [rad], s [mm]. Tendons 1..9 are indices 0..8: 1-3 run through all sections (anchored in
the distal), 4-6 through proximal and middle, 7-9 through the proximal only.

The hot path (``tendon_lengths``, ``configuration``, ``jacobian``) is scalar ``math`` over the
18 tendon-section pairs: numpy's per-call overhead on 3-element arrays would cost more than the
arithmetic (see ``benchmarks/bench_kinematics.py``). No Qt here; numpy and config only.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np

from ppcm_gui.control.backbone_batch import planar_backbone
from ppcm_gui.core import limits
from ppcm_gui.core.config import SECTION_NAMES, Config, load_config

N_SECTIONS = 3
N_TENDONS = 9
#: Tendons (0-based) passing through each section: all 9, then 1-6, then 1-3.
TENDONS_THROUGH: tuple[int, int, int] = (9, 6, 3)
#: Tendons (0-based) anchored at the tip of each section; they alone shape it.
ANCHORED: tuple[tuple[int, int, int], ...] = ((6, 7, 8), (3, 4, 5), (0, 1, 2))
_COLUMNS = ("kappa", "phi", "s")
Row = tuple[float, float, float]  # one section of C: kappa, phi, s
_TWO_PI = 2.0 * math.pi
#: A section counts as straight when its bending vector is below this many ulps of its tendon
#: lengths: there the bending plane is numerical noise and phi comes from the hint.
_STRAIGHT_ULPS = 64.0
#: Below this |u| the Jacobian's (u cos u - sin u) / u^2 is evaluated by its series.
_SERIES_U = 0.1
#: Slack on the arcsin argument so that kappa a = pi exactly survives the round trip.
_ASIN_SLACK = 1e-12
#: Smallest separation of two tendon holes (rad); the forward map needs distinct holes.
_MIN_HOLE_SEPARATION = math.radians(1.0)


class InfeasibleLengthsError(ValueError):
    """Tendon lengths that no configuration produces; ``section`` is 0, 1 or 2.

    A ``ValueError`` so generic handlers catch it; the controller can catch this subclass to
    tell a measured-state problem (slack tendon, bad calibration) from a programming error.
    """

    def __init__(self, section: int, message: str) -> None:
        super().__init__(message)
        self.section = section


@dataclass(frozen=True, slots=True)
class SectionGeometry:
    """One section: ``n`` segments, tendon pitch radius ``d`` and disk height ``h`` (mm)."""

    n: int
    d: float
    h: float

    def __post_init__(self) -> None:
        if isinstance(self.n, bool) or not isinstance(self.n, int) or self.n < 1:
            raise ValueError(f"SectionGeometry.n = {self.n!r}: expected an integer >= 1")
        for name in ("d", "h"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"SectionGeometry.{name} = {value!r}: expected a finite value > 0")

    @property
    def disk_length(self) -> float:
        """``n h``: the part of the section length taken by disks; the shortest possible s."""
        return self.n * self.h


def _sinc(u: float) -> float:
    """sin(u)/u, exact at 0 (sin(u)/u itself is accurate for every u != 0)."""
    return math.sin(u) / u if u != 0.0 else 1.0


def _asinc(x: float) -> float:
    """arcsin(x)/x, exact at 0."""
    return math.asin(x) / x if x != 0.0 else 1.0


def _q(u: float) -> float:
    """sinc'(u) = (u cos u - sin u) / u^2; by its series where the difference cancels."""
    if abs(u) < _SERIES_U:
        u2 = u * u
        return u * (-1.0 / 3.0 + u2 * (1.0 / 30.0 + u2 * (-1.0 / 840.0 + u2 / 45360.0)))
    return (u * math.cos(u) - math.sin(u)) / (u * u)


def _wrap(phi: float) -> float:
    """Angle wrapped to (-pi, pi]."""
    w = math.remainder(phi, _TWO_PI)
    return math.pi if w <= -math.pi else w


def _bend_rotation(phi: float, psi: float) -> np.ndarray:
    """Rz(phi) Ry(psi) Rz(-phi): torsion-free rotation by psi in the plane at angle phi."""
    cp, sp, cs, ss = math.cos(phi), math.sin(phi), math.cos(psi), math.sin(psi)
    return np.array(
        [
            [cp * cp * cs + sp * sp, cp * sp * (cs - 1.0), cp * ss],
            [cp * sp * (cs - 1.0), sp * sp * cs + cp * cp, sp * ss],
            [-cp * ss, -sp * ss, cs],
        ]
    )


class ManipulatorModel:
    """The PPCM's exact piecewise-constant-curvature model with disks (see module docstring).

    Geometric feasibility (s >= n h, |kappa| a <= pi, |kappa| d < 1) is enforced; the working
    limits ``s_min``, ``s_max``, ``kappa_max``, ``bend_max`` are only exposed for the controller.
    Immutable after construction (attributes and arrays are read-only), so one instance can be
    shared by the control thread, the simulator and the GUI without locks.
    """

    __slots__ = (
        "_cos_t",
        "_frozen",
        "_geo",
        "_sin_t",
        "_solve",
        "bend_max",
        "hole_angles",
        "kappa_max",
        "s_max",
        "s_min",
        "sections",
    )

    def __setattr__(self, name: str, value: object) -> None:
        if getattr(self, "_frozen", False):
            raise AttributeError(f"ManipulatorModel is immutable: cannot set {name!r}")
        object.__setattr__(self, name, value)

    def __init__(self, config: Config | None = None) -> None:
        cfg = config if config is not None else load_config(use_user_file=False)
        g = cfg.geometry
        self.sections: tuple[SectionGeometry, ...] = tuple(
            SectionGeometry(sec.n_segments, g.tendon_pitch_radius_mm, g.disk_height_mm)
            for sec in cfg.sections
        )
        self.hole_angles = _readonly(np.radians(np.asarray(g.hole_angles_deg, dtype=float)))
        self.s_min = _readonly(np.array([sec.s_min_mm for sec in cfg.sections]))
        self.s_max = _readonly(np.array([sec.s_max_mm for sec in cfg.sections]))
        self.kappa_max = _readonly(np.array([sec.kappa_max_per_mm for sec in cfg.sections]))
        self.bend_max = _readonly(np.array([limits.bend_max(sec) for sec in cfg.sections]))
        _check_holes(self.hole_angles)
        self._cos_t = tuple(math.cos(t) for t in self.hole_angles)
        self._sin_t = tuple(math.sin(t) for t in self.hole_angles)
        self._geo = tuple((sg.n, sg.d, sg.h, sg.n * sg.h) for sg in self.sections)
        self._solve = tuple(self._group_inverse(k) for k in range(N_SECTIONS))
        self._frozen = True

    def _group_inverse(self, k: int) -> tuple[float, ...]:
        """Rows of the inverse of lambda_i = P - Qx cos t_i - Qy sin t_i over section k's group.

        Three distinct points on a circle are never collinear, so the system is always regular;
        for the 120-degree layout it reduces to P = mean(lambda), Q = -(2/3) sum lambda_i e_i.
        """
        t = self.hole_angles[list(ANCHORED[k])]
        rows = np.column_stack([np.ones(3), -np.cos(t), -np.sin(t)])
        return tuple(float(x) for x in np.linalg.inv(rows).ravel())

    # ----------------------------------------------------------------------------- validation

    def _rows(self, C: object) -> list[Row]:
        """C as nested floats after shape, finiteness and feasibility checks."""
        try:
            arr = np.asarray(C, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"C = {C!r}: not a numeric (3, 3) array ({exc})") from None
        if arr.shape != (3, 3):
            raise ValueError(
                f"C has shape {arr.shape}, expected (3, 3): rows proximal/middle/distal, "
                "columns kappa [1/mm], phi [rad], s [mm]"
            )
        rows = cast(list[Row], arr.tolist())  # shape (3, 3) checked above: 3 rows of 3 floats
        for k, (kappa, phi, s) in enumerate(rows):
            name = SECTION_NAMES[k]
            for col, value in zip(_COLUMNS, (kappa, phi, s), strict=True):
                if not math.isfinite(value):
                    raise ValueError(f"C[{k}] {name} {col} = {value!r}: must be finite")
            n, d, _, nh = self._geo[k]
            if s < nh:
                raise ValueError(
                    f"C[{k}] {name} s = {s!r} mm: shorter than its {n} disks, allowed s >= {nh:g}"
                )
            if abs(kappa) * d >= 1.0:
                raise ValueError(
                    f"C[{k}] {name} kappa = {kappa!r} /mm: bending axis inside the tendon circle, "
                    f"allowed |kappa| < 1/d = {1.0 / d:g}"
                )
            if abs(kappa) * (s - nh) > n * math.pi:
                raise ValueError(
                    f"C[{k}] {name} kappa = {kappa!r} /mm, s = {s!r} mm: segment bend kappa a = "
                    f"{abs(kappa) * (s - nh) / n:.6g} rad, allowed <= pi, i.e. "
                    f"|kappa| <= {n * math.pi / (s - nh):.6g} /mm at this s"
                )
        return rows

    @staticmethod
    def _vector(values: object, length: int, what: str) -> list[float]:
        """A finite 1-D input of the given length as floats, or a ValueError naming it."""
        try:
            arr = np.asarray(values, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{what} = {values!r}: not numeric ({exc})") from None
        if arr.shape != (length,):
            raise ValueError(f"{what} has shape {arr.shape}, expected ({length},)")
        out = cast(list[float], arr.tolist())  # shape (length,) checked above
        for i, value in enumerate(out):
            if not math.isfinite(value):
                raise ValueError(f"{what}[{i}] = {value!r}: must be finite")
        return out

    # ------------------------------------------------------------------------ tendon space

    def _add_section_lengths(
        self, k: int, kappa: float, phi: float, s: float, out: list[float], count: int
    ) -> None:
        """Add section k's part of tendons 0..count-1 to ``out`` (no validation)."""
        n, d, _, nh = self._geo[k]
        ell = s - nh
        u = kappa * ell / (2 * n)
        base = nh + ell * _sinc(u)
        w = 2.0 * n * d * math.sin(u)
        cp, sp = math.cos(phi), math.sin(phi)
        ct, st = self._cos_t, self._sin_t
        for j in range(count):
            out[j] += base - w * (ct[j] * cp + st[j] * sp)

    def tendon_lengths(self, C: object) -> np.ndarray:
        """Length (mm) of tendons 1..9 inside the manipulator: proximal base to anchor disk."""
        rows = self._rows(C)
        out = [0.0] * N_TENDONS
        for k in range(N_SECTIONS):
            self._add_section_lengths(k, *rows[k], out, TENDONS_THROUGH[k])
        return np.array(out)

    def tendon_lengths_by_section(self, C: object) -> np.ndarray:
        """(3, 9): each section's part of every tendon (0 where a tendon does not pass)."""
        rows = self._rows(C)
        out = np.zeros((N_SECTIONS, N_TENDONS))
        for k in range(N_SECTIONS):
            part = [0.0] * N_TENDONS
            self._add_section_lengths(k, *rows[k], part, TENDONS_THROUGH[k])
            out[k] = part
        return out

    def configuration(self, L: object, phi_hint: object | None = None) -> np.ndarray:
        """Decoupled forward map (Algorithm 1, corrected): (3, 3) configuration from 9 lengths.

        Proximal from tendons 7-9, middle from 4-6 minus their proximal part, distal from 1-3
        minus proximal and middle parts. kappa >= 0; phi in (-pi, pi]; a straight section gets
        ``phi_hint[k]`` (wrapped) or 0. Raises :class:`InfeasibleLengthsError` naming the section.
        """
        lengths = self._vector(L, N_TENDONS, "L")
        hint = [0.0] * 3 if phi_hint is None else self._vector(phi_hint, 3, "phi_hint")
        passed = [0.0] * N_TENDONS  # parts of the more proximal sections, already solved
        out: list[list[float]] = []
        for k in range(N_SECTIONS):
            nh = self._geo[k][3]
            j0, j1, j2 = ANCHORED[k]
            l0, l1, l2 = (
                lengths[j0] - passed[j0],
                lengths[j1] - passed[j1],
                lengths[j2] - passed[j2],
            )
            m = self._solve[k]
            lam0, lam1, lam2 = l0 - nh, l1 - nh, l2 - nh
            p = m[0] * lam0 + m[1] * lam1 + m[2] * lam2
            qx = m[3] * lam0 + m[4] * lam1 + m[5] * lam2
            qy = m[6] * lam0 + m[7] * lam1 + m[8] * lam2
            kappa, phi, s = self._solve_section(k, p, qx, qy, (l0, l1, l2), hint[k], lengths)
            out.append([kappa, phi, s])
            if k < N_SECTIONS - 1:
                self._add_section_lengths(k, kappa, phi, s, passed, TENDONS_THROUGH[k + 1])
        return np.array(out)

    def _solve_section(
        self,
        k: int,
        p: float,
        qx: float,
        qy: float,
        own: tuple[float, float, float],
        hint: float,
        lengths: list[float],
    ) -> tuple[float, float, float]:
        """Section k from P = ell sinc(u) and Q = 2 n d sin(u) (cos phi, sin phi)."""
        n, d, _, nh = self._geo[k]
        name, tendons = SECTION_NAMES[k], "-".join(str(j + 1) for j in ANCHORED[k][::2])
        if p <= 0.0:
            raise InfeasibleLengthsError(
                k,
                f"{name} section: tendons {tendons} leave a mean free length {p:.6g} mm <= 0 "
                f"beyond its {nh:g} mm of disks (own parts {_fmt(own)} mm); allowed > 0",
            )
        q = math.hypot(qx, qy)
        if q <= _STRAIGHT_ULPS * sys.float_info.epsilon * max(abs(lengths[j]) for j in ANCHORED[k]):
            return 0.0, _wrap(hint), nh + p
        if q >= p:
            raise InfeasibleLengthsError(
                k,
                f"{name} section: tendons {tendons} (own parts {_fmt(own)} mm) need kappa d = "
                f"{q / p:.6g} >= 1 (bending axis inside the tendon circle); allowed < 1",
            )
        x = q / (2.0 * n * d)  # sin(u)
        if x > 1.0:
            if x > 1.0 + _ASIN_SLACK:
                raise InfeasibleLengthsError(
                    k,
                    f"{name} section: tendons {tendons} (own parts {_fmt(own)} mm) differ by more "
                    f"than a segment bend of pi allows (sin(kappa a/2) = {x:.6g}); allowed <= 1",
                )
            x = 1.0
        ell = p * _asinc(x)
        kappa = q / (d * p)
        return kappa, _wrap(math.atan2(qy, qx)), nh + ell

    def jacobian(self, C: object) -> np.ndarray:
        """(9, 9) exact dL/dC; columns kp, phip, sp, km, phim, sm, kd, phid, sd."""
        rows = self._rows(C)
        jac = [0.0] * (N_TENDONS * 3 * N_SECTIONS)
        ct, st = self._cos_t, self._sin_t
        for k in range(N_SECTIONS):
            kappa, phi, s = rows[k]
            n, d, _, nh = self._geo[k]
            ell = s - nh
            u = kappa * ell / (2 * n)
            su, cu = math.sin(u), math.cos(u)
            dk0 = ell * ell / (2 * n) * _q(u)
            dk1 = d * ell * cu
            dp = -2.0 * n * d * su
            dk_s = d * kappa * cu
            cp, sp = math.cos(phi), math.sin(phi)
            for j in range(TENDONS_THROUGH[k]):
                c = ct[j] * cp + st[j] * sp  # cos(t - phi)
                i = 9 * j + 3 * k
                jac[i] = dk0 - dk1 * c
                jac[i + 1] = dp * (st[j] * cp - ct[j] * sp)  # sin(t - phi)
                jac[i + 2] = cu - dk_s * c
        return np.array(jac).reshape(N_TENDONS, 3 * N_SECTIONS)

    # ------------------------------------------------------------------------------ shape

    def bend_angles(self, C: object) -> np.ndarray:
        """(3,) bend angle |kappa| (s - n h) of each section (rad): only the arcs turn."""
        rows = self._rows(C)
        return np.array([abs(r[0]) * (r[2] - g[3]) for r, g in zip(rows, self._geo, strict=True)])

    def _section_transform(self, k: int, kappa: float, phi: float, s: float) -> np.ndarray:
        """Tip disk frame of section k in its base frame (closed form, see docs/kinematics.md)."""
        n, _, h, nh = self._geo[k]
        a = (s - nh) / n
        beta = kappa * a
        theta = n * beta
        # Disk centres lie on a circle: each segment is a chord of length c_seg at its mid-angle.
        c_seg = h * math.cos(0.5 * beta) + a * _sinc(0.5 * beta)
        rho = n * c_seg * _sinc(0.5 * theta) / _sinc(0.5 * beta)
        r, z = rho * math.sin(0.5 * theta), rho * math.cos(0.5 * theta)
        out = np.eye(4)
        out[:3, :3] = _bend_rotation(phi, theta)
        out[:3, 3] = (r * math.cos(phi), r * math.sin(phi), z)
        return out

    def section_frames(self, C: object) -> np.ndarray:
        """(4, 4, 4): base of proximal (identity, the port frame), tips of the three sections."""
        rows = self._rows(C)
        frames = np.empty((N_SECTIONS + 1, 4, 4))
        frames[0] = np.eye(4)
        for k in range(N_SECTIONS):
            frames[k + 1] = frames[k] @ self._section_transform(k, *rows[k])
        return frames

    def tip_pose(self, C: object) -> np.ndarray:
        """(4, 4) tip frame in the port frame; z = tip tangent = camera viewing direction."""
        tip: np.ndarray = self.section_frames(C)[N_SECTIONS]
        return tip

    def disk_frames(self, C: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per section an (n_k + 1, 4, 4) array of disk-centre frames in the port frame.

        Disk 0 of a section is its base, i.e. the previous section's tip disk (listed in both).
        """
        rows = self._rows(C)
        base = np.eye(4)
        out = []
        for k in range(N_SECTIONS):
            kappa, phi, s = rows[k]
            n, _, h, nh = self._geo[k]
            a = (s - nh) / n
            beta = kappa * a
            c_seg = h * math.cos(0.5 * beta) + a * _sinc(0.5 * beta)
            i = np.arange(n + 1, dtype=float)
            half = 0.5 * i * beta
            rho = i * c_seg * np.sinc(half / math.pi) / _sinc(0.5 * beta)
            local = _planar_frames(phi, rho * np.sin(half), rho * np.cos(half), i * beta)
            out.append(base @ local)
            base = out[-1][-1]
        return out[0], out[1], out[2]

    def backbone_points(self, C: object, per_section: int = 32) -> np.ndarray:
        """(3, per_section, 3) backbone points, uniform in arc length from each base to its tip."""
        if isinstance(per_section, bool) or not isinstance(per_section, int) or per_section < 2:
            raise ValueError(f"per_section = {per_section!r}: expected an integer >= 2")
        rows = self._rows(C)
        base = np.eye(4)
        out = np.empty((N_SECTIONS, per_section, 3))
        fractions = np.linspace(0.0, 1.0, per_section)
        for k in range(N_SECTIONS):
            kappa, phi, s = rows[k]
            r, z = self._planar_backbone(k, kappa, s, fractions)
            local = np.stack([r * math.cos(phi), r * math.sin(phi), z], axis=1)
            out[k] = local @ base[:3, :3].T + base[:3, 3]
            base = base @ self._section_transform(k, kappa, phi, s)
        return out

    def _planar_backbone(
        self, k: int, kappa: float, s: float, fractions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """In-plane (r, z) of the backbone at arc lengths ``fractions * s``: straight h/2, arc,
        h/2 per segment."""
        n, _, h, nh = self._geo[k]
        r, z = planar_backbone(n, h, (s - nh) / n, kappa, s, fractions)
        return r, z


def _planar_frames(phi: float, r: np.ndarray, z: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """(m, 4, 4) frames at in-plane points (r, z) with tangent angle psi, torsion-free."""
    cp, sp = math.cos(phi), math.sin(phi)
    cs, ss = np.cos(psi), np.sin(psi)
    out = np.zeros((len(r), 4, 4))
    out[:, 0, 0] = cp * cp * cs + sp * sp
    out[:, 0, 1] = out[:, 1, 0] = cp * sp * (cs - 1.0)
    out[:, 1, 1] = sp * sp * cs + cp * cp
    out[:, 0, 2], out[:, 1, 2] = cp * ss, sp * ss
    out[:, 2, 0], out[:, 2, 1], out[:, 2, 2] = -cp * ss, -sp * ss, cs
    out[:, 0, 3], out[:, 1, 3], out[:, 2, 3] = r * cp, r * sp, z
    out[:, 3, 3] = 1.0
    return out


def _check_holes(angles: np.ndarray) -> None:
    """Every tendon needs its own hole; the forward map needs three distinct holes per group."""
    for i in range(N_TENDONS):
        for j in range(i + 1, N_TENDONS):
            gap = abs(_wrap(float(angles[i] - angles[j])))
            if gap < _MIN_HOLE_SEPARATION:
                raise ValueError(
                    f"geometry.hole_angles_deg: tendons {i + 1} and {j + 1} at "
                    f"{math.degrees(angles[i]):g} and {math.degrees(angles[j]):g} deg share a "
                    f"hole; allowed separation >= {math.degrees(_MIN_HOLE_SEPARATION):g} deg"
                )


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


def _fmt(values: Sequence[float]) -> str:
    return ", ".join(f"{v:.6g}" for v in values)
