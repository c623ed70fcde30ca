"""The console's one camera (no Qt): opens a source, runs its thread, feeds it the tip pose.

One owner: the app's wiring builds the :class:`CameraService` and stops it at exit; the window
only shows :meth:`CameraService.view` and asks for a switch (View > Camera). The camera thread
reads the tip pose from the newest snapshot itself (the provider the wiring passes in), so no
widget feeds the camera.

In simulation the service also owns the one :class:`~ppcm_gui.devices.sim.scene.Scene` the
simulated endoscope renders (:attr:`CameraService.scene`): the simulated turning tool turns that
scene and capture naming casts its ray into it, so a capture is named after the blade the
picture shows, wherever the tool has turned the rotor.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from ppcm_gui.devices.camera import (
    SPEC_HELP,
    CameraError,
    CameraSource,
    CameraThread,
    Frame,
    check_scene,
    open_camera,
)
from ppcm_gui.devices.camera_listing import list_cameras
from ppcm_gui.devices.camera_rendered import SimulatedEndoscope

if TYPE_CHECKING:
    import numpy as np

    from ppcm_gui.core.snapshot import Snapshot
    from ppcm_gui.devices.sim.scene import Scene

# Re-exported: widgets see cameras only through this service (never ppcm_gui.devices).
__all__ = ["SPEC_HELP", "CameraError", "CameraService", "CameraView", "Frame", "scene_of"]

log = logging.getLogger(__name__)

#: Scenes of the simulated endoscope offered in View > Camera (resources/scenes/*.toml).
SCENES = ("compressor", "turbine")
#: Internal render scale of the simulated endoscope in the console. Measured on the 2-core
#: development machine with the control loop in its child process (see docs/console.md): 0.5
#: gave 21 frames/s, 0.35 the full 30.
SIM_INTERNAL_SCALE = 0.35
STOP_TIMEOUT_S = 1.0

Opener = Callable[[str], "tuple[CameraSource, Scene | None]"]  # spec -> (source, scene or None)


def scene_of(spec: str | None) -> str | None:
    """Scene name of a "sim[:scene]" camera spec, None for any other camera."""
    text = (spec or "").strip()
    if text != "sim" and not text.startswith("sim:"):
        return None
    return text[4:] or "compressor"


def default_spec(on_simulator: bool) -> str:
    """The camera a first start opens: the simulator comes with its endoscope."""
    return "sim" if on_simulator else "test"


def open_source(
    spec: str, *, seed: int = 0, internal_scale: float = SIM_INTERNAL_SCALE
) -> tuple[CameraSource, Scene | None]:
    """(source, scene) for a camera spec; the scene is None unless the source renders one.

    The simulated endoscope renders the scene object returned here, so whoever holds it (the
    turning tool, capture naming) sees the geometry the picture shows.
    """
    source = open_camera(spec, seed=seed, internal_scale=internal_scale)
    return source, source.scene if isinstance(source, SimulatedEndoscope) else None


def camera_problem(spec: str) -> str:
    """Why ``spec`` cannot work ("" if it may), without opening a device."""
    name = scene_of(spec)
    try:
        if name is not None:
            check_scene(name, spec)
        else:
            open_camera(spec)  # parses and validates only; nothing is opened before start()
    except CameraError as exc:
        return str(exc)
    return ""


@dataclass(frozen=True, slots=True)
class CameraChoices:
    """The entries of View > Camera: (spec, label) pairs, and which one is current."""

    choices: tuple[tuple[str, str], ...]
    devices_found: bool  # False: the menu says "(no camera device found)"
    current: str | None  # the spec of the entry to check, None for none


def camera_choices(current_spec: str) -> CameraChoices:
    """Test pattern, simulated scenes, the cameras the OS reports now, and the last one used."""
    choices = [("test", "Test pattern")]
    choices += [(f"sim:{name}", f"Scene: {name} (simulated endoscope)") for name in SCENES]
    try:
        devices = list_cameras()
    except OSError:
        devices = []
    choices += [(d.spec, f"Camera {d.spec}: {d.label}") for d in devices]
    known = {spec for spec, _ in choices}
    name = scene_of(current_spec)
    if current_spec and current_spec not in known and name is None:
        choices.append((current_spec, f"Last used: {current_spec}"))
    return CameraChoices(tuple(choices), bool(devices), menu_key(current_spec))


def menu_key(spec: str) -> str | None:
    """The View > Camera entry of a spec ("sim" is the entry "sim:compressor")."""
    name = scene_of(spec)
    return (spec or None) if name is None else f"sim:{name}"


@dataclass(frozen=True, slots=True)
class CameraView:
    """What the window shows of the camera: the newest frame and its health."""

    frame: Frame | None
    description: str  # "no camera" when none is open
    fps: float
    age_s: float  # since the newest frame; inf before the first or with no camera
    error: str  # the thread's last error, or why the last open failed


class _PosedBySnapshots:
    """A source posed by the camera thread itself: the true pose when the provider has one
    (the simulator's plant, ``console/true_pose``), else the newest snapshot's measured one."""

    def __init__(
        self,
        source: CameraSource,
        snapshot: Callable[[], Snapshot | None],
        true_pose: Callable[[], np.ndarray | None] | None = None,
    ) -> None:
        self.source = source
        self._snapshot = snapshot
        self._true_pose = true_pose
        self.description = source.description
        self.nominal_fps = source.nominal_fps

    def open(self) -> None:
        self.source.open()

    def read(self, tip_pose: np.ndarray | None) -> np.ndarray | None:
        if self._true_pose is not None:  # a physical camera ignores the pose it is given
            true = self._true_pose()
            if true is not None:
                return self.source.read(true)
        snap = self._snapshot()
        return self.source.read(tip_pose if snap is None else snap.tip_pose)

    def close(self) -> None:
        self.source.close()


class CameraService:
    """Owns the console's camera thread (at most one) and, in simulation, its scene.

    Every method is called from one thread (the GUI thread or a test); the frame and the scene
    are read by reference from other threads (survey counter), which is safe because both are
    swapped atomically.
    """

    def __init__(
        self,
        snapshot: Callable[[], Snapshot | None] = lambda: None,
        *,
        seed: int = 0,
        opener: Opener | None = None,
        true_pose: Callable[[], np.ndarray | None] | None = None,
    ) -> None:
        """``snapshot`` returns the newest robot snapshot (the bridge's); a pose-driven source
        renders from ``true_pose()`` when that gives one (the simulator's true tip frame), else
        from the snapshot's measured tip pose. ``opener`` builds (source, scene) from a spec."""
        self._snapshot = snapshot
        self._true_pose = true_pose
        self._opener: Opener = opener or (lambda spec: open_source(spec, seed=seed))
        self._thread: CameraThread | None = None
        self.spec = ""
        self.scene: Scene | None = None  # the simulated endoscope's scene, None for a real camera
        self.error = ""  # why the last open failed, "" after a success

    # ----- lifecycle
    def open(self, spec: str) -> None:
        """Switch to the camera ``spec``; on failure the current camera keeps running.

        Raises :class:`CameraError` (or the driver's exception) with the reason, also kept in
        :attr:`error`.
        """
        try:
            source, scene = self._opener(spec)
            self.use(source, spec, scene)
        except Exception as exc:
            self.error = (
                str(exc) if isinstance(exc, CameraError) else f"{spec}: {type(exc).__name__}: {exc}"
            )
            raise

    def use(self, source: CameraSource, spec: str = "", scene: Scene | None = None) -> None:
        """Run ``source`` (already built, e.g. by a test) as the camera; stops the old one."""
        thread = CameraThread(_PosedBySnapshots(source, self._snapshot, self._true_pose))
        thread.start()  # raises before anything is replaced
        old, self._thread = self._thread, thread
        self.spec, self.scene, self.error = spec, scene, ""
        if old is not None:
            old.stop(STOP_TIMEOUT_S)

    def stop(self) -> None:
        """Stop the camera thread and release the device; idempotent."""
        thread, self._thread = self._thread, None
        self.scene = None
        if thread is not None:
            thread.stop(STOP_TIMEOUT_S)

    # ----- data flow
    @property
    def running(self) -> bool:
        return self._thread is not None

    @property
    def description(self) -> str:
        thread = self._thread
        return "no camera" if thread is None else thread.source.description

    def latest(self) -> Frame | None:
        thread = self._thread
        return None if thread is None else thread.latest()

    def view(self) -> CameraView:
        thread = self._thread
        if thread is None:
            return CameraView(None, "no camera", 0.0, float("inf"), self.error)
        st = thread.stats()
        return CameraView(thread.latest(), thread.source.description, st.fps, st.age_s, st.error)
