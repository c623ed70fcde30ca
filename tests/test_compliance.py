"""Compliance feed-forward: statics against finite differences, and the motion it removes.

The first tests check ``ComplianceFeedforward`` against an independent formulation: dL/du by
central finite differences of the model's tendon lengths in curvature-vector coordinates (not
from ``ManipulatorModel.jacobian``), and the virtual-work statics ``J_u^T T' = -EI l u'`` that
the tension rate must satisfy. The lock-step tests run the real worker against the simulator's
energy-minimum plant (its own statics, ``devices/sim/elastic.py``) and judge the plant's ground
truth: after the operator lets go nothing keeps moving, and bending one section leaves the
sections below it where they were (issue 12, uncommanded motion).
"""

from __future__ import annotations

import math

import numpy as np
from fakes import default_config, model_for
from faults.campaign import Rig
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.control.compliance import ComplianceFeedforward
from ppcm_gui.core import commands as cmd
from ppcm_gui.core.backbone import bending_stiffness_nmm2

CFG = default_config()
MODEL = model_for(CFG)
N_H = np.array([s.n_segments for s in CFG.sections]) * CFG.geometry.disk_height_mm


def _config_from_u(u: np.ndarray, s: np.ndarray) -> np.ndarray:
    c = np.empty((3, 3))
    c[:, 0] = np.hypot(u[:, 0], u[:, 1])
    c[:, 1] = np.arctan2(u[:, 1], u[:, 0])
    c[:, 2] = s
    return c


def _ju_finite_difference(u: np.ndarray, s: np.ndarray, h: float = 1e-7) -> np.ndarray:
    ju = np.empty((9, 6))
    for i in range(6):
        du = np.zeros(6)
        du[i] = h
        plus = MODEL.tendon_lengths(_config_from_u(u + du.reshape(3, 2), s))
        minus = MODEL.tendon_lengths(_config_from_u(u - du.reshape(3, 2), s))
        ju[:, i] = (plus - minus) / (2 * h)
    return ju


configs = st.tuples(
    st.lists(st.floats(0.002, 0.012), min_size=3, max_size=3),
    st.lists(st.floats(-math.pi, math.pi), min_size=3, max_size=3),
    st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3),
)


def _config(draw: tuple[list[float], list[float], list[float]]) -> np.ndarray:
    kappa, phi, frac = (np.array(x) for x in draw)
    s_min = np.array([x.s_min_mm for x in CFG.sections])
    s_max = np.array([x.s_max_mm for x in CFG.sections])
    s = s_min + frac * (s_max - s_min)
    bend_ok = np.radians(60.0) / np.maximum(s - N_H, 1.0)
    return np.column_stack((np.minimum(kappa, bend_ok), phi, s))


@settings(max_examples=30, deadline=None)
@given(configs)
def test_curvature_jacobian_equals_finite_differences_of_lengths(draw):
    c = _config(draw)
    u = c[:, 0:1] * np.column_stack((np.cos(c[:, 1]), np.sin(c[:, 1])))
    ju = ComplianceFeedforward.curvature_jacobian(MODEL.jacobian(c), c)
    fd = _ju_finite_difference(u, c[:, 2])
    np.testing.assert_allclose(ju, fd, atol=1e-5 * np.abs(fd).max())


@settings(max_examples=30, deadline=None)
@given(configs, st.lists(st.floats(-0.01, 0.01), min_size=6, max_size=6))
def test_tension_rate_satisfies_the_virtual_work_statics(draw, udot):
    """J_u^T T' = -EI l u': the tensions' generalised force balances the bending moment."""
    c = _config(draw)
    dt = 0.002
    u_old = c[:, 0:1] * np.column_stack((np.cos(c[:, 1]), np.sin(c[:, 1])))
    u_new = u_old + np.array(udot).reshape(3, 2) * dt
    new = _config_from_u(u_new, c[:, 2])
    ff = ComplianceFeedforward(CFG, N_H)
    ju = _ju_finite_difference(u_old, c[:, 2])
    t_rate = ff.tension_rate(dt, c, new, ju)
    bent = c[:, 2] - N_H
    force_rate = (bending_stiffness_nmm2(CFG) * bent)[:, None] * (u_new - u_old) / dt
    np.testing.assert_allclose(
        ju.T @ t_rate, -force_rate.ravel(), atol=1e-8 * (1.0 + np.abs(force_rate).max())
    )
    # the minimum-norm solution: no component the statics does not ask for
    assert (
        np.linalg.norm(t_rate)
        <= np.linalg.norm(np.linalg.pinv(ju.T) @ force_rate.ravel()) * (1 + 1e-6) + 1e-9
    )


def test_a_section_at_its_shortest_gets_no_feedforward_and_no_error():
    ff = ComplianceFeedforward(CFG, N_H)
    c = np.zeros((3, 3))
    c[:, 2] = N_H  # no bent length at all: dL/du = 0 for every section
    new = c.copy()
    new[:, 0] = 0.001
    out = ff.velocity(0.002, c, new, MODEL.jacobian(c), c, np.full(9, 700.0), np.ones(9))
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out, 0.0, atol=1e-9)


# ---------------------------------------------------------------- lock-step, plant ground truth

REFRESH_S = 0.05  # the console refreshes a held stick every 50 ms (dead-man)


def _bend_deg(c: np.ndarray) -> np.ndarray:
    return np.degrees(c[:, 0] * np.maximum(c[:, 2] - N_H, 0.0))


def _bend_and_release(gain: float, section: int, seconds: float, watch: float) -> dict:
    config = default_config(compliance_feedforward_gain=gain)
    with Rig(config, seed=0) as rig:
        rig.past_startup_grace()
        plant, worker = rig.sim.plant, rig.worker
        rate = config.control.kappa_rate_max_per_mm_s
        t0, next_send = rig.now, 0.0
        start = _bend_deg(np.asarray(plant.sim_configuration()))
        worst_other = 0.0
        while rig.now < t0 + seconds:
            if rig.now >= next_send:
                worker.send(cmd.SetSectionVelocity(section, kappa_dot=rate))
                next_send = rig.now + REFRESH_S
            rig.step()
            change = np.abs(_bend_deg(np.asarray(plant.sim_configuration())) - start)
            worst_other = max(worst_other, float(np.delete(change, section).max()))
        rig.run(0.3)  # the dead-man hold of the last refresh runs out
        ref = _bend_deg(np.asarray(plant.sim_configuration()))
        moved = 0.0
        end = rig.now + watch
        while rig.now < end:
            rig.step()
            now = _bend_deg(np.asarray(plant.sim_configuration()))
            moved = max(moved, float(np.abs(now - ref).max()))
        assert worker.safe_stop is None, worker.safe_stop
        return {"moved": moved, "worst_other": worst_other, "bend": float(ref[section])}


def test_a_released_proximal_bend_stops_where_the_operator_left_it():
    """Without the feed-forward the proximal lags ~5 deg and creeps on for seconds (measured
    6.8 deg after release); with it, under 0.3 deg."""
    out = _bend_and_release(1.0, section=0, seconds=1.5, watch=2.0)
    assert out["bend"] > 10.0  # it really bent
    assert out["moved"] < 0.3, out


def test_bending_the_middle_leaves_the_proximal_in_place():
    """The middle's tension step used to pull the proximal 1.2 deg along (measured)."""
    out = _bend_and_release(1.0, section=1, seconds=1.5, watch=1.0)
    assert out["bend"] > 10.0
    assert out["worst_other"] < 0.4, out
    assert out["moved"] < 0.3, out
