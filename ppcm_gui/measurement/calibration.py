"""Guided fisheye calibration of the endoscope from checkerboard views (``cv2.fisheye``).

Collect views with :class:`CalibrationSession` (each image's inner corners are found with
``cv2.findChessboardCornersSB``; :meth:`coverage` says which image regions and board tilts are
still missing, in words the console shows), then :meth:`calibrate` gives a
:class:`CalibrationResult` (lens, RMS reprojection error, per-view errors). Why coverage: a
fisheye's distortion is only determined where corners were seen, so a calibration from centred,
frontal views extrapolates badly toward the corners of the image, where blades are measured too.
Storage (one file per camera name + serial, versioned, atomic) lives in ``calibration_store``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from ppcm_gui.core.camera_model import FisheyeCamera

GRID = (4, 3)  # coverage cells across x image width, y height
MIN_VIEWS = 8
TILT_RATIO = 1.08  # opposite outline edges differing by more than this: the board is tilted
TILTS = ("frontal", "left", "right", "up", "down")


@dataclass(frozen=True)
class Board:
    """A checkerboard: ``cols`` x ``rows`` inner corners, squares of ``square_mm``."""

    cols: int = 9
    rows: int = 6
    square_mm: float = 1.0

    def __post_init__(self) -> None:
        if not (isinstance(self.cols, int) and 3 <= self.cols <= 40):
            raise ValueError(f"board cols = {self.cols!r}: allowed integer [3, 40]")
        if not (isinstance(self.rows, int) and 3 <= self.rows <= 40):
            raise ValueError(f"board rows = {self.rows!r}: allowed integer [3, 40]")
        if not 0.05 <= self.square_mm <= 100.0:
            raise ValueError(f"board square_mm = {self.square_mm!r}: allowed [0.05, 100]")

    @property
    def pattern(self) -> tuple[int, int]:
        return self.cols, self.rows

    def object_points(self) -> np.ndarray:
        """(rows*cols, 3) corner positions in the board frame (z = 0), row-major as OpenCV."""
        gx, gy = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        return np.stack(
            [gx.ravel() * self.square_mm, gy.ravel() * self.square_mm, np.zeros(gx.size)], 1
        ).astype(np.float64)


def find_corners(gray: np.ndarray, board: Board) -> np.ndarray | None:
    """Sub-pixel inner corners (N, 2) of the board in an 8-bit image, or None if not found."""
    if gray.ndim == 3:
        gray = cv2.cvtColor(gray, cv2.COLOR_BGR2GRAY)
    # flags stay off: the documented calibration figures were measured without them (the
    # earlier call passed them where OpenCV expects the corners array, so they never applied)
    ok, corners = cv2.findChessboardCornersSB(gray, board.pattern)
    if not ok:
        return None
    return orient_corners(gray, corners.reshape(-1, 2).astype(np.float64), board)


def orient_corners(gray: np.ndarray, corners: np.ndarray, board: Board) -> np.ndarray:
    """Corners in a fixed order: corner 0 is the one whose outward diagonal square is dark.

    With an odd x even corner count the two diagonal end squares differ in colour, so the
    order (and the board pose from it) is unambiguous; detectors may return either order,
    which would flip the board 180 deg between views and break the hand-eye solution.
    """
    g = corners.reshape(board.rows, board.cols, 2)

    def outward(a: np.ndarray, inner: np.ndarray) -> float:
        x, y = a + 0.5 * (a - inner)
        h, w = gray.shape[:2]
        xi, yi = int(np.clip(round(x), 0, w - 1)), int(np.clip(round(y), 0, h - 1))
        return float(gray[max(0, yi - 1) : yi + 2, max(0, xi - 1) : xi + 2].mean())

    first = outward(g[0, 0], g[1, 1])
    last = outward(g[-1, -1], g[-2, -2])
    return corners[::-1].copy() if first > last else corners


def _tilt(corners: np.ndarray, board: Board) -> str:
    """Which way the board is turned, from the foreshortening of its corner outline (needs no
    calibration yet, so it guides the first views too)."""
    g = corners.reshape(board.rows, board.cols, 2)
    left = float(np.linalg.norm(g[-1, 0] - g[0, 0]))
    right = float(np.linalg.norm(g[-1, -1] - g[0, -1]))
    top = float(np.linalg.norm(g[0, -1] - g[0, 0]))
    bottom = float(np.linalg.norm(g[-1, -1] - g[-1, 0]))
    lr, tb = right / max(left, 1e-9), bottom / max(top, 1e-9)
    if max(lr, 1 / lr) < TILT_RATIO and max(tb, 1 / tb) < TILT_RATIO:
        return "frontal"
    if max(lr, 1 / lr) >= max(tb, 1 / tb):
        return "left" if lr > 1 else "right"  # the nearer edge looks longer
    return "up" if tb > 1 else "down"


@dataclass(frozen=True)
class Coverage:
    """What the collected views cover: per image cell the number of views with corners in it,
    the board tilts seen, and advice for the next view (empty when ready)."""

    cells: np.ndarray  # (GRID[1], GRID[0]) int
    tilts: dict[str, int]
    views: int
    advice: tuple[str, ...]

    @property
    def fraction(self) -> float:
        return float(np.count_nonzero(self.cells)) / self.cells.size

    @property
    def ready(self) -> bool:
        return not self.advice


@dataclass(frozen=True)
class CalibrationResult:
    """A fisheye calibration: the lens, its RMS reprojection error (px) and per-view errors."""

    camera: FisheyeCamera
    rms_px: float
    view_rms_px: tuple[float, ...]
    views: int
    board: Board
    camera_name: str = "endoscope"
    serial: str = ""
    created: str = ""
    extrinsics: tuple[np.ndarray, ...] = field(default=(), compare=False, repr=False)


class CalibrationSession:
    """Collects checkerboard views of one camera and calibrates its fisheye lens."""

    def __init__(self, board: Board, image_size: tuple[int, int], *, min_views: int = MIN_VIEWS):
        w, h = image_size
        if not (isinstance(w, int) and isinstance(h, int) and w >= 16 and h >= 16):
            raise ValueError(f"image_size = {image_size!r}: need integers >= 16")
        self.board = board
        self.image_size = (w, h)
        self.min_views = int(min_views)
        self.views: list[np.ndarray] = []
        self._tilts: list[str] = []

    def add_image(self, image: np.ndarray) -> tuple[bool, str]:
        """Detect the board in a frame and keep the view; (accepted, reason in words)."""
        h, w = image.shape[:2]
        if (w, h) != self.image_size:
            return False, f"image is {w}x{h}, the session calibrates {self.image_size}"
        corners = find_corners(image, self.board)
        if corners is None:
            return False, "board not found: bring all of it into view, evenly lit"
        return self.add_corners(corners)

    def add_corners(self, corners: np.ndarray) -> tuple[bool, str]:
        c = np.asarray(corners, dtype=np.float64).reshape(-1, 2)
        if len(c) != self.board.cols * self.board.rows:
            return False, f"{len(c)} corners, the board has {self.board.cols * self.board.rows}"
        for old in self.views:  # a near-duplicate adds no information
            if float(np.abs(old - c).max()) < 3.0:
                return False, "same view as one already collected: move or tilt the board"
        self.views.append(c)
        self._tilts.append(_tilt(c, self.board))
        return True, f"view {len(self.views)} kept ({self._tilts[-1]})"

    def coverage(self) -> Coverage:
        gx, gy = GRID
        w, h = self.image_size
        cells = np.zeros((gy, gx), dtype=np.int64)
        for c in self.views:
            ix = np.clip((c[:, 0] * gx / w).astype(int), 0, gx - 1)
            iy = np.clip((c[:, 1] * gy / h).astype(int), 0, gy - 1)
            hit = np.zeros((gy, gx), dtype=bool)
            hit[iy, ix] = True
            cells += hit
        tilts = {t: self._tilts.count(t) for t in TILTS}
        advice = []
        if len(self.views) < self.min_views:
            advice.append(f"{len(self.views)}/{self.min_views} views: keep collecting")
        names = {(0, 0): "top left", (0, gx - 1): "top right", (gy - 1, 0): "bottom left"}
        names[(gy - 1, gx - 1)] = "bottom right"
        for (row, col), name in names.items():
            if cells[row, col] == 0:
                advice.append(f"no corners near the {name} of the image yet")
        if np.count_nonzero(cells) < cells.size - 1:
            advice.append(f"{np.count_nonzero(cells)}/{cells.size} image regions covered")
        missing = [t for t in ("left", "right", "up", "down") if tilts[t] == 0]
        if len(missing) > 1:
            advice.append("tilt the board: " + ", ".join(missing) + " not seen yet")
        return Coverage(cells, tilts, len(self.views), tuple(advice))

    def calibrate(self, camera_name: str = "endoscope", serial: str = "") -> CalibrationResult:
        """Fisheye calibration of the collected views (needs >= 4; refuses ill-conditioned)."""
        if len(self.views) < 4:
            raise ValueError(f"{len(self.views)} views: need at least 4 to calibrate")
        obj = [self.board.object_points().reshape(1, -1, 3) for _ in self.views]
        img = [v.reshape(1, -1, 2) for v in self.views]
        w, h = self.image_size
        k0 = FisheyeCamera.borescope(w, h, 120.0, D=(0, 0, 0, 0), principal_offset=(0, 0)).K
        flags = (
            cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC
            | cv2.fisheye.CALIB_FIX_SKEW
            | cv2.fisheye.CALIB_USE_INTRINSIC_GUESS
        )
        crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-10)
        try:
            _, k, d, rvecs, tvecs = cv2.fisheye.calibrate(
                obj, img, (w, h), k0.copy(), np.zeros((4, 1)), flags=flags, criteria=crit
            )
        except cv2.error as exc:
            raise ValueError(f"calibration failed (a view may be degenerate): {exc}") from exc
        cam = FisheyeCamera(k, d.ravel(), w, h)
        errs, poses = [], []
        for v, rv, tv in zip(self.views, rvecs, tvecs, strict=True):
            proj, _ = cv2.fisheye.projectPoints(obj[0], rv, tv, k, d)
            errs.append(float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - v) ** 2, 1)))))
            pose = np.eye(4)
            pose[:3, :3], pose[:3, 3] = cv2.Rodrigues(rv)[0], tv.ravel()
            poses.append(pose)
        rms = math.sqrt(float(np.mean(np.square(errs))))
        return CalibrationResult(
            cam, rms, tuple(errs), len(self.views), self.board, camera_name, serial,
            extrinsics=tuple(poses),
        )  # fmt: skip


def board_pose(corners: np.ndarray, board: Board, camera: FisheyeCamera) -> np.ndarray:
    """4x4 board frame in the camera frame from one view's corners (fisheye PnP)."""
    und = cv2.fisheye.undistortPoints(
        np.asarray(corners, dtype=np.float64).reshape(-1, 1, 2), camera.K, camera.D
    )
    ok, rv, tv = cv2.solvePnP(
        board.object_points(), und, np.eye(3), None, flags=cv2.SOLVEPNP_ITERATIVE
    )
    if not ok:
        raise ValueError("board pose: solvePnP failed")
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = cv2.Rodrigues(rv)[0], tv.ravel()
    return pose


class Undistorter:
    """Undistorts frames of one lens to a pinhole view (maps built once per size).

    ``balance`` 0 keeps only valid pixels (crops the corners), 1 keeps the whole field.
    """

    def __init__(self, camera: FisheyeCamera, *, balance: float = 0.5) -> None:
        if not 0.0 <= balance <= 1.0:
            raise ValueError(f"balance = {balance!r}: allowed [0, 1]")
        self.camera = camera
        size = camera.size
        self.new_K = cv2.fisheye.estimateNewCameraMatrixForUndistortRectify(
            camera.K, camera.D, size, np.eye(3), balance=balance
        )
        self._m1, self._m2 = cv2.fisheye.initUndistortRectifyMap(
            camera.K, camera.D, np.eye(3), self.new_K, size, cv2.CV_16SC2
        )

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        h, w = frame.shape[:2]
        if (w, h) != self.camera.size:
            raise ValueError(f"frame {w}x{h}: the calibration is for {self.camera.size}")
        out: np.ndarray = cv2.remap(
            frame, self._m1, self._m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
        )
        return out
