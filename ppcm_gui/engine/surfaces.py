"""Signed distances to the casing (with its port bore) and the hub drum, their nearest points
and their gradients (engine frame): the smooth surfaces of ``engine.clearance``'s queries."""

from __future__ import annotations

import math

import numpy as np

from ppcm_gui.engine.model import EngineModel


def surface_distances(
    model: EngineModel, pe: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Signed distance of engine-frame points to the casing (with its port bore) and hub.

    Returns (casing distance, hub distance, radius rho). The port is a bore of the port
    diameter along the port axis: inside it the casing distance is the distance to the
    bore wall, just below it the distance to the hole's rim.
    """
    rho = np.hypot(pe[:, 1], pe[:, 2])
    rc = model.casing_radius_mm
    half_d = 0.5 * model.port.diameter_mm
    R, t = model._R, model._t
    z = R[:, 2]
    rel = pe - t
    along = rel @ z
    r_axis = np.linalg.norm(rel - along[:, None] * z, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = pe.copy()
        scale = np.where(rho > 1e-9, rc / rho, 1.0)
        q[:, 1:] *= scale[:, None]
    below = (rho <= rc) & model.in_port_hole(q)
    d_cas = rc - rho
    if below.any():
        rel_q = q[below] - t
        r_axis_q = np.linalg.norm(rel_q - (rel_q @ z)[:, None] * z, axis=1)
        d_cas[below] = np.hypot(rc - rho[below], half_d - r_axis_q)
    outside = rho > rc
    if outside.any():
        bore = outside & (r_axis < half_d)
        d_cas = np.where(bore, half_d - r_axis, d_cas)
        wall = outside & ~bore
        d_cas = np.where(wall, -np.minimum(rho - rc, r_axis - half_d), d_cas)
    h0, h1 = model.hub_extent_mm
    rh = model.hub_radius_mm
    if rh <= 0:
        return d_cas, np.full_like(rho, np.inf), rho
    x = pe[:, 0]
    radial = rho - rh
    axial = np.maximum(h0 - x, x - h1)  # > 0 beyond the hub's ends
    d_hub = np.where(
        axial <= 0,
        radial,
        np.where(radial <= 0, axial, np.hypot(np.maximum(radial, 0.0), axial)),
    )
    return d_cas, d_hub, rho


def _casing_point(model: EngineModel, pe: np.ndarray, rho: float) -> np.ndarray:
    q = pe.copy()
    if rho > 1e-9:
        q[1:] *= model.casing_radius_mm / rho
    return q


def _casing_points(model: EngineModel, pe: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """(K, 3) nearest casing points of engine-frame points (vectorised ``_casing_point``)."""
    q = pe.copy()
    scale = np.where(rho > 1e-9, model.casing_radius_mm / np.where(rho > 1e-9, rho, 1.0), 1.0)
    q[:, 1:] *= scale[:, None]
    return q


def _hub_points(model: EngineModel, pe: np.ndarray) -> np.ndarray:
    """(K, 3) nearest hub points of engine-frame points (vectorised ``_hub_point``)."""
    q = pe.copy()
    q[:, 0] = np.clip(q[:, 0], *model.hub_extent_mm)
    rho = np.hypot(q[:, 1], q[:, 2])
    scale = np.where(rho > 1e-9, model.hub_radius_mm / np.where(rho > 1e-9, rho, 1.0), 1.0)
    q[:, 1:] *= scale[:, None]
    return q


def _hub_point(model: EngineModel, pe: np.ndarray) -> np.ndarray:
    q = pe.copy()
    q[0] = np.clip(q[0], *model.hub_extent_mm)
    rho = math.hypot(q[1], q[2])
    if rho > 1e-9:
        q[1:] *= model.hub_radius_mm / rho
    return q


def _casing_normals(model: EngineModel, pe: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """Gradient of the casing distance (engine frame), closed form in each piece of
    ``surface_distances``: -e_rho on the casing, minus the unit radial from the port axis in the
    bore and where the port wall is nearer; just below the hole (the rim, where the distance
    goes through the projected point) ``rim_normals``."""
    n = np.zeros_like(pe)
    safe = np.where(rho > 1e-9, rho, 1.0)
    n[:, 1] = -pe[:, 1] / safe
    n[:, 2] = -pe[:, 2] / safe
    if len(pe) == 0:
        return n
    rc = model.casing_radius_mm
    half_d = 0.5 * model.port.diameter_mm
    z = model._R[:, 2]
    rel = pe - model._t
    radial = rel - (rel @ z)[:, None] * z
    r_axis = np.linalg.norm(radial, axis=1)
    outside = rho > rc
    port_piece = outside & ((r_axis < half_d) | (rho - rc > r_axis - half_d))
    if port_piece.any():
        r = r_axis[port_piece, None]
        fallback = np.array([1.0, 0.0, 0.0])
        n[port_piece] = np.where(
            r > 1e-12, -radial[port_piece] / np.where(r > 1e-12, r, 1.0), fallback
        )
    inside = ~outside
    if inside.any():
        q = pe[inside].copy()
        q[:, 1:] *= (rc / safe[inside])[:, None]
        below = np.flatnonzero(inside)[model.in_port_hole(q)]
        if below.size:
            n[below] = rim_normals(model, pe[below], rho[below])
    return n


def rim_normals(model: EngineModel, pe: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """Unit gradient of the casing distance just below the port hole (engine frame).

    There the distance is ``d = hypot(A, B)``, ``A = rc - rho``, ``B = half_d - r(q)``, with
    ``q = (x, rc y / rho, rc z / rho)`` the point's radial projection on the casing and ``r``
    its distance from the port axis: ``grad d ~ A grad A + B grad B``, ``grad A = -e_rho``,
    ``grad B = -(dq/dp)^T o``, ``o`` the unit offset of q from the axis, and ``dq/dp`` keeps x
    and scales the (y, z) part across e_rho by rc / rho. Where that vanishes (on the rim
    circle, or q on the axis) the annulus' -e_rho stands in."""
    rc = model.casing_radius_mm
    half_d = 0.5 * model.port.diameter_mm
    z = model._R[:, 2]
    safe = np.where(rho > 1e-9, rho, 1.0)
    e_y, e_z = pe[:, 1] / safe, pe[:, 2] / safe
    q = pe.copy()
    q[:, 1:] *= (rc / safe)[:, None]
    rel = q - model._t
    off = rel - (rel @ z)[:, None] * z
    r = np.sqrt(np.einsum("ij,ij->i", off, off))
    o = off / np.where(r > 1e-12, r, 1.0)[:, None]
    along_e = o[:, 1] * e_y + o[:, 2] * e_z
    scale = rc / safe
    g_b = np.empty_like(pe)  # grad B
    g_b[:, 0] = -o[:, 0]
    g_b[:, 1] = -scale * (o[:, 1] - along_e * e_y)
    g_b[:, 2] = -scale * (o[:, 2] - along_e * e_z)
    a = rc - rho
    b = half_d - r
    n = b[:, None] * g_b
    n[:, 1] -= a * e_y
    n[:, 2] -= a * e_z
    norm = np.sqrt(np.einsum("ij,ij->i", n, n))
    ok = (norm > 1e-12) & (r > 1e-12)
    out = np.zeros_like(pe)
    out[:, 1], out[:, 2] = -e_y, -e_z
    out[ok] = n[ok] / norm[ok, None]
    return out


def _hub_normals(model: EngineModel, pe: np.ndarray, rho: np.ndarray) -> np.ndarray:
    h0, h1 = model.hub_extent_mm
    safe = np.where(rho > 1e-9, rho, 1.0)
    e_rho = np.stack([np.zeros_like(rho), pe[:, 1] / safe, pe[:, 2] / safe], axis=1)
    x = pe[:, 0]
    radial = np.maximum(rho - model.hub_radius_mm, 0.0)
    axial = np.maximum(h0 - x, x - h1)
    sx = np.where(x > h1, 1.0, -1.0)
    n = e_rho.copy()
    beyond = axial > 0
    comb = radial[beyond, None] * e_rho[beyond] + (axial[beyond] * sx[beyond])[:, None] * np.array(
        [1.0, 0.0, 0.0]
    )
    norm = np.linalg.norm(comb, axis=1, keepdims=True)
    n[beyond] = comb / np.where(norm > 0, norm, 1.0)
    return n
