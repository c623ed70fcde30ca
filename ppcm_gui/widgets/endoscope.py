"""The endoscope view: live frames, aspect kept, with an overlay that never hides stale video.

Brightness, contrast, zoom and rotation are display transforms (image levels, view box, item
rotation): the frame itself is never copied or altered, so captures stay full resolution and
untouched.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QPointF, QRectF, Qt, Signal
from PySide6.QtGui import QColor, QFont, QImage, QPainter, QPen, QPixmap
from PySide6.QtWidgets import (
    QGraphicsObject,
    QHBoxLayout,
    QLabel,
    QPushButton,
    QSlider,
    QVBoxLayout,
    QWidget,
)

from ppcm_gui.console.camera_service import Frame
from ppcm_gui.widgets import theme
from ppcm_gui.widgets.geometry import displayed_angle, tip_bend_deg, up_in_image

STALE_AFTER_S = 0.5


class FrameItem(QGraphicsObject):
    """Draws an RGB frame at the size it appears on screen, converted by OpenCV.

    PySide6 keeps the GIL through every C++ call, so a smooth-scaled ``drawImage`` of a 1280x720
    frame would stall the control loop for milliseconds. Instead the frame is resized to the
    on-screen size (bilinear ``cv2.resize``, which releases the GIL), converted into a reused
    BGRA buffer, and blitted ~1:1. Levels (brightness/contrast) go through a 256-entry LUT.
    Captures use the untouched frame, never this buffer.
    """

    def __init__(self) -> None:
        super().__init__()
        self._size: tuple[int, int] | None = None  # full frame (w, h)
        self._buf: np.ndarray | None = None
        self._qimage: QImage | None = None
        self._lut: np.ndarray | None = None
        self._scale = 1.0  # device pixels per frame pixel, measured while painting

    def set_levels(self, lo: float, hi: float) -> None:
        if lo == 0.0 and hi == 255.0:
            self._lut = None
        else:
            v = (np.arange(256, dtype=np.float32) - lo) * (255.0 / (hi - lo))
            self._lut = np.clip(v, 0, 255).astype(np.uint8)

    def set_frame(self, rgb: np.ndarray) -> None:
        h, w = rgb.shape[:2]
        if self._size != (w, h):
            self.prepareGeometryChange()
            self._size = (w, h)
        src = rgb
        if self._scale < 0.95:
            tw, th = max(1, round(w * self._scale)), max(1, round(h * self._scale))
            src = cv2.resize(rgb, (tw, th), interpolation=cv2.INTER_LINEAR)  # 6x cheaper than AREA
        if self._lut is not None:
            src = cv2.LUT(src, self._lut)
        sh, sw = src.shape[:2]
        if self._buf is None or self._buf.shape[:2] != (sh, sw):
            self._buf = np.empty((sh, sw, 4), np.uint8)
            self._qimage = QImage(self._buf.data, sw, sh, 4 * sw, QImage.Format.Format_RGB32)
        code = cv2.COLOR_GRAY2BGRA if src.ndim == 2 else cv2.COLOR_RGB2BGRA
        cv2.cvtColor(src, code, dst=self._buf)
        self.update()

    def boundingRect(self) -> QRectF:
        if self._size is None:
            return QRectF()
        return QRectF(0, 0, *self._size)

    def paint(self, painter: QPainter, option, widget=None) -> None:
        if self._qimage is None:
            return
        t = painter.worldTransform()
        self._scale = max(math.hypot(t.m11(), t.m12()), math.hypot(t.m21(), t.m22()))
        painter.setRenderHint(QPainter.RenderHint.SmoothPixmapTransform, True)
        painter.drawImage(self.boundingRect(), self._qimage)


def levels_for(brightness: float, contrast: float) -> tuple[float, float]:
    """Image levels that realise out = contrast * (v - 128) + 128 + brightness on 0..255."""
    if not 0.1 <= contrast <= 10.0:
        raise ValueError(f"contrast {contrast}: allowed [0.1, 10]")
    if not -255.0 <= brightness <= 255.0:
        raise ValueError(f"brightness {brightness}: allowed [-255, 255]")
    lo = 128.0 - (128.0 + brightness) / contrast
    hi = 128.0 + (127.0 - brightness) / contrast
    return lo, hi


class _Overlay(QWidget):
    """Transparent layer over the video: section, bend angle, horizon, frozen/stale flags."""

    def __init__(self, parent: QWidget) -> None:
        super().__init__(parent)
        self.setAttribute(Qt.WidgetAttribute.WA_TransparentForMouseEvents)
        self.setAttribute(Qt.WidgetAttribute.WA_NoSystemBackground)
        self.section = 2
        self.mode = "section"
        self.warning = ""  # e.g. a clearance warning, shown as a filled chip
        self.clearance: tuple[str, str] | None = None  # metal14: (chip text, colour)
        self.section_bend_deg: float | None = None
        self.tip_bend_deg: float | None = None
        self.up_angle: float | None = None  # displayed, ccw from screen right
        self.frozen = False
        self.status = ""  # "", "NO SIGNAL", "STALE 1.2 s"
        self.camera = ""
        self._cache: QPixmap | None = None  # the drawn overlay, redrawn only when it changes

    def invalidate(self) -> None:
        """Its state changed: draw it anew at the next paint (``update()`` schedules one)."""
        self._cache = None
        self.update()

    def paintEvent(self, event) -> None:
        # Every new video frame repaints the view under this transparent layer, so it is
        # painted ~30 times a second; drawing its text and chips anew each time cost ~0.7 ms,
        # blitting the cached picture a few microseconds.
        ratio = self.devicePixelRatioF()
        size = self.size() * ratio
        if self._cache is None or self._cache.size() != size:
            self._cache = QPixmap(size)
            self._cache.setDevicePixelRatio(ratio)
            self._cache.fill(Qt.GlobalColor.transparent)
            cp = QPainter(self._cache)
            self._draw(cp)
            cp.end()
        p = QPainter(self)
        p.drawPixmap(0, 0, self._cache)
        p.end()

    def _draw(self, p: QPainter) -> None:
        p.setRenderHint(QPainter.RenderHint.Antialiasing)
        font = QFont(self.font())
        font.setPointSizeF(11)
        font.setBold(True)
        p.setFont(font)
        colour = QColor(theme.SECTION_COLOURS[self.section])
        chip = f"{theme.SECTION_LABELS[self.section].upper()} selected"
        w = self._chip(p, 10, 10, chip, colour)
        self._chip(p, 18 + w, 10, f"mode: {self.mode.upper()}", QColor(theme.ACCENT))
        if self.warning:
            self._chip(p, 10, self.height() - 72, self.warning, QColor(theme.DANGER), filled=True)
        if self.clearance:  # metal14: clearance chip (text, colour), top right
            text, col = self.clearance
            w_chip = p.fontMetrics().horizontalAdvance(text) + 16  # as _chip sizes it
            self._chip(p, max(10, self.width() - 12 - w_chip), 10, text, QColor(col))
        lines = []
        if self.section_bend_deg is not None:
            lines.append(f"section bend {self.section_bend_deg:6.1f}°")
        if self.tip_bend_deg is not None:
            lines.append(f"tip vs port axis {self.tip_bend_deg:6.1f}°")
        font.setBold(False)
        p.setFont(font)
        for i, text in enumerate(lines):
            self._chip(p, 10, 44 + 28 * i, text, QColor(theme.TEXT_DIM))
        if self.frozen:
            self._chip(p, 10, self.height() - 40, "FROZEN", QColor(theme.ACCENT))
        if self.status:
            self._chip(
                p,
                self.width() // 2 - 70,
                self.height() // 2 - 14,
                self.status,
                QColor(theme.WARNING),
            )
        if self.camera:
            p.setPen(QColor(theme.TEXT_DIM))
            p.drawText(
                QRectF(0, self.height() - 24, self.width() - 10, 20),
                Qt.AlignmentFlag.AlignRight,
                self.camera,
            )
        self._horizon(p)

    def _chip(
        self, p: QPainter, x: int, y: int, text: str, colour: QColor, filled: bool = False
    ) -> int:
        w = p.fontMetrics().horizontalAdvance(text) + 16
        p.setPen(QPen(colour, 2))
        p.setBrush(colour if filled else QColor(20, 22, 26, 190))
        p.drawRoundedRect(QRectF(x, y, w, 26), 5, 5)
        if filled:
            p.setPen(QColor(theme.TEXT))
        else:
            p.setPen(QColor(theme.TEXT) if colour.name() == theme.TEXT_DIM else colour)
        p.drawText(QRectF(x, y, w, 26), Qt.AlignmentFlag.AlignCenter, text)
        return w

    def _horizon(self, p: QPainter) -> None:
        r = 34
        c = QPointF(self.width() - r - 26, r + 26)
        p.setPen(QPen(QColor(theme.GRID), 2))
        p.setBrush(QColor(20, 22, 26, 190))
        p.drawEllipse(c, r, r)
        if self.up_angle is None:
            p.setPen(QColor(theme.TEXT_DIM))
            p.drawText(
                QRectF(c.x() - r, c.y() - 10, 2 * r, 20), Qt.AlignmentFlag.AlignCenter, "no horizon"
            )
            return
        ux, uy = math.cos(self.up_angle), -math.sin(self.up_angle)  # screen y points down
        p.setPen(QPen(QColor(theme.TEXT), 2))
        p.drawLine(
            QPointF(c.x() - uy * r * 0.9, c.y() + ux * r * 0.9),
            QPointF(c.x() + uy * r * 0.9, c.y() - ux * r * 0.9),
        )
        p.setPen(QPen(QColor(theme.ACCENT), 3))
        tip = QPointF(c.x() + ux * r * 0.8, c.y() + uy * r * 0.8)
        p.drawLine(c, tip)
        p.setPen(QColor(theme.ACCENT))
        label = QPointF(c.x() + ux * (r + 12), c.y() + uy * (r + 12))
        p.drawText(
            QRectF(label.x() - 14, label.y() - 9, 28, 18), Qt.AlignmentFlag.AlignCenter, "UP"
        )


class EndoscopeView(QWidget):
    """Central video widget; :meth:`show_frame` and :meth:`show_state` are called by the tick."""

    fullScreenRequested = Signal()

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        theme.configure_pyqtgraph()
        self._frame: Frame | None = None
        self._shown_seq = -1
        self._rotation = 0
        self._frozen = False
        self._brightness = 0.0
        self._contrast = 1.0
        self._levels = (0.0, 255.0)
        self._size: tuple[int, int] | None = None
        self.frames_shown = 0
        self._overlay_state: tuple = ()
        self.up_vector = (0.0, 1.0, 0.0)
        # n h of each section: only s - n h of a section bends (theta = kappa (s - n h)).
        self.disk_lengths_mm = (0.0, 0.0, 0.0)

        self.view = pg.GraphicsView(self)
        self.view.setBackground(theme.BACKGROUND)
        self.box = pg.ViewBox(lockAspect=True, invertY=True, enableMenu=False)
        self.box.setDefaultPadding(0.0)
        self.view.setCentralItem(self.box)
        self.image = FrameItem()
        self.box.addItem(self.image)
        self.overlay = _Overlay(self.view)

        controls = QHBoxLayout()
        controls.setContentsMargins(4, 2, 4, 2)
        self.freeze_button = QPushButton("Freeze (F)")
        self.freeze_button.setCheckable(True)
        self.freeze_button.toggled.connect(self.set_frozen)
        self.rotate_button = QPushButton("Rotate 0°")
        self.rotate_button.setToolTip("Rotate the picture 90° clockwise (R)")
        self.rotate_button.clicked.connect(self.rotate_clockwise)
        fit = QPushButton("Fit")
        fit.setToolTip("Reset zoom (mouse wheel zooms, drag pans)")
        fit.clicked.connect(self.fit)
        full = QPushButton("Full screen (F11)")
        full.clicked.connect(self.fullScreenRequested.emit)
        self.brightness = QSlider(Qt.Orientation.Horizontal)
        self.brightness.setRange(-100, 100)
        self.brightness.valueChanged.connect(lambda v: self.set_brightness_contrast(v, None))
        self.contrast = QSlider(Qt.Orientation.Horizontal)
        self.contrast.setRange(25, 300)
        self.contrast.setValue(100)
        self.contrast.valueChanged.connect(lambda v: self.set_brightness_contrast(None, v / 100))
        for w in (self.freeze_button, self.rotate_button, fit, full):
            controls.addWidget(w)
        controls.addStretch(1)
        controls.addWidget(QLabel("Brightness"))
        controls.addWidget(self.brightness)
        controls.addWidget(QLabel("Contrast"))
        controls.addWidget(self.contrast)

        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.setSpacing(0)
        layout.addWidget(self.view, 1)
        layout.addLayout(controls)

    # ----- display state
    @property
    def rotation(self) -> int:
        return self._rotation

    @property
    def frozen(self) -> bool:
        return self._frozen

    def set_rotation(self, degrees: int) -> None:
        if degrees not in (0, 90, 180, 270):
            raise ValueError(f"rotation {degrees}: allowed 0, 90, 180, 270")
        self._rotation = degrees
        self.rotate_button.setText(f"Rotate {degrees}°")
        self._apply_rotation()

    def rotate_clockwise(self) -> None:
        self.set_rotation((self._rotation + 90) % 360)

    def set_frozen(self, frozen: bool) -> None:
        self._frozen = bool(frozen)
        self.overlay.frozen = self._frozen
        if self.freeze_button.isChecked() != self._frozen:
            self.freeze_button.setChecked(self._frozen)
        self._update_overlay()

    def set_brightness_contrast(self, brightness: float | None, contrast: float | None) -> None:
        if brightness is not None:
            self._brightness = float(brightness)
        if contrast is not None:
            self._contrast = float(contrast)
        self._levels = levels_for(self._brightness, self._contrast)
        self.image.set_levels(*self._levels)
        if self._frame is not None:
            self.image.set_frame(self._frame.image)

    def fit(self) -> None:
        self.box.autoRange(padding=0.0)

    def current_frame(self) -> Frame | None:
        """The frame on screen (the frozen one when frozen), at full resolution."""
        return self._frame

    # ----- tick
    def wants(self, frame: Frame) -> bool:
        """True if ``show_frame`` would display ``frame`` (new and not frozen): a cheap test."""
        return not self._frozen and frame.seq != self._shown_seq

    def show_frame(self, frame: Frame | None, age_s: float, camera: str) -> bool:
        """Display ``frame`` if it is new and not frozen; returns True if a new frame was shown."""
        self.overlay.camera = camera
        if frame is None:
            self.overlay.status = "NO SIGNAL"
        elif age_s > STALE_AFTER_S and not self._frozen:
            self.overlay.status = f"STALE {age_s:.1f} s"
        else:
            self.overlay.status = ""
        self._update_overlay()
        if self._frozen or frame is None or frame.seq == self._shown_seq:
            return False
        self._frame = frame
        self._shown_seq = frame.seq
        self.image.set_frame(frame.image)
        h, w = frame.image.shape[:2]
        if self._size != (w, h):
            self._size = (w, h)
            self._apply_rotation()
        self.frames_shown += 1
        return True

    def show_state(
        self,
        section: int,
        configuration: np.ndarray | None,
        tip_pose: np.ndarray | None,
        *,
        mode: str | None = None,
        warning: str | None = None,
    ) -> None:
        """Overlay values; repainted only when what it shows changes (it covers the video)."""
        o = self.overlay
        o.section = section
        if mode is not None:
            o.mode = mode
        if warning is not None:
            o.warning = warning
        if configuration is not None:
            c = np.asarray(configuration)
            ell = float(c[section, 2]) - self.disk_lengths_mm[section]
            o.section_bend_deg = round(math.degrees(float(c[section, 0]) * ell), 1)
        if tip_pose is not None:
            o.tip_bend_deg = round(tip_bend_deg(tip_pose), 1)
            a = up_in_image(tip_pose, self.up_vector)
            o.up_angle = None if a is None else round(displayed_angle(a, self._rotation), 2)
        self._update_overlay()

    def show_clearance(self, view) -> None:
        """metal14: the clearance chip from a ``ClearanceView`` (None: no engine model)."""
        if view is None:
            self.overlay.clearance = None
        else:
            colour = (
                theme.DANGER
                if view.gap_mm <= view.stop_gap_mm
                else theme.WARNING
                if view.gap_mm <= view.margin_mm
                else theme.OK
            )
            text = f"clearance {view.gap_mm:.1f} mm · {view.object}"
            if view.override:
                text += " · OVERRIDE"
            self.overlay.clearance = (text, colour)
        self._update_overlay()

    def _update_overlay(self) -> None:
        o = self.overlay
        state = (
            o.section,
            o.mode,
            o.warning,
            o.section_bend_deg,
            o.tip_bend_deg,
            o.up_angle,
            o.frozen,
            o.status,
            o.camera,
            o.clearance,
            o.size().toTuple(),
        )
        if state != self._overlay_state:
            self._overlay_state = state
            o.invalidate()

    def _apply_rotation(self) -> None:
        if self._size is None:
            return
        w, h = self._size
        self.image.setTransformOriginPoint(QPointF(w / 2, h / 2))
        self.image.setRotation(self._rotation)
        self.fit()

    def resizeEvent(self, event) -> None:
        super().resizeEvent(event)
        self.overlay.setGeometry(self.view.rect())

    def showEvent(self, event) -> None:
        super().showEvent(event)
        self.overlay.setGeometry(self.view.rect())
