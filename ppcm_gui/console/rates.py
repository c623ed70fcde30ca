"""Configuration velocities in the curvature-vector form, and the operator rate limits.

The modes solve on the singularity-free curvature vector ``u = kappa (cos phi, sin phi)`` of
each section, so a straight section is no special case; only the final conversion to
(kappa_dot, phi_dot) has to pick a bending plane near straight (:func:`rates_from_udot`).
A configuration velocity is (3, 3): rows proximal, middle, distal; columns kappa_dot
[1/(mm s)], phi_dot [rad/s], s_dot [mm/s].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ppcm_gui.core.config import ControlConfig

#: Default poll period of the input thread (s): limits look one period ahead.
POLL_DT_S = 0.01
#: Near straight, the bending plane turns towards the wanted one in about this time (s).
PHI_SETTLE_S = 0.1
#: Near straight, curvature grows only once the plane is within this angle of the wanted one.
ALIGN_RAD = math.radians(10.0)
#: Length rates below this fraction of the limit are dropped: each one starts a push-pull
#: (re-gripping) sequence in the worker, which a negligible s_dot is not worth.
S_DEADBAND = 0.02


@dataclass(frozen=True, slots=True)
class RateLimits:
    """Operator rate limits from ``[control]``, phi in rad/s."""

    kappa: float
    phi: float
    s: float
    straight_kappa: float

    @classmethod
    def from_control(cls, control: ControlConfig) -> RateLimits:
        return cls(
            control.kappa_rate_max_per_mm_s,
            math.radians(control.phi_rate_max_deg_s),
            control.s_rate_max_mm_s,
            control.straight_kappa_per_mm,
        )

    @property
    def array(self) -> np.ndarray:
        return np.array([self.kappa, self.phi, self.s])


# --------------------------------------------------------------------------- conversions


def check_configuration(C: object) -> np.ndarray:
    """C as a finite (3, 3) float array, or a ValueError naming the value."""
    arr = np.asarray(C, dtype=float)
    if arr.shape != (3, 3) or not np.all(np.isfinite(arr)):
        raise ValueError(f"configuration = {C!r}: expected a finite (3, 3) array")
    return arr


def steering_configuration(
    measured: object, commanded: object, straight_kappa: float
) -> np.ndarray:
    """Measured configuration with the commanded phi where a section is nearly straight.

    What a ``configuration_provider`` should return from a snapshot: the controller bends a
    near-straight section in its *commanded* plane (the measured phi there is noise), so the
    modes must turn that plane, not the measured one.
    """
    out = check_configuration(measured).copy()
    cmd = check_configuration(commanded)
    near = out[:, 0] < straight_kappa
    out[near, 1] = cmd[near, 1]
    return out


def stick(name: str, value: float) -> float:
    """A stick deflection checked to be finite and in [-1, 1]."""
    x = float(value)
    if not (math.isfinite(x) and -1.0 <= x <= 1.0):
        raise ValueError(f"{name} = {value!r}: out of range, allowed [-1, 1]")
    return x


def curvature_vectors(C: np.ndarray) -> np.ndarray:
    """(3, 2) u = kappa (cos phi, sin phi) per section."""
    u: np.ndarray = C[:, :1] * np.column_stack([np.cos(C[:, 1]), np.sin(C[:, 1])])
    return u


def configuration_from_u(u: np.ndarray, s: np.ndarray, phi_straight: np.ndarray) -> np.ndarray:
    """(3, 3) configuration with kappa = |u|; a zero u keeps ``phi_straight``."""
    kappa = np.hypot(u[:, 0], u[:, 1])
    phi = np.where(kappa > 0.0, np.arctan2(u[:, 1], u[:, 0]), phi_straight)
    return np.column_stack([kappa, phi, s])


def rates_from_udot(
    C: np.ndarray, udot: np.ndarray, sdot: np.ndarray, limits: RateLimits
) -> np.ndarray:
    """(kappa_dot, phi_dot, s_dot) (3, 3) that realise u_dot (3, 2), scaled into the rate limits.

    Away from straight this is exact: kappa_dot = u_dot . e_phi, phi_dot = u_dot . e_perp / kappa.
    Below ``straight_kappa`` the controller bends in the *commanded* plane, so the plane is turned
    towards u_dot's direction first (never faster than the wanted tangential motion) and
    curvature grows only once it is within ``ALIGN_RAD``; straightening (u_dot against the plane)
    is always allowed. Each realised component is therefore a part of the wanted one, never
    against it. The whole (3, 3) is scaled by one factor, keeping its direction.
    """
    return scale_to_limits(convert_udot(C, udot, sdot, limits)[0], limits)


def convert_udot(
    C: np.ndarray, udot: np.ndarray, sdot: np.ndarray, limits: RateLimits
) -> tuple[np.ndarray, list[int]]:
    """Unscaled :func:`rates_from_udot` and the sections it treated as near straight."""
    out = np.zeros((3, 3))
    out[:, 2] = sdot
    near: list[int] = []
    for k in range(3):
        kappa, phi = float(C[k, 0]), float(C[k, 1])
        ux, uy = float(udot[k, 0]), float(udot[k, 1])
        if ux == 0.0 and uy == 0.0:
            continue
        cp, sp = math.cos(phi), math.sin(phi)
        radial, tangential = ux * cp + uy * sp, uy * cp - ux * sp
        if kappa >= limits.straight_kappa and kappa > 0.0:
            out[k, 0], out[k, 1] = radial, tangential / kappa
            continue
        near.append(k)
        delta = math.remainder(math.atan2(uy, ux) - phi, 2.0 * math.pi)
        turn = min(limits.phi, abs(delta) / PHI_SETTLE_S)
        if kappa > 0.0:
            turn = min(turn, abs(tangential) / kappa)
        out[k, 1] = math.copysign(turn, delta)
        if radial < 0.0:
            out[k, 0] = radial if kappa > 0.0 else 0.0
        else:
            cos_a = math.cos(ALIGN_RAD)
            out[k, 0] = radial * max(0.0, (math.cos(delta) - cos_a) / (1.0 - cos_a))
    return out, near


def realised_udot(C: np.ndarray, cdot: np.ndarray) -> np.ndarray:
    """(3, 2) first-order u_dot of a (kappa_dot, phi_dot) command at C."""
    cp, sp = np.cos(C[:, 1]), np.sin(C[:, 1])
    kd, wd = cdot[:, 0], C[:, 0] * cdot[:, 1]
    return np.column_stack([kd * cp - wd * sp, kd * sp + wd * cp])


def scale_to_limits(cdot: np.ndarray, limits: RateLimits) -> np.ndarray:
    """``cdot`` times the largest factor <= 1 that keeps every entry within its rate limit."""
    lim = limits.array
    peak = float(np.max(np.abs(cdot) / lim))
    if peak <= 1.0:
        return cdot
    # The clip only removes rounding: the controller reports any excess as "clamped".
    return np.clip(cdot / peak, -lim, lim)
