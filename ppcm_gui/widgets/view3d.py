"""The 3-D view: the manipulator inside the engine model, coloured by clearance (PyOpenGL).

What it draws (pyqtgraph.opengl): the measured backbone and guide disks coloured by their gap to
the metal, the commanded shape as a ghost, the tip frame and the camera frustum, a planned path
for approval, and the engine model (blades of the stages near the port, casing, hub and port
bore as translucent surfaces). Engine meshes are built once per model; a snapshot only updates
vertex arrays (``setData`` / ``setMeshData`` with fixed faces), skipped when nothing changed.

Coordinates: everything arrives in the robot's base (port) frame. With an engine model the view
shows the engine frame turned so the engine axis runs left-right and the port is on top; without
one the port axis points down. Orbit with the left mouse button, zoom with the wheel, pan with
the middle button (GLViewWidget's own controls).

It never imports devices: shapes come from an injected ``shapes`` object (``backbone_points``,
``disk_frames``, ``tip_pose`` of the kinematics model) and the engine from a console-side
:class:`~ppcm_gui.planning.engine_model.ConsoleEngine`-like object.
"""

from __future__ import annotations

import time
from typing import Any, Protocol

import numpy as np
from PySide6.QtCore import Qt
from PySide6.QtGui import QGuiApplication, QOpenGLContext
from PySide6.QtWidgets import QLabel, QVBoxLayout, QWidget

from ppcm_gui.widgets import theme
from ppcm_gui.widgets.view3d_meshes import (
    DiskTemplate,
    clearance_colours,
    frame_lines,
    frustum_lines,
)

#: Engine surfaces: RGBA and GL options per mesh kind.
ENGINE_STYLE = {
    "blades": ((0.62, 0.58, 0.52, 1.0), "opaque", "shaded"),
    "hub": ((0.45, 0.47, 0.52, 0.35), "translucent", "shaded"),
    "casing": ((0.55, 0.62, 0.72, 0.10), "translucent", None),
    "port": ((0.75, 0.75, 0.80, 0.25), "translucent", None),
}
GHOST_RGBA = (0.85, 0.85, 0.90, 0.35)
PLAN_RGBA = (0.95, 0.80, 0.30, 1.0)
DANGER_LINE = (1.0, 0.25, 0.2, 1.0)  # closest point -> nearest metal
LIGHT = np.array([0.3, -0.5, 0.8])  # display frame, from above and in front
TUBE_RADIUS_MM = 4.0  # the guide disks (8 mm, Table II) are the widest part


class Shapes(Protocol):
    def backbone_points(self, C: Any, per_section: int = 32) -> np.ndarray: ...
    def disk_frames(self, C: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...
    def tip_pose(self, C: Any) -> np.ndarray: ...


def gl_unavailable_reason() -> str | None:
    """Why a 3-D view cannot be shown here, or None if it can (never crashes)."""
    platform = QGuiApplication.platformName()
    if platform in ("offscreen", "minimal", "vnc"):
        return f"the '{platform}' Qt platform has no OpenGL"
    try:
        import pyqtgraph.opengl  # noqa: F401
    except Exception as exc:  # ImportError (PyOpenGL missing) or a driver error
        return f"pyqtgraph.opengl unavailable ({type(exc).__name__}: {exc})"
    ctx = QOpenGLContext()
    if not ctx.create():
        return "no OpenGL context could be created"
    return None


def _rot_x(deg: float) -> np.ndarray:
    a = np.radians(deg)
    T = np.eye(4)
    T[1:3, 1:3] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    return T


class View3D(QWidget):
    """3-D view widget; ``available`` is False (and a note says why) without OpenGL."""

    def __init__(
        self,
        shapes: Shapes,
        *,
        disk_radius_mm: float = TUBE_RADIUS_MM,
        disk_height_mm: float = 3.0,
        margin_mm: float = 1.0,
        fov_deg: float = 120.0,
        parent: QWidget | None = None,
    ) -> None:
        super().__init__(parent)
        self.shapes = shapes
        self.margin_mm = margin_mm
        self.fov_deg = fov_deg
        self.radius_mm = disk_radius_mm
        self.engine = None
        self.updates = 0
        self.last_update_ms = 0.0
        self.last_gaps: np.ndarray | None = None
        self._last_key: tuple | None = None
        self._disk = DiskTemplate(disk_radius_mm, disk_height_mm)
        self._T = _rot_x(180.0)  # display <- base
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        self.reason = gl_unavailable_reason()
        self.view = None
        if self.reason is None:
            try:
                self.view = self._make_view()
            except Exception as exc:  # a broken driver must only cost the 3-D view
                self.reason = f"3-D view failed to start ({type(exc).__name__}: {exc})"
        if self.view is None:
            note = QLabel(f"3-D view unavailable:\n{self.reason}.")
            note.setWordWrap(True)
            note.setAlignment(Qt.AlignmentFlag.AlignCenter)
            note.setStyleSheet(f"color: {theme.TEXT_DIM}; border: 1px dashed {theme.GRID};")
            self.note = note
            layout.addWidget(note)
        else:
            layout.addWidget(self.view)

    @property
    def available(self) -> bool:
        return self.view is not None

    # ------------------------------------------------------------------ building

    def _make_view(self):
        import pyqtgraph.opengl as gl

        view = gl.GLViewWidget()
        view.setBackgroundColor(theme.BACKGROUND)
        view.setCameraPosition(distance=320, elevation=15, azimuth=-90)
        self._gl = gl
        self._engine_items: list = []
        self._ghost = gl.GLLinePlotItem(color=GHOST_RGBA, width=2, glOptions="translucent")
        self._backbone = gl.GLLinePlotItem(width=3, glOptions="opaque")
        self._disks = gl.GLMeshItem(
            vertexes=self._disk.place(np.eye(4)[None]),
            faces=self._disk.faces_for(1),
            smooth=False,
            shader=None,
            glOptions="opaque",
        )
        self._frame = gl.GLLinePlotItem(width=2, mode="lines", glOptions="opaque")
        self._frustum = gl.GLLinePlotItem(
            color=pg_rgba(theme.ACCENT), width=1, mode="lines", glOptions="opaque"
        )
        self._plan = gl.GLLinePlotItem(color=PLAN_RGBA, width=2, glOptions="opaque")
        self._plan.setVisible(False)
        self._nearest = gl.GLLinePlotItem(color=DANGER_LINE, width=3, mode="lines")
        self._nearest.setVisible(False)
        view.addItem(self._nearest)
        for item in (self._ghost, self._backbone, self._disks, self._frame, self._frustum):
            view.addItem(item)
        view.addItem(self._plan)
        return view

    def set_engine(self, engine) -> None:
        """Show ``engine`` (or nothing, None); meshes are built here, once."""
        self.engine = engine
        self._last_key = None
        self._T = _rot_x(180.0) if engine is None else _rot_x(90.0) @ engine.scene.T_engine_base
        if self.view is None:
            return
        for item in self._engine_items:
            self.view.removeItem(item)
        self._engine_items = []
        if engine is None:
            return
        for mesh in engine.meshes():
            rgba, options, shader = ENGINE_STYLE[mesh.kind]
            item = self._gl.GLMeshItem(
                vertexes=self.display(mesh.vertices),
                faces=mesh.faces,
                color=rgba,
                smooth=False,
                shader=shader,
                glOptions=options,
                drawEdges=False,
            )
            item.setDepthValue(10 if options == "translucent" else -1)
            self.view.addItem(item)
            self._engine_items.append(item)

    def display(self, points: np.ndarray) -> np.ndarray:
        """Base-frame points (N, 3) in the view's display frame."""
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        return p @ self._T[:3, :3].T + self._T[:3, 3]

    # ------------------------------------------------------------------ updates

    def show_state(
        self,
        configuration: np.ndarray,
        commanded: np.ndarray | None,
        tip_pose: np.ndarray,
        gaps: np.ndarray | None = None,
    ) -> None:
        """Redraw for a new snapshot (nothing is done when the shapes did not change).

        ``gaps`` (per backbone point, as :meth:`backbone` returns them) come from the snapshot
        when the worker reports them; otherwise they are computed from the engine model.
        """
        c = np.asarray(configuration, dtype=float)
        cmd = None if commanded is None else np.asarray(commanded, dtype=float)
        key = (c.tobytes(), None if cmd is None else cmd.tobytes(), id(self.engine))
        if key == self._last_key and gaps is None:
            return
        t0 = time.perf_counter()
        pts = self.backbone(c)
        frames = np.concatenate(self.shapes.disk_frames(c))
        if gaps is None and self.engine is not None:
            both = np.concatenate([pts, frames[:, :3, 3]])
            # Colours saturate at 3 margins: exact distances beyond that are not needed (cheap).
            cutoff = self.radius_mm + 4.0 * self.margin_mm + 2.0
            all_gaps = self.engine.point_clearance(both, self.radius_mm, cutoff)
            gaps, disk_gaps = all_gaps[: len(pts)], all_gaps[len(pts) :]
        else:
            disk_gaps = None if gaps is None else _nearest(pts, gaps, frames[:, :3, 3])
        self.last_gaps = gaps
        if self.view is not None:
            self._draw(c, cmd, np.asarray(tip_pose, dtype=float), pts, frames, gaps, disk_gaps)
        self._last_key = key
        self.updates += 1
        self.last_update_ms = 1e3 * (time.perf_counter() - t0)

    def backbone(self, c: np.ndarray) -> np.ndarray:
        """(N, 3) backbone points of a configuration in the base frame (the coloured line)."""
        return np.asarray(self.shapes.backbone_points(c, 24)).reshape(-1, 3)

    def _draw(self, c, cmd, pose, pts, frames, gaps, disk_gaps) -> None:
        colours = clearance_colours(gaps, self.margin_mm, len(pts))
        self._backbone.setData(pos=self.display(pts), color=colours)
        disk_rgba = clearance_colours(disk_gaps, self.margin_mm, len(frames))
        display_frames = np.einsum("ij,kjl->kil", self._T, frames)
        per_vertex = self._disk.shade(display_frames, disk_rgba, LIGHT)
        self._disks.setMeshData(
            vertexes=self._disk.place(display_frames),
            faces=self._disk.faces_for(len(frames)),
            vertexColors=per_vertex,
        )
        if cmd is None:
            self._ghost.setData(pos=np.zeros((0, 3)))
        else:
            self._ghost.setData(pos=self.display(self.backbone(cmd)))
        lines, line_colours = frame_lines(pose, 12.0)
        self._frame.setData(pos=self.display(lines), color=line_colours)
        self._frustum.setData(pos=self.display(frustum_lines(pose, self.fov_deg, 20.0)))

    def show_plan(self, tip_path: np.ndarray | None) -> None:
        """Show a planned tip path (M, 3), base frame, for approval; None hides it."""
        if self.view is None:
            return
        if tip_path is None or len(tip_path) < 2:
            self._plan.setVisible(False)
            return
        self._plan.setData(pos=self.display(tip_path))
        self._plan.setVisible(True)

    def show_nearest(self, point, surface_point) -> None:
        """Mark the closest backbone point and the metal point it is closest to (None: hide)."""
        if self.view is None:
            return
        if point is None or surface_point is None:
            self._nearest.setVisible(False)
            return
        self._nearest.setData(pos=self.display(np.array([point, surface_point], dtype=float)))
        self._nearest.setVisible(True)

    def look_at(self, point_base: np.ndarray, distance_mm: float | None = None) -> None:
        """Centre the orbit on a base-frame point (e.g. the tip)."""
        if self.view is None:
            return
        from pyqtgraph import Vector

        x, y, z = self.display(point_base)[0]
        self.view.opts["center"] = Vector(float(x), float(y), float(z))
        if distance_mm is not None:
            self.view.opts["distance"] = float(distance_mm)
        self.view.update()

    def project(self, points_base: np.ndarray) -> np.ndarray:
        """(N, 2) widget pixel coordinates (x right, y down) of base-frame points."""
        assert self.view is not None
        v = self.view
        w, h = v.width(), v.height()
        m = v.projectionMatrix((0, 0, w, h), (0, 0, w, h)) * v.viewMatrix()
        mat = np.array(m.data(), dtype=float).reshape(4, 4).T  # QMatrix4x4 data is column-major
        p = self.display(points_base)
        hom = np.column_stack([p, np.ones(len(p))]) @ mat.T
        ndc = hom[:, :3] / hom[:, 3:4]
        return np.column_stack([(ndc[:, 0] + 1) * 0.5 * w, (1 - ndc[:, 1]) * 0.5 * h])


def _nearest(pts: np.ndarray, gaps: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Gap of the backbone point nearest to each query point (disks take their point's gap)."""
    g = np.asarray(gaps, dtype=float).reshape(-1)
    d = np.linalg.norm(query[:, None, :] - pts[None, :, :], axis=2)
    return g[np.argmin(d, axis=1)]


def pg_rgba(colour: str) -> tuple[float, float, float, float]:
    from PySide6.QtGui import QColor

    q = QColor(colour)
    return (q.redF(), q.greenF(), q.blueF(), 1.0)
