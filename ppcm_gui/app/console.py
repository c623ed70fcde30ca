"""The console's wiring: bridge, station session, camera service, window, event log.

Everything one console window needs, built in order and torn down in reverse. The camera has
one owner, the :class:`~ppcm_gui.console.camera_service.CameraService` built here: the window
shows it, the survey's simulated turning tool and the captures use its scene.
"""

from __future__ import annotations

import logging
from pathlib import Path

from ppcm_gui.app.options import ConsoleOptions
from ppcm_gui.app.session import Session, connect_failure_text, fault_actions
from ppcm_gui.core import paths

log = logging.getLogger("ppcm_gui")


def _settings(path: Path | None):
    """The settings store: ``--settings`` as an INI file, else the platform's own place."""
    from PySide6.QtCore import QSettings

    if path is not None:
        return QSettings(str(path), QSettings.Format.IniFormat)
    return QSettings(paths.APP, "console")


class Console:
    """Everything one console window needs, built in order and torn down in reverse."""

    def __init__(
        self,
        config,
        options: ConsoleOptions,
        *,
        open_station=None,
        make_worker=None,
        shape_fn=None,
        camera_source=None,
    ) -> None:
        from PySide6.QtCore import QTimer

        from ppcm_gui.console.camera_service import CameraService, default_spec, scene_of
        from ppcm_gui.core.eventlog import EventLog
        from ppcm_gui.widgets.bridge import WorkerBridge
        from ppcm_gui.widgets.main_window import MainWindow

        self.config = config
        self.options = options
        self.settings = _settings(options.settings_path)
        self.bridge = WorkerBridge()
        self.session = Session(
            config, options, self.bridge, open_station=open_station, make_worker=make_worker
        )
        from ppcm_gui.console.true_pose import TruePose
        from ppcm_gui.control.kinematics import ManipulatorModel

        model = ManipulatorModel(config)
        if shape_fn is None:
            shape_fn = model.backbone_points
        # The one camera owner: the window shows it, the survey and the captures read its scene.
        # Its thread poses a simulated endoscope where the plant really is (a real camera images
        # from the true tip), else at the newest snapshot's measured tip pose.
        self.true_pose = TruePose(
            self.session.simulator_query, lambda: self.session.has_simulator, model.tip_pose
        )
        self.camera = CameraService(
            lambda: self.bridge.latest, seed=options.seed, true_pose=self.true_pose
        )
        on_simulator = (options.interface or config.can.interface) == "virtual"
        spec = (
            options.camera or self.settings.value("camera/spec", None) or default_spec(on_simulator)
        )
        camera_error = ""
        try:
            if camera_source is not None:
                self.camera.use(camera_source, spec)
            else:
                self.camera.open(spec)
            self.settings.setValue("camera/spec", spec)
        except Exception as exc:  # a camera driver failure must never stop the console
            camera_error = self.camera.error or f"{spec}: {type(exc).__name__}: {exc}"
        # the embedded simulator's plant lives in the scene the endoscope shows (session)
        self.session.camera_scene = lambda: scene_of(self.camera.spec)
        self._world_note = ""
        capture_dir = paths.data_root(
            options.capture_dir, self.settings.value(paths.DATA_ROOT_KEY, "")
        )
        self.window = MainWindow(
            config,
            self.bridge,
            shape_fn,
            settings=self.settings,
            capture_dir=capture_dir,
            camera=self.camera,
        )
        self.window.connectRequested.connect(self._connect_requested)
        self.window.closing.connect(self.shutdown)
        self.camera_error = camera_error
        if camera_error:
            log.error("camera: %s", camera_error)
            self.window.statusBar().showMessage(f"camera: {camera_error}", 30000)
            self.window.show_problem("Camera not opened", f"camera: {camera_error}")
        self.events = EventLog()
        self.bridge.safeStopChanged.connect(self.events.safe_stop)
        self.bridge.messagesArrived.connect(self.events.messages)
        self.bridge.workerDied.connect(self._worker_died)
        self._fault_timer = QTimer(self.window)
        self._fault_timer.setInterval(200)  # station faults: read from the newest snapshot
        self._fault_timer.timeout.connect(self._watch_faults)
        self._fault_timer.start()
        self._closed = False
        self._connect_requested(True)

    def _watch_faults(self) -> None:
        snap = self.bridge.latest
        if snap is not None:
            self.events.station_faults(snap.station_faults)
        self._watch_world()

    def _watch_world(self) -> None:
        """Say once when the endoscope shows another scene than the simulator's plant is in
        (View > Camera switched while connected): the robot would be a ghost in the picture."""
        from ppcm_gui.console.camera_service import scene_of

        shown = scene_of(self.camera.spec)
        world = self.session.world
        note = ""
        if self.session.connected and shown is not None and world not in ("none", shown):
            note = (
                f"the endoscope shows {shown}, the simulated robot is in {world}: "
                "disconnect and connect again (the Connected button) to move it into the "
                "scene shown"
            )
        if note and note != self._world_note:
            self._notify(note)
            log.info("simulator world: %s", note)
        self._world_note = note

    def _worker_died(self) -> None:
        self.events.worker_died(str(getattr(self.session.worker, "exit_reason", "") or ""))

    def _notify(self, text: str) -> None:
        self.window.statusBar().showMessage(text, 8000)

    def _connect_requested(self, on: bool) -> None:
        worker = self.session.worker
        if on and worker is not None and not worker.is_alive():  # restart a lost process
            self.session.disconnect()
        if on:
            try:
                self.session.connect()
            except Exception as exc:  # one line in the log and on screen, never a traceback
                reason = connect_failure_text(exc)
                self.events.connect_failed(reason)
                self.window.set_connected(False, f"connect failed: {reason}")
                self._notify(f"connect failed: {reason}")
                return
            self.events.connected(self.session.description, self.options.can_source)
            self.window.set_connected(True)
            if self.session.world != "none":
                log.info(
                    "simulator world: %s (the plant touches it, the guard keeps clear of it)",
                    self.session.world,
                )
            if self.options.can_source:
                self._notify(f"connected: {self.options.can_source}")
        else:
            self.session.disconnect()
            self.events.disconnected("by operator")
            self.window.set_connected(False, "disconnected by operator")
        self.window.set_simulator_actions(fault_actions(self.session, self._notify))

    def shutdown(self) -> None:
        """Stop the worker (robot held), release the bus, stop the camera; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._fault_timer.stop()
        try:
            if self.session.connected:
                self.events.disconnected("console closed")
            self.events.close()
            self.session.disconnect()
        finally:
            self.camera.stop()
