"""``ppcm-gui``: the operator console (``--headless`` runs a script without a GUI).

The app owns the long-lived resources (station handle, control worker, camera thread) and the
order they start and stop in; the window only sees the bridge (commands out, snapshots in). The
simulator's fault-injection menu is built here from the session, never by a widget.

By default the control worker and the station run in a child process
(:class:`ppcm_gui.control.process.WorkerProcess`) so GUI painting cannot delay the 500 Hz loop;
``--in-process`` keeps them in this interpreter (simpler to debug, and what injected fakes use).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from ppcm_gui import __version__
from ppcm_gui.core import paths
from ppcm_gui.core.config import ConfigError, load_config, user_config_path

log = logging.getLogger("ppcm_gui")


@dataclass
class ConsoleOptions:
    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = None
    camera: str | None = None  # None: the saved choice, else the simulated endoscope (or test)
    seed: int = 0
    sim_calibrated: bool = True
    settings_path: Path | None = None
    capture_dir: Path | None = None
    config_file: Path | None = None
    can_source: str = ""  # where interface/channel/bitrate came from (shown, logged)
    in_process: bool = False  # control worker + station in this process (else a child process)
    child_nice: int = 0  # niceness change of the control process (negative: best effort)
    extra: dict = field(default_factory=dict)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ppcm-gui", description="PPCM inspection console")
    p.add_argument("--version", action="version", version=f"ppcm-gui {__version__}")
    p.add_argument("--headless", action="store_true", help="scripted run without a GUI")
    p.add_argument(
        "--interface",
        help="python-can interface (default: ppcm config, then python-can's own configuration "
        "CAN_INTERFACE / ~/.canrc, then virtual = the embedded simulator)",
    )
    p.add_argument("--channel", help="python-can channel, e.g. can0")
    p.add_argument("--bitrate", type=int, help="CAN bitrate in bit/s")
    p.add_argument(
        "--camera",
        help="'sim[:scene]' (simulated endoscope; default on the simulator), 'test[:WxH[@fps]]' "
        "(test pattern; default on hardware), a device index or /dev/videoN, a stream URL, or "
        "'gst:<GStreamer pipeline>' (default: the last choice)",
    )
    p.add_argument("--config", type=Path, help="user configuration file (TOML)")
    p.add_argument("--settings", type=Path, help="settings file (window layout, last choices)")
    p.add_argument(
        "--captures",
        type=Path,
        help="inspection data root for this run: captures, sessions, telemetry, video, reports "
        "(default: File > Inspection data folder, else the platform's user data directory)",
    )
    p.add_argument("--seed", type=int, default=0, help="simulator seed")
    p.add_argument("--uncalibrated", action="store_true", help="simulator starts uncalibrated")
    p.add_argument(
        "--in-process",
        action="store_true",
        help="run the control loop and the station in the GUI process (default: a child process)",
    )
    p.add_argument("--screenshot", type=Path, help="render offscreen, save a PNG, exit")
    p.add_argument("--after", type=float, default=3.0, help="seconds of simulation before it")
    p.add_argument("--print-config-path", action="store_true", help="print the user config path")
    p.add_argument(
        "--print-paths", action="store_true", help="print config, data, log and cache places"
    )
    p.add_argument(
        "--install-desktop-entry",
        action="store_true",
        help="add the console with its icon to this user's desktop menu (Linux), then exit",
    )
    h = p.add_argument_group(
        "scripted run without a GUI (with --headless; see ppcm-gui --headless --help)"
    )
    h.add_argument("--script", type=Path, help="TOML script of timed steps")
    h.add_argument("--record", type=Path, help="CSV telemetry at the control rate")
    h.add_argument("--plot", type=Path, help="PNG of curvature over time (needs --record)")
    h.add_argument("--no-compensation", action="store_true", help="tension compensation off")
    h.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


_HEADLESS_ONLY = ("script", "record", "plot", "no_compensation", "quiet")


class Session:
    """Station handle + control worker, (re)connectable; attaches the worker to the bridge.

    In process mode (the default unless ``options.in_process`` or a factory is injected) the
    worker is a :class:`WorkerProcess` that owns the station, and ``handle`` stays None.
    """

    def __init__(
        self,
        config,
        options: ConsoleOptions,
        bridge,
        *,
        open_station: Callable | None = None,
        make_worker: Callable | None = None,
    ) -> None:
        self.config = config
        self.options = options
        self.bridge = bridge
        self._open_station = open_station
        self._make_worker = make_worker
        self.in_process = options.in_process or open_station is not None or make_worker is not None
        self.handle = None
        self.worker = None

    @property
    def connected(self) -> bool:
        return self.worker is not None

    @property
    def simulator(self):
        """The in-process StationNode, or None (hardware, process mode, disconnected)."""
        return None if self.handle is None else getattr(self.handle, "simulator", None)

    @property
    def has_simulator(self) -> bool:
        if self.handle is not None:
            return self.simulator is not None
        return bool(getattr(self.worker, "has_simulator", False))

    @property
    def description(self) -> str:
        if self.handle is not None:
            return self.handle.description
        return getattr(self.worker, "description", "")

    def simulator_call(self, name: str, *args, **kwargs):
        """An allow-listed simulator method, in this process or in the control process."""
        from ppcm_gui.control.process import check_simulator_call

        check_simulator_call(name)
        if self.handle is None and self.worker is not None and self.has_simulator:
            return self.worker.simulator_call(name, *args, **kwargs)
        sim = self.simulator
        if sim is None:
            raise RuntimeError("not connected to the simulator")
        return getattr(sim, name)(*args, **kwargs)

    def connect(self) -> None:
        if self.worker is not None:
            return
        if not self.in_process:
            self._connect_process()
            return
        from ppcm_gui.control.startup import start_station

        running = start_station(self.config, self._spec(), **self._injected)
        handle, worker = running.handle, running.worker
        self.handle, self.worker = handle, worker
        self.bridge.attach(worker)

    def _spec(self):
        """The station the options ask for (the one start-up path builds it)."""
        from ppcm_gui.control.startup import StationSpec

        o = self.options
        return StationSpec(
            interface=o.interface,
            channel=o.channel,
            bitrate=o.bitrate,
            seed=o.seed,
            sim_calibrated=o.sim_calibrated,
        )

    @property
    def _injected(self) -> dict:
        """The tests' station opener / worker factory, when given."""
        out: dict = {}
        if self._open_station is not None:
            out["opener"] = self._open_station
        if self._make_worker is not None:
            out["make_worker"] = self._make_worker
        return out

    def _connect_process(self) -> None:
        from ppcm_gui.control.process import WorkerProcess

        worker = WorkerProcess(self.config, self._spec(), nice=self.options.child_nice)
        worker.start()  # blocks until the child's loop runs (about a second), as opening does
        self.worker = worker
        self.bridge.attach(worker)

    def disconnect(self) -> None:
        """Stop the loop (it holds the robot), then release the bus; idempotent."""
        worker, handle = self.worker, self.handle
        self.worker = self.handle = None
        self.bridge.detach()
        try:
            if worker is not None:
                worker.stop(2.0)
        finally:
            if handle is not None:
                handle.close()


def _settings(path: Path | None):
    """The settings store: ``--settings`` as an INI file, else the platform's own place."""
    from PySide6.QtCore import QSettings

    if path is not None:
        return QSettings(str(path), QSettings.Format.IniFormat)
    return QSettings(paths.APP, "console")


def connect_failure_text(exc: BaseException) -> str:
    """One line for a failed connect: the adapter's own explanation, else type and message."""
    from ppcm_gui.devices.factory import StationOpenError

    text = " ".join(str(exc).split())
    if isinstance(exc, StationOpenError) or (text and type(exc).__name__ == "StationOpenError"):
        return text
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def fault_actions(session: Session, notify: Callable[[str], None]):
    """Simulator menu entries for the plant's faults (empty on hardware)."""
    if not session.has_simulator:
        return []
    try:
        from ppcm_gui.devices.sim.plant import PlantFault
    except ImportError:
        return []
    per_tendon = {"TENDON_BREAK", "SENSOR_STUCK", "SENSOR_DROPPED"}

    def inject(fault, tendon=None):
        def run() -> None:
            if not session.has_simulator:
                notify("not connected to the simulator")
                return
            try:
                session.simulator_call("inject_plant_fault", fault, tendon)
            except Exception as exc:
                notify(f"injection refused: {exc}")
                return
            where = f" on tendon {tendon + 1}" if tendon is not None else ""
            notify(f"simulator: injected {fault.value}{where}")

        return run

    def clear_all() -> None:
        if not session.has_simulator:
            return
        try:
            for fault in PlantFault:
                session.simulator_call("clear_plant_fault", fault)
        except Exception as exc:
            notify(f"clearing refused: {exc}")
            return
        notify("simulator: all injected faults cleared")

    actions: list[tuple[str, Callable]] = []
    for fault in PlantFault:
        if fault.name in per_tendon:
            for t in range(9):
                actions.append((f"{fault.value.capitalize()}: tendon {t + 1}", inject(fault, t)))
        elif fault.name == "MOTOR_STALL":
            actions.append(("Motor stall: ballscrew", inject(fault, None)))
            actions.append(("Motor stall: tendon 1", inject(fault, 0)))
        else:
            actions.append((fault.value.capitalize(), inject(fault, None)))
        actions.append(("-", lambda: None))
    actions.append(("Clear all injected faults", clear_all))
    return actions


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

        from ppcm_gui.console.bridge import WorkerBridge
        from ppcm_gui.console.camera_service import CameraService, default_spec
        from ppcm_gui.core.eventlog import EventLog
        from ppcm_gui.widgets.main_window import MainWindow

        self.config = config
        self.options = options
        self.settings = _settings(options.settings_path)
        self.bridge = WorkerBridge()
        self.session = Session(
            config, options, self.bridge, open_station=open_station, make_worker=make_worker
        )
        if shape_fn is None:
            from ppcm_gui.control.kinematics import ManipulatorModel

            model = ManipulatorModel(config)
            shape_fn = model.backbone_points
        # The one camera owner: the window shows it, the survey and the captures read its scene;
        # its thread takes the tip pose from the newest snapshot.
        self.camera = CameraService(lambda: self.bridge.latest, seed=options.seed)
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


def _screenshot(console: Console, app, path: Path, after_s: float) -> int:
    from PySide6.QtCore import QTimer

    result = {"rc": 1}

    def shoot() -> None:
        ok = console.window.grab().save(str(path))
        result["rc"] = 0 if ok else 1
        if not ok:
            print(f"ppcm-gui: cannot write screenshot {path}", file=sys.stderr)
        console.window.close()

    QTimer.singleShot(int(after_s * 1000), shoot)
    app.exec()
    return result["rc"]


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--headless" in argv:
        from ppcm_gui.console.headless import main as headless_main

        return headless_main(argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    given = [f"--{k.replace('_', '-')}" for k in _HEADLESS_ONLY if getattr(args, k)]
    if given:
        parser.error(f"{', '.join(given)} only with --headless (a scripted run without a GUI)")
    if args.print_config_path:
        print(user_config_path())
        return 0
    if args.install_desktop_entry:
        from ppcm_gui.desktop import main as install_desktop_entry

        return install_desktop_entry()
    if args.print_paths:
        settings = _settings(args.settings)
        root = paths.data_root(args.captures, settings.value(paths.DATA_ROOT_KEY, ""))
        print(f"config    {user_config_path()}")
        print(f"settings  {settings.fileName()}")
        print(f"data      {root}  (File > Inspection data folder)")
        print(f"logs      {paths.log_dir()}")
        print(f"cache     {paths.cache_dir()}")
        return 0
    if args.after < 0 or args.after > 3600:
        print(f"ppcm-gui: --after {args.after}: out of range, allowed [0, 3600] s", file=sys.stderr)
        return 2
    try:
        config = load_config(args.config)
    except ConfigError as exc:
        print(f"ppcm-gui: {exc}", file=sys.stderr)
        return 2
    from ppcm_gui.devices.can_config import resolve_can
    from ppcm_gui.devices.factory import StationOpenError

    try:
        can_choice = resolve_can(config, args.interface, args.channel, args.bitrate)
    except StationOpenError as exc:
        print(f"ppcm-gui: {exc}", file=sys.stderr)
        return 2
    if args.camera is not None and args.screenshot is not None:
        problem = camera_problem(args.camera)  # the GUI opens anyway and says it in a dialog
        if problem:
            print(f"ppcm-gui: {problem}", file=sys.stderr)
            return 2
    if args.screenshot is not None:
        os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    from ppcm_gui.core.logs import close_logging, setup_logging
    from ppcm_gui.qtcheck import explain_platform_failure

    log_file = setup_logging()
    log.info("ppcm-gui %s starting; log %s; %s", __version__, log_file, can_choice.summary)
    hint = explain_platform_failure()
    if hint:
        print(f"ppcm-gui: {hint}", file=sys.stderr)
        close_logging()
        return 2
    from PySide6.QtWidgets import QApplication

    from ppcm_gui.widgets.theme import apply_theme

    app = QApplication.instance() or QApplication([sys.argv[0]])
    app.setApplicationName("ppcm-gui")
    app.setDesktopFileName("ppcm-gui")  # matches the installed .desktop entry
    from PySide6.QtGui import QIcon

    from ppcm_gui.core.resources import resource_path

    app.setWindowIcon(QIcon(str(resource_path("icons", "ppcm-gui.svg"))))
    apply_theme(app)
    options = ConsoleOptions(
        interface=can_choice.interface,
        channel=can_choice.channel,
        bitrate=can_choice.bitrate,
        camera=args.camera,
        seed=args.seed,
        sim_calibrated=not args.uncalibrated,
        settings_path=args.settings,
        capture_dir=args.captures,
        config_file=args.config,
        can_source=can_choice.summary,
        in_process=args.in_process,
    )
    console = Console(config, options)
    console.window.log_dir = log_file.parent if log_file is not None else paths.log_dir()
    console.window.can_source = can_choice.summary
    try:
        if args.screenshot is not None:
            if console.camera_error:
                print(f"ppcm-gui: camera: {console.camera_error}", file=sys.stderr)
                console.window.close()
                return 2
            if os.environ.get("QT_QPA_PLATFORM") == "offscreen":
                console.window.resize(1600, 1000)  # no real screen to fit: the full layout
            console.window.show()
            return _screenshot(console, app, args.screenshot, args.after)
        console.window.show()
        return app.exec()
    finally:
        console.shutdown()
        _join_stragglers()
        log.info("ppcm-gui stopped")
        close_logging()


def camera_problem(spec: str) -> str:
    """Why ``--camera spec`` cannot work ("" if it may), without opening a device."""
    from ppcm_gui.console.camera_service import camera_problem as problem

    return problem(spec)


def _join_stragglers(timeout: float = 1.0) -> None:
    """Give non-daemon helper threads a moment so the interpreter exits promptly."""
    deadline = time.monotonic() + timeout
    for t in threading.enumerate():
        if t is not threading.main_thread() and not t.daemon:
            t.join(max(0.0, deadline - time.monotonic()))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
