"""Manual captures and window screenshots (no Qt): one place decides how a frame is saved.

With an inspection session open a capture goes through :meth:`Session.capture` (its naming,
folder and index); without one it goes to the capture folder under ``capture_NNNN``. Either way
the sidecar holds the robot state of the newest snapshot, flagged when that snapshot is older
than the frame allows. In simulation the session names the capture from the scene the camera
service owns: the scene as the turning tool has turned it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ppcm_gui.inspection.capture import Capture, CaptureWriter, sidecar_from_snapshot
from ppcm_gui.inspection.session import Session

if TYPE_CHECKING:
    from ppcm_gui.core.snapshot import Snapshot
    from ppcm_gui.devices.sim.scene import Scene

#: A snapshot older than this is flagged in the sidecar: the control loop stalled.
STALE_SNAPSHOT_S = 0.3


@dataclass(frozen=True, slots=True)
class CaptureContext:
    """What the console shows when the operator captures (saved with the frame)."""

    camera: str  # the camera's description
    frame_seq: int
    rotation_cw_deg: int  # how the picture is shown (the image is saved unrotated)
    frozen: bool
    section: int  # the selected section
    mode: str  # the teleoperation mode


class CaptureService:
    """Saves captures and screenshots under ``capture_dir``; never overwrites a file.

    ``scene`` returns the scene the camera renders (None for a real camera), read at each
    capture so a camera switch or a turned rotor is always current.
    """

    def __init__(
        self,
        capture_dir: Path | str,
        *,
        scene: Callable[[], Scene | None] = lambda: None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.capture_dir = Path(capture_dir)
        self.writer = CaptureWriter(self.capture_dir)
        self.screenshots = CaptureWriter(self.capture_dir, prefix="screenshot")
        self._scene = scene
        self._clock = clock
        self.last: Capture | None = None

    @property
    def scene(self) -> Scene | None:
        """The scene captures are named from now (the camera service's), None for a real camera."""
        return self._scene()

    def capture(
        self,
        image: np.ndarray,
        snapshot: Snapshot | None,
        context: CaptureContext,
        session: Session | None = None,
        *,
        extra: dict[str, Any] | None = None,
    ) -> Capture:
        """Save ``image`` (through ``session`` when one is open); raises CaptureError,
        InspectionError or OSError with the reason, and nothing is half-written.

        ``extra``: more sidecar entries (s16 hook, issue 16: ``measurement`` results and the
        ``undistortion`` flag)."""
        more = dict(extra or {})
        extra = {
            "frame_seq": context.frame_seq,
            "display": {"rotation_cw_deg": context.rotation_cw_deg, "frozen": context.frozen},
            "selected_section": context.section,
            **more,
        }
        if session is not None:
            cap = self._session_capture(session, image, snapshot, context, extra)
        else:
            cap = self.writer.save(image, self._sidecar(snapshot, context, extra))
        self.last = cap
        return cap

    def _sidecar(
        self, snapshot: Snapshot | None, context: CaptureContext, extra: dict[str, Any]
    ) -> dict[str, Any]:
        extra = {"camera": context.camera, **extra}
        if snapshot is None:
            return {"backend": "disconnected", "warning": "no robot state", **extra}
        meta = sidecar_from_snapshot(snapshot, **extra)
        if self._clock() - snapshot.t > STALE_SNAPSHOT_S:
            meta["warning"] = "robot state older than the frame: control loop stalled"
        return meta

    def _session_capture(
        self,
        session: Session,
        image: np.ndarray,
        snapshot: Snapshot | None,
        context: CaptureContext,
        extra: dict[str, Any],
    ) -> Capture:
        camera = {
            "source": context.camera,
            "frame_seq": context.frame_seq,
            "rotation_cw_deg": context.rotation_cw_deg,
            "frozen": context.frozen,
        }
        extra["mode"] = context.mode
        rec = session.capture(image, snapshot, scene=self.scene, camera=camera, extra=extra)
        return Capture(
            len(session.captures), session.folder / rec.image, session.folder / rec.sidecar
        )

    def screenshot(self, image: np.ndarray) -> Capture:
        """A window screenshot beside the captures (``screenshot_NNNN.png``)."""
        return self.screenshots.save(image, {"kind": "window screenshot"})
