"""The 3-D view's Qt-free geometry and the engine model's per-point clearance; the offscreen
fallback. (Real GL rendering: tests/test_view3d_gl.py.)"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.planning.engine_model import CUTOFF_MM, ConsoleEngine, row_gap_mm
from ppcm_gui.widgets.view3d_meshes import (
    DANGER_RGBA,
    SAFE_RGBA,
    WARN_RGBA,
    DiskTemplate,
    clearance_colours,
    frame_lines,
    frustum_lines,
)

MODEL = ManipulatorModel()
TURBINE = ConsoleEngine.load("turbine")
COMPRESSOR = ConsoleEngine.load("compressor")

configs = st.tuples(
    *(
        st.tuples(
            st.floats(0.0, float(MODEL.kappa_max[k]) * 0.9),
            st.floats(-math.pi, math.pi),
            st.floats(float(MODEL.s_min[k]), float(MODEL.s_max[k])),
        )
        for k in range(3)
    )
)


@settings(max_examples=25, deadline=None)
@given(configs, st.sampled_from([TURBINE, COMPRESSOR]))
def test_point_clearance_agrees_with_the_scenes_exact_query_point_by_point(c, engine):
    pts = MODEL.backbone_points(np.array(c), 8).reshape(-1, 3)
    per = engine.point_clearance(pts, 4.0)
    assert per.shape == (len(pts),)
    for p, g in zip(pts, per, strict=True):
        exact = engine.clearance(p[None], 4.0)
        if exact < CUTOFF_MM - 4.0:
            assert g == pytest.approx(exact, abs=1e-9)
        else:
            assert g <= exact + 1e-9  # a lower bound beyond the cutoff
    assert per.min() == pytest.approx(min(engine.clearance(pts, 4.0), CUTOFF_MM - 4.0), abs=1e-9)


def test_row_gap_formula_matches_the_issue_figures_for_r2():
    # metal14: the turbine's rows were made passable (issue 14 part 4); the issue's figures are
    # for the old R2 (46 blades, stagger 38 deg, 1 mm), rebuilt here; NGV2 is the tight row now.
    import dataclasses

    r2 = dataclasses.replace(TURBINE.stages[3], blade_count=46, stagger_deg=38.0)
    assert row_gap_mm(r2, 63.5) == pytest.approx(5.8, abs=0.05)
    assert row_gap_mm(r2, 77.0) == pytest.approx(7.3, abs=0.05)
    gaps = {g.name: g for g in TURBINE.row_gaps(8.0, 1.0)}
    assert gaps["R2"].passable
    assert not gaps["NGV2"].passable and "impassable" in gaps["NGV2"].reason()


@pytest.mark.parametrize("engine", [TURBINE, COMPRESSOR], ids=["turbine", "compressor"])
def test_row_gap_is_the_normal_distance_between_neighbouring_plates(engine):
    m = engine.scene
    b = m.blades
    for si, stage in enumerate(engine.stages):
        r = 0.5 * (stage.hub_radius_mm + stage.tip_radius_mm)
        k0, k1 = m.blade_id(si, 0), m.blade_id(si, 1)
        mid = 0.5 * (stage.hub_radius_mm + stage.tip_radius_mm)
        p0 = b.center[k0] + (r - mid) * b.span_dir[k0]
        p1 = b.center[k1] + (r - mid) * b.span_dir[k1]
        normal_gap = abs((p1 - p0) @ b.normal[k0]) - stage.thickness_mm
        # The plates are 360/N deg apart, not parallel: agreement to the chord-vs-arc level.
        assert row_gap_mm(stage, r) == pytest.approx(normal_gap, rel=0.02)
        assert row_gap_mm(stage, r) == pytest.approx(stage.gap_at(r), abs=1e-9)
    gaps = engine.row_gaps(8.0, 1.0)
    for g in gaps:
        assert g.passable == (g.best_mm >= 10.0)
        assert ("impassable" in g.reason()) == (not g.passable)


def test_engine_meshes_are_closed_triangle_sets_in_the_base_frame():
    for mesh in TURBINE.meshes():
        assert mesh.faces.min() >= 0 and mesh.faces.max() < len(mesh.vertices)
        assert np.all(np.isfinite(mesh.vertices))
    blades = [m for m in TURBINE.meshes() if m.kind == "blades"]
    assert sum(len(m.faces) for m in blades) == 12 * sum(s.blade_count for s in TURBINE.stages)
    # Casing vertices lie on the casing radius (engine frame).
    casing = next(m for m in TURBINE.meshes() if m.kind == "casing")
    pe = TURBINE.to_engine(casing.vertices)
    assert np.allclose(np.hypot(pe[:, 1], pe[:, 2]), TURBINE.scene.casing_radius_mm)


@settings(deadline=None)
@given(st.lists(st.floats(-20, 40), min_size=1, max_size=30), st.floats(0.2, 5.0))
def test_clearance_colours_run_red_to_orange_to_cyan(gaps, margin):
    g = np.array(gaps)
    rgba = clearance_colours(g, margin, len(g))
    assert rgba.shape == (len(g), 4) and np.all((rgba >= 0) & (rgba <= 1))
    for gap, c in zip(g, rgba, strict=True):
        if gap <= 0:
            assert np.allclose(c, DANGER_RGBA)
        elif gap >= 3 * margin:
            assert np.allclose(c, SAFE_RGBA)
        elif abs(gap - margin) < 1e-12:
            assert np.allclose(c, WARN_RGBA)
    order = np.argsort(g)
    red_minus_blue = (rgba[:, 0] - rgba[:, 2])[order]
    assert np.all(np.diff(red_minus_blue) <= 1e-12)  # nearer metal is never "cooler"


def test_clearance_colours_checks_its_count():
    with pytest.raises(ValueError, match="expected 3 values, got 2"):
        clearance_colours(np.zeros(2), 1.0, 3)


def test_disks_sit_at_the_kinematics_disk_frames():
    C = np.array([[0.01, 0.3, 80.0], [0.02, -1.0, 60.0], [0.015, 2.0, 100.0]])
    frames = np.concatenate(MODEL.disk_frames(C))
    disk = DiskTemplate(4.0, 3.0)
    v = disk.place(frames).reshape(len(frames), disk.n_vertices, 3)
    assert np.allclose(v.mean(axis=1), frames[:, :3, 3], atol=1e-9)
    # Every rim vertex is 4 mm from its disk axis.
    rel = v[:, :-2] - frames[:, None, :3, 3]
    axial = np.einsum("kvj,kj->kv", rel, frames[:, :3, 2])
    radial = np.linalg.norm(rel - axial[..., None] * frames[:, None, :3, 2], axis=2)
    assert np.allclose(radial, 4.0) and np.allclose(np.abs(axial), 1.5)
    colours = disk.shade(frames, np.tile([0.3, 0.85, 0.95, 1.0], (len(frames), 1)), np.ones(3))
    ratio = colours[:, :3] / np.array([0.3, 0.85, 0.95])
    assert np.allclose(ratio, ratio[:, :1]) and np.all((ratio >= 0.6) & (ratio <= 1.0))


def test_frustum_and_frame_hang_on_the_tip():
    pose = MODEL.tip_pose(np.array([[0.01, 0.3, 80.0], [0.0, 0.0, 60.0], [0.015, 2.0, 100.0]]))
    seg = frustum_lines(pose, 120.0, 20.0)
    assert seg.shape == (16, 3)
    depth = (seg - pose[:3, 3]) @ pose[:3, 2]
    assert np.allclose(depth[0::4], 0.0) and np.allclose(depth[1::4], 20.0)
    far = seg[1::4] - pose[:3, 3]
    angle = np.degrees(np.arccos(far @ pose[:3, 2] / np.linalg.norm(far, axis=1)))
    assert np.allclose(angle, 60.0)
    pts, colours = frame_lines(pose, 12.0)
    assert np.allclose(pts[1] - pts[0], 12.0 * pose[:3, 0]) and colours.shape == (6, 4)


def test_offscreen_falls_back_to_a_note(qtbot):
    from ppcm_gui.widgets.view3d import View3D

    view = View3D(MODEL)
    qtbot.addWidget(view)
    assert not view.available
    assert "offscreen" in view.note.text()
    view.set_engine(TURBINE)
    C = np.array([[0.0, 0.0, 60.0], [0.012, math.pi, 60.0], [0.004, math.pi, 90.0]])
    view.show_state(C, C, MODEL.tip_pose(C))
    assert view.updates == 1 and view.last_gaps is not None
    assert view.last_gaps.min() == pytest.approx(TURBINE.clearance(view.backbone(C), 4.0), abs=1e-9)
    view.show_state(C, C, MODEL.tip_pose(C))
    assert view.updates == 1  # unchanged shapes are not recomputed
    view.show_plan(np.zeros((3, 3)))  # no GL: a no-op, never an error


def test_the_dock_takes_the_engine_by_name_and_the_guards_margin(qtbot):
    from types import SimpleNamespace

    from PySide6.QtWidgets import QMainWindow

    from ppcm_gui.core.config import load_config
    from ppcm_gui.widgets.view3d_dock import View3DDock

    window = QMainWindow()
    qtbot.addWidget(window)
    dock = View3DDock(window, load_config(use_user_file=False))
    window.show()
    C = np.array([[0.0, 0.0, 38.0], [0.0, 0.0, 44.0], [0.0, 0.0, 78.0]])
    guard = SimpleNamespace(margin_mm=3.0, point=(0.0, 0.0, 100.0), surface_point=(0, 5.0, 100))
    snap = SimpleNamespace(
        configuration=C, commanded=C, tip_pose=MODEL.tip_pose(C), clearance=guard
    )
    dock.show_snapshot(snap, "turbine")
    assert dock.view.engine is not None and dock.view.engine.name == "turbine"
    assert dock.view.margin_mm == 3.0 and dock.view.updates == 1
    dock.show_snapshot(snap, "no-such-engine")
    assert dock.view.engine is None and "no-such-engine" in dock.error


def test_the_dock_plans_shows_and_drives_a_view_through_worker_commands(qtbot):
    from types import SimpleNamespace

    from PySide6.QtWidgets import QMainWindow

    from ppcm_gui.core import commands as cmd
    from ppcm_gui.core.config import load_config
    from ppcm_gui.widgets.view3d_dock import View3DDock

    sent = []
    window = QMainWindow()
    qtbot.addWidget(window)
    dock = View3DDock(window, load_config(use_user_file=False), sent.append)
    window.show()
    C = np.array([[0.0, 0.0, 38.0], [0.0, 0.0, 44.0], [0.0, 0.0, 78.0]])
    snap = SimpleNamespace(
        configuration=C, commanded=C, tip_pose=MODEL.tip_pose(C), clearance=None,
        messages=(), safe_stop=None,
    )  # fmt: skip
    dock.show_snapshot(snap, "turbine")
    dock.stage.setValue(1)  # R1: behind the too-tight NGV2
    dock.plan_view()
    assert dock.status.text().startswith("planning...")
    qtbot.waitUntil(lambda: "NGV2" in dock.status.text(), timeout=60_000)
    assert dock.plan is None and dock.status.text().startswith("refused")
    dock.stage.setValue(2)  # x14: NGV2 through an R2 gap (the turbine's port moved, issue 14)
    dock.blade.setValue(27)
    dock.side.setCurrentText("aft")
    dock.plan_view()
    qtbot.waitUntil(lambda: dock.plan is not None, timeout=60_000)
    assert "waypoints" in dock.status.text()
    dock.drive()
    dock.show_snapshot(snap, "turbine")  # x14: at the start: the first waypoint goes out
    assert dock.executor.state.value == "running" and sent
    assert all(isinstance(c, cmd.GoToConfiguration) for c in sent)
    n = len(sent)
    dock.take_over()
    assert len(sent) > n and all(isinstance(c, cmd.StopMotion) for c in sent[n:])
