"""The baseline move's pose error from the robot's own model, not an assumed constant.

The console knows where the camera is only through the controller's *measured* configuration:
tendon lengths from odometry with the stretch ``T L / EA`` removed
(``Controller.estimate_lengths``), then the decoupled forward map to (kappa, phi, s) per
section, then the kinematics to the tip.
Every error of that chain starts as a tendon-length error, so the model is:

1. per tendon and per view, a length covariance from the sources that are independent between
   view A and view B (load-cell noise averaged over the settle window, encoder quantisation,
   slack: a tendon below its reference tension no longer pins the shape, and motion left over
   when the frame was taken: the controller's tracking rate times the frame/snapshot offset),
   and those that are common to both views (load-cell offsets, the EA of the tendon): a
   common length error moves both poses almost alike, so only the part the move changes
   (the Jacobian differs between A and B) enters the baseline;
2. through ``dC = (dL/dC)^-1 dL`` (the exact 9x9 Jacobian of the kinematic model) and the
   tip pose (numeric Jacobian of ``tip_pose``) to the relative camera motion A -> B, in the
   parameterisation of ``stereo.perturbed_relative`` (translation mm and rotation vector rad in
   the camera-A frame): the 6x6 ``motion_cov`` of a ``stereo.StereoPair``.

The tests check the linear propagation against Monte Carlo through the controller's nonlinear
forward map (``ManipulatorModel.configuration``) and the Jacobians against finite differences.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.core.camera_model import pose_inverse
from ppcm_gui.core.config import Config

Array = NDArray[np.float64]


@dataclass(frozen=True)
class TendonErrorModel:
    """Per-tendon length error sources (1 sigma). Defaults follow ``[sim]`` and ``[tendon]``."""

    ea_n: float  # axial stiffness EA of the tendon (N)
    drive_path_mm: float  # tendon from the winding drum to the port (the stretch acts on it too)
    tension_ref_n: float  # F_ref: at or above it the tendon is taut
    tension_noise_n: float = 0.05  # load-cell noise per sample
    tension_offset_n: float = 0.1 / math.sqrt(3.0)  # per-sensor constant offset (uniform +-0.1 N)
    ea_rel: float = 0.05  # relative uncertainty of EA (the paper's single tension test)
    encoder_mm: float = 0.001  # odometry quantum (1 um), sigma = q / sqrt(12)
    slack_mm: float = (
        0.05  # [assumption] length a fully slack tendon can lose without moving the tip
    )
    sync_s: float = 0.03  # frame / snapshot time offset: one frame at 30 fps

    @classmethod
    def from_config(cls, config: Config) -> TendonErrorModel:
        sim = config.sim
        return cls(
            ea_n=config.tendon.axial_stiffness_n,
            drive_path_mm=config.tendon.drive_path_length_mm,
            tension_ref_n=config.control.tension_ref_n,
            tension_noise_n=max(sim.tension_noise_std_n, 1e-4),
            tension_offset_n=sim.tension_offset_max_n / math.sqrt(3.0),
        )

    def path(self, inside_mm: Array) -> Array:
        """(9,) stretched length of each tendon: drive path plus its length in the sections."""
        out: Array = self.drive_path_mm + np.asarray(inside_mm, dtype=float)
        return out

    def independent_var(
        self, tension_n: Array, rate_mm_s: Array, n_samples: int, inside_mm: Array
    ) -> Array:
        """(9,) length variance of one view, independent between views (mm^2);
        ``inside_mm`` the tendons' lengths in the manipulator (the kinematic model's)."""
        t = np.maximum(np.asarray(tension_n, dtype=float), 0.0)
        path = self.path(inside_mm)
        noise = path * self.tension_noise_n / self.ea_n / math.sqrt(max(n_samples, 1))
        slack = self.slack_mm * np.clip(1.0 - t / max(self.tension_ref_n, 1e-9), 0.0, 1.0)
        rate = np.abs(np.asarray(rate_mm_s, dtype=float)) * self.sync_s
        quant = self.encoder_mm / math.sqrt(12.0)
        out: Array = noise**2 + slack**2 + rate**2 + quant**2
        return out

    def common_sigma(self, tension_n: Array, inside_mm: Array) -> tuple[Array, Array]:
        """(offset sigma, EA sigma) per tendon of the length errors shared by both views (mm):
        one offset per load cell and one EA error per tendon, the same in A and B; each scales
        with that view's stretched length, the EA part also with its tension (so A and B
        differ where the tension changed)."""
        t = np.maximum(np.asarray(tension_n, dtype=float), 0.0)
        path = self.path(inside_mm)
        off: Array = path * self.tension_offset_n / self.ea_n
        ea: Array = path * t / self.ea_n * self.ea_rel
        return off, ea


def rotation_log(r: Array) -> Array:
    """Rotation vector of a rotation matrix, exact down to tiny angles (``cv2.Rodrigues``
    returns zero below ~1e-5 rad, which would zero every finite-difference Jacobian)."""
    r = np.asarray(r, dtype=float)
    w = 0.5 * np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    s = float(np.linalg.norm(w))
    c = 0.5 * (float(np.trace(r)) - 1.0)
    angle = math.atan2(s, c)
    if s < 1e-12:
        return w  # first order: the angle equals |w|
    if angle > math.pi - 1e-6:  # half-turn: the skew part vanishes, use the symmetric one
        axis = np.sqrt(np.maximum((np.diag(r) + 1.0) / 2.0, 0.0))
        return np.asarray(angle * axis, dtype=float)
    out: Array = w * (angle / s)
    return out


def relative_delta(rel_true: Array, rel_nominal: Array) -> Array:
    """6-vector (dt mm, rotation vector rad) with ``rel_true = perturbed_relative(rel_nominal,
    delta)``: the parameterisation the stereo model uses for ``motion_cov``."""
    dt = rel_true[:3, 3] - rel_nominal[:3, 3]
    dr = rotation_log(rel_true[:3, :3] @ rel_nominal[:3, :3].T)
    return np.concatenate([dt, dr])


class KinematicMotionError:
    """Covariance of the camera's relative motion A -> B from tendon-length errors."""

    def __init__(
        self,
        model: ManipulatorModel,
        tendons: TendonErrorModel,
        mount: Array | None = None,
    ) -> None:
        self.model = model
        self.tendons = tendons
        self.mount: Array = np.eye(4) if mount is None else np.asarray(mount, dtype=float)

    def camera_pose(self, c: Array) -> Array:
        out: Array = self.model.tip_pose(c) @ self.mount
        return out

    def config_from_lengths_jacobian(self, c: Array) -> Array:
        """(9, 9) dC/dL: the inverse of the model's exact dL/dC (the measurement direction);
        pseudo-inverse because phi of a straight section is undefined (its column is zero, and
        so is its effect on the pose)."""
        out: Array = np.linalg.pinv(self.model.jacobian(c), rcond=1e-12)
        return out

    def pose_jacobian(self, c: Array, h: float = 1e-6) -> Array:
        """(6, 9) d(camera pose)/dC: translation in the base frame, rotation vector of
        ``R(C + dC) R(C)^T`` (base frame), central differences."""
        c = np.asarray(c, dtype=float)
        p0 = self.camera_pose(c)
        jac = np.zeros((6, 9))
        for i in range(9):
            dc = np.zeros(9)
            dc[i] = h
            pp = self.camera_pose(c + dc.reshape(3, 3))
            pm = self.camera_pose(c - dc.reshape(3, 3))
            jac[:3, i] = (pp[:3, 3] - pm[:3, 3]) / (2 * h)
            jac[3:, i] = (
                rotation_log(pp[:3, :3] @ p0[:3, :3].T) - rotation_log(pm[:3, :3] @ p0[:3, :3].T)
            ) / (2 * h)
        return jac

    def relative_jacobians(self, c_a: Array, c_b: Array) -> tuple[Array, Array]:
        """(6, 9) each: d(relative delta)/dL at view A and at view B, to first order.

        With base-frame pose errors (dp, dw) of each camera, the relative motion in camera-A
        coordinates changes by ``dt = R_a^T (dp_b - dp_a - dw_a x (p_b - p_a))`` and
        ``dr = R_a^T (dw_b - dw_a)``.
        """
        pa, pb = self.camera_pose(c_a), self.camera_pose(c_b)
        ra_t = pa[:3, :3].T
        d = pb[:3, 3] - pa[:3, 3]
        skew_d = np.array([[0.0, -d[2], d[1]], [d[2], 0.0, -d[0]], [-d[1], d[0], 0.0]])
        ja = self.pose_jacobian(c_a) @ self.config_from_lengths_jacobian(c_a)
        jb = self.pose_jacobian(c_b) @ self.config_from_lengths_jacobian(c_b)
        out_a = np.zeros((6, 9))
        out_b = np.zeros((6, 9))
        # dt: -dp_a + d x dw_a (= -dw_a x d); dr: -dw_a
        out_a[:3] = ra_t @ (-ja[:3] + skew_d @ ja[3:])
        out_a[3:] = -ra_t @ ja[3:]
        out_b[:3] = ra_t @ jb[:3]
        out_b[3:] = ra_t @ jb[3:]
        return out_a, out_b

    def covariance(
        self,
        c_a: Array,
        c_b: Array,
        tension_a: Array,
        tension_b: Array,
        *,
        rate_a: Array | None = None,
        rate_b: Array | None = None,
        n_samples: int = 1,
    ) -> Array:
        """6x6 ``motion_cov`` of the pair: configurations and tendon tensions as measured at
        the two views, tendon rates (mm/s) at the grabs, snapshots averaged per view."""
        c_a, c_b = np.asarray(c_a, float), np.asarray(c_b, float)
        ga, gb = self.relative_jacobians(c_a, c_b)
        zero = np.zeros(9)
        ins_a, ins_b = self.model.tendon_lengths(c_a), self.model.tendon_lengths(c_b)
        tm = self.tendons
        va = tm.independent_var(tension_a, zero if rate_a is None else rate_a, n_samples, ins_a)
        vb = tm.independent_var(tension_b, zero if rate_b is None else rate_b, n_samples, ins_b)
        cov = ga @ np.diag(va) @ ga.T + gb @ np.diag(vb) @ gb.T
        off_a, ea_a = tm.common_sigma(tension_a, ins_a)
        off_b, ea_b = tm.common_sigma(tension_b, ins_b)
        g_off = ga * off_a + gb * off_b  # one offset per load cell, in both views
        cov += g_off @ g_off.T
        g_ea = ga * ea_a + gb * ea_b  # one EA error, scaled by each view's tension
        cov += g_ea @ g_ea.T  # one EA error per tendon (ea_rel is inside ea_a, ea_b)
        out: Array = 0.5 * (cov + cov.T)
        return out

    def relative_true(self, c_a: Array, c_b: Array) -> Array:
        """Relative camera pose A -> B of two configurations (for Monte Carlo checks)."""
        out: Array = pose_inverse(self.camera_pose(c_a)) @ self.camera_pose(c_b)
        return out
