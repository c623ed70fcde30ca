"""The controller's plain-float hot path equals its former numpy formulation.

For speed, ``Controller`` computes its 3-row pieces (clamp, curvature rates, group minimum,
limit check) with plain floats instead of small numpy operations. ``NumpyController`` below
keeps the former numpy formulation of exactly those pieces; random configurations, tensions
and whole random tick sequences must give the same results.
"""

from __future__ import annotations

import math

import numpy as np
from fakes import FakeStation, default_config
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.control.controller import _GROUPS, Controller, wrap_angle

CFG = default_config()
MODEL = FakeStation(CFG, auto=False).model


class NumpyController(Controller):
    """The former numpy formulation of the pieces rewritten with plain floats."""

    def _clamp(self, c: np.ndarray) -> np.ndarray:
        out = c.copy()
        out[:, 2] = np.clip(out[:, 2], self.model.s_min, self.model.s_max)
        arc = np.maximum(out[:, 2] - self._n_h, 1e-9)
        kmax = np.minimum(self.model.kappa_max, self.model.bend_max / arc)
        out[:, 0] = np.clip(out[:, 0], 0.0, kmax)
        out[:, 1] = wrap_angle(out[:, 1])
        return out

    def _curvature_rates(self, dt, old, new, raw, straight_k):
        kc = self._config.control.config_loop_gain_per_s
        cap = 4.0 * self._rate_max[0]
        cdot = np.empty((3, 3))
        point = raw.copy()
        for k in range(3):
            ko, po, so = old[k]
            kn, pn, sn = new[k]
            km, pm = raw[k, 0], raw[k, 1]
            ux_new, uy_new = kn * math.cos(pn), kn * math.sin(pn)
            udx = (ux_new - ko * math.cos(po)) / dt
            udy = (uy_new - ko * math.sin(po)) / dt
            if kc > 0.0:
                fx = kc * (ux_new - km * math.cos(pm))
                fy = kc * (uy_new - km * math.sin(pm))
                norm = math.hypot(fx, fy)
                if norm > cap:
                    fx, fy = fx * cap / norm, fy * cap / norm
                udx += fx
                udy += fy
            phi = pn if km < straight_k else pm
            kappa = max(km, 1e-7)
            point[k, 0], point[k, 1] = kappa, phi
            cp, sp = math.cos(phi), math.sin(phi)
            cdot[k, 0] = udx * cp + udy * sp
            cdot[k, 1] = (udy * cp - udx * sp) / kappa
            cdot[k, 2] = (sn - so) / dt
        return cdot, point

    def _limit_fault(self, meas: np.ndarray) -> str | None:
        margin = 1.0 + self._config.control.limit_fault_margin
        bend = meas[:, 0] * (meas[:, 2] - self._n_h)
        for k in range(3):
            span = (self.model.s_max[k] - self.model.s_min[k]) * (margin - 1)
            if (
                meas[k, 0] > self.model.kappa_max[k] * margin
                or bend[k] > self.model.bend_max[k] * margin
                or not self.model.s_min[k] - span <= meas[k, 2] <= self.model.s_max[k] + span
            ):
                return Controller._limit_fault(self, meas)  # same wording, fault found
        return None


def _group_error_numpy(tensions: np.ndarray, ref: float) -> np.ndarray:
    return np.repeat(tensions[_GROUPS].min(axis=1), 3) - ref


configs = st.tuples(
    *[
        st.tuples(
            st.floats(-0.005, 0.05),  # kappa, a little beyond the limits on both sides
            st.floats(-12.0, 12.0),  # phi, several turns
            st.floats(float(MODEL.s_min[k]) - 5.0, float(MODEL.s_max[k]) + 5.0),
        )
        for k in range(3)
    ]
).map(np.array)
tensions = st.lists(st.floats(-2.0, 60.0), min_size=9, max_size=9).map(np.array)


@settings(max_examples=120, deadline=None)
@given(configs)
def test_clamp_equals_the_numpy_formulation(c: np.ndarray) -> None:
    new, ref = Controller(CFG, MODEL), NumpyController(CFG, MODEL)
    np.testing.assert_allclose(new._clamp(c), ref._clamp(c), rtol=1e-12, atol=1e-12)


@settings(max_examples=120, deadline=None)
@given(configs, configs, configs, st.floats(0.0005, 0.01))
def test_curvature_rates_equal_the_numpy_formulation(old, new_c, raw, dt) -> None:
    new, ref = Controller(CFG, MODEL), NumpyController(CFG, MODEL)
    straight = CFG.control.straight_kappa_per_mm
    raw = np.abs(raw)  # measured kappa is >= 0
    got = new._curvature_rates(dt, old, new_c, raw, straight)
    want = ref._curvature_rates(dt, old, new_c, raw, straight)
    for a, b in zip(got, want, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


@settings(max_examples=120, deadline=None)
@given(configs)
def test_limit_fault_equals_the_numpy_formulation(meas: np.ndarray) -> None:
    meas = np.abs(meas)
    new, ref = Controller(CFG, MODEL), NumpyController(CFG, MODEL)
    assert new._limit_fault(meas) == ref._limit_fault(meas)


@settings(max_examples=100, deadline=None)
@given(tensions)
def test_group_minimum_equals_the_numpy_formulation(t: np.ndarray) -> None:
    ctl = Controller(CFG, MODEL)
    ctl._compensate(0.002, t)
    np.testing.assert_array_equal(
        ctl._pending_err, _group_error_numpy(t, CFG.control.tension_ref_n)
    )


@settings(max_examples=25, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.lists(st.floats(-0.01, 0.01), min_size=9, max_size=9),  # cdot
            st.lists(st.floats(-0.3, 0.3), min_size=9, max_size=9),  # position noise
            tensions,
        ),
        min_size=1,
        max_size=12,
    )
)
def test_whole_ticks_equal_the_numpy_formulation(ticks) -> None:
    station = FakeStation(CFG, auto=False)
    pair = [Controller(CFG, station.model), NumpyController(CFG, station.model)]
    for ctl in pair:
        ctl.calibrate(station.positions)
    for cdot, noise, t in ticks:
        p = station.positions + np.array(noise)
        outs = []
        for ctl in pair:
            ctl.set_velocity(np.array(cdot).reshape(3, 3))
            try:
                outs.append(ctl.step(0.002, p, t))
            except ValueError as exc:
                outs.append(str(exc))
        a, b = outs
        if isinstance(a, str) or isinstance(b, str):
            assert a == b
            return
        for name in ("tendon_velocity_mm_s", "configuration", "commanded", "cdot", "slack"):
            np.testing.assert_allclose(
                getattr(a, name), getattr(b, name), rtol=1e-9, atol=1e-9, err_msg=name
            )
        assert a.saturation == b.saturation and a.limit_fault == b.limit_fault
