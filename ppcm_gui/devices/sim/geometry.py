"""Tendon-path geometry of the simulated PPCM, written independently of the console's kinematics.

Each section ``k`` has ``n_k`` segments: a straight half disk (h/2), a circular arc of length
``a_k = (s_k - n_k h) / n_k`` and another half disk. The section's shape is the curvature vector
``u_k = kappa (cos phi, sin phi)`` [1/mm] in its torsion-free base frame, which has no
singularity at the straight pose (phi is undefined there, u is not). A tendon at hole angle ``t``
and pitch radius ``d`` runs parallel to the backbone inside each disk and as a straight chord
across each gap; with ``e_t = (cos t, sin t)`` the chord is (see docs/simulator.md)

    chord = a * sinc(|u| a / 2) * (1 - d u . e_t),   sinc(x) = sin(x) / x,

so the section contributes ``n (h + chord)`` to the tendon's path. :func:`hole_points` is the
explicit 3D reference (homogeneous transforms per segment) the closed form is tested against;
it also gives the disk centres used for gravity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ppcm_gui.core.config import Config

N_SECTIONS = 3
N_TENDONS = 9

# Series of S(q) = sinc(sqrt(q)) and its q-derivatives, used below this q (r = sqrt(q) < 0.1),
# where the closed forms lose digits to cancellation. Truncation error < 1e-13.
_Q_SERIES = 1e-2

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class PlantGeometry:
    """The fixed geometry the plant needs, as arrays (built once from the config)."""

    n_segments: np.ndarray  # (3,) segments per section
    disk_height_mm: float
    pitch_radius_mm: float
    hole_angles_rad: np.ndarray  # (9,)
    hole_dirs: np.ndarray  # (9, 2) unit vectors e_t in the section base frames
    crosses: np.ndarray  # (9, 3) bool: tendon i runs through section k
    drive_path_mm: float  # drum to port, outside the manipulator
    s_min_mm: np.ndarray  # (3,)
    s_max_mm: np.ndarray  # (3,)

    @classmethod
    def from_config(cls, config: Config) -> PlantGeometry:
        g = config.geometry
        angles = np.radians(np.asarray(g.hole_angles_deg, dtype=float))
        crosses = np.zeros((N_TENDONS, N_SECTIONS), dtype=bool)
        crosses[0:3, :] = True  # tendons 1-3 end at the distal tip
        crosses[3:6, :2] = True  # 4-6 at the middle section's tip
        crosses[6:9, :1] = True  # 7-9 at the proximal section's tip
        return cls(
            n_segments=np.array([sec.n_segments for sec in config.sections], dtype=float),
            disk_height_mm=g.disk_height_mm,
            pitch_radius_mm=g.tendon_pitch_radius_mm,
            hole_angles_rad=angles,
            hole_dirs=np.column_stack([np.cos(angles), np.sin(angles)]),
            crosses=crosses,
            drive_path_mm=config.tendon.drive_path_length_mm,
            s_min_mm=np.array([sec.s_min_mm for sec in config.sections]),
            s_max_mm=np.array([sec.s_max_mm for sec in config.sections]),
        )

    def arc_lengths(self, s: np.ndarray) -> np.ndarray:
        """Arc length of one gap per section, a = (s - n h) / n."""
        a: np.ndarray = (
            np.asarray(s, dtype=float) - self.n_segments * self.disk_height_mm
        ) / self.n_segments
        return a


def sinc_q(q: float) -> tuple[float, float, float]:
    """S(q) = sin(r)/r with r = sqrt(q), and dS/dq, d2S/dq2: smooth in q, so in u, at u = 0."""
    if q < _Q_SERIES:
        s0 = 1.0 - q / 6.0 + q * q / 120.0 - q**3 / 5040.0 + q**4 / 362880.0
        s1 = -1.0 / 6.0 + q / 60.0 - q * q / 1680.0 + q**3 / 90720.0
        s2 = 1.0 / 60.0 - q / 840.0 + q * q / 30240.0 - q**3 / 1995840.0
        return s0, s1, s2
    r = math.sqrt(q)
    sr, cr = math.sin(r), math.cos(r)
    s0 = sr / r
    s1 = (r * cr - sr) / (2.0 * r**3)
    s2 = (3.0 * sr - 3.0 * r * cr - r * r * sr) / (4.0 * r**5)
    return s0, s1, s2


def tendon_paths(geom: PlantGeometry, u: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Path length of every tendon inside the manipulator (port to anchor), closed form. (9,)"""
    u = np.asarray(u, dtype=float).reshape(N_SECTIONS, 2)
    a = geom.arc_lengths(s)
    sinc = np.array([sinc_q(float(a[k] ** 2 * (u[k] @ u[k]) / 4.0))[0] for k in range(3)])
    factor = 1.0 - geom.pitch_radius_mm * (geom.hole_dirs @ u.T)  # (9, 3)
    per_section = geom.n_segments * (geom.disk_height_mm + a * sinc * factor)
    paths: np.ndarray = np.sum(np.where(geom.crosses, per_section, 0.0), axis=1)
    return paths


def _translate_z(dz: float) -> np.ndarray:
    t = np.eye(4)
    t[2, 3] = dz
    return t


def arc_transform(u: np.ndarray, length: float) -> np.ndarray:
    """Homogeneous transform along a torsion-free arc of curvature vector u and given length.

    Rotation about the axis z x e_phi by kappa * length (Rodrigues), translation to the arc end;
    the straight limit is taken exactly.
    """
    kappa = float(np.hypot(u[0], u[1]))
    t = np.eye(4)
    if kappa * length < 1e-12:
        t[2, 3] = length
        return t
    theta = kappa * length
    e_phi = np.array([u[0], u[1], 0.0]) / kappa
    axis = np.array([-e_phi[1], e_phi[0], 0.0])
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    t[:3, :3] = np.eye(3) + math.sin(theta) * k + (1.0 - math.cos(theta)) * (k @ k)
    t[:3, 3] = (1.0 - math.cos(theta)) / kappa * e_phi + math.sin(theta) / kappa * np.array(
        [0.0, 0.0, 1.0]
    )
    return t


def section_disk_sums(
    u: np.ndarray, arc_length: float, disk_height: float, n: int
) -> tuple[Vec3, Vec3, tuple[Vec3, Vec3, Vec3]]:
    """Sum and last of the n disk centres of one section in its base frame, and its end rotation.

    A torsion-free section is planar: in the (e_phi, z) plane every segment adds the same
    translation turned by the accumulated bending angle, so plain scalar math suffices (this
    runs inside the gravity gradient, many times per step).
    """
    ux, uy = float(u[0]), float(u[1])
    kappa = math.hypot(ux, uy)
    theta = kappa * arc_length
    half = disk_height / 2.0
    if theta < 1e-12:
        cos_phi, sin_phi, tx, tz, c, s = 1.0, 0.0, 0.0, arc_length + disk_height, 1.0, 0.0
    else:
        cos_phi, sin_phi = ux / kappa, uy / kappa
        c, s = math.cos(theta), math.sin(theta)
        tx = (1.0 - c) / kappa + half * s
        tz = half + s / kappa + half * c
    x = z = sx = sz = 0.0
    ca, sa = 1.0, 0.0  # cos, sin of the angle turned so far
    for _ in range(n):
        x += tx * ca + tz * sa
        z += -tx * sa + tz * ca
        sx += x
        sz += z
        ca, sa = ca * c - sa * s, sa * c + ca * s
    versine = 1.0 - ca  # Rodrigues about z x e_phi by the section's total bending angle
    end_rot = (
        (1.0 - versine * cos_phi * cos_phi, -versine * cos_phi * sin_phi, sa * cos_phi),
        (-versine * cos_phi * sin_phi, 1.0 - versine * sin_phi * sin_phi, sa * sin_phi),
        (-sa * cos_phi, -sa * sin_phi, ca),
    )
    return (sx * cos_phi, sx * sin_phi, sz), (x * cos_phi, x * sin_phi, z), end_rot


def segment_frames(geom: PlantGeometry, u: np.ndarray, s: np.ndarray) -> list[list[np.ndarray]]:
    """Frames along the robot, per section: base, then after each h/2, arc, h/2 piece.

    Section k's list starts with its base frame (the previous section's tip frame) and has
    3 n_k + 1 frames; all are 4x4 transforms in the port frame.
    """
    u = np.asarray(u, dtype=float).reshape(N_SECTIONS, 2)
    a = geom.arc_lengths(s)
    half = _translate_z(geom.disk_height_mm / 2.0)
    frames: list[list[np.ndarray]] = []
    current = np.eye(4)
    for k in range(N_SECTIONS):
        arc = arc_transform(u[k], float(a[k]))
        section = [current]
        for _ in range(int(geom.n_segments[k])):
            for piece in (half, arc, half):
                current = current @ piece
                section.append(current)
        frames.append(section)
    return frames


def hole_points(geom: PlantGeometry, u: np.ndarray, s: np.ndarray, tendon: int) -> np.ndarray:
    """3D points of one tendon's holes on every disk face it passes, port to anchor. (m, 3)"""
    local = np.array(
        [
            geom.pitch_radius_mm * math.cos(geom.hole_angles_rad[tendon]),
            geom.pitch_radius_mm * math.sin(geom.hole_angles_rad[tendon]),
            0.0,
            1.0,
        ]
    )
    points: list[np.ndarray] = []
    for k, section in enumerate(segment_frames(geom, u, s)):
        if not geom.crosses[tendon, k]:
            break
        start = 0 if k == 0 else 1  # the base frame is the previous section's last frame
        points.extend((f @ local)[:3] for f in section[start:])
    return np.array(points)


def tendon_paths_3d(geom: PlantGeometry, u: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Reference path lengths: summed distances between consecutive 3D hole points. (9,)"""
    out = np.empty(N_TENDONS)
    for i in range(N_TENDONS):
        pts = hole_points(geom, u, s, i)
        out[i] = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
    return out


def disk_centres(geom: PlantGeometry, u: np.ndarray, s: np.ndarray) -> list[np.ndarray]:
    """Centres of each section's disks (the frames between segments), port frame. [(n_k, 3)]"""
    out = []
    for section in segment_frames(geom, u, s):
        out.append(np.array([f[:3, 3] for f in section[3::3]]))
    return out
