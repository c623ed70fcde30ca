"""``ppcm-gui``: parse the command line, start the Qt application and run the console.

``--headless`` runs a script without a GUI instead. By default the control worker and the
station run in a child process (:class:`ppcm_gui.control.process.WorkerProcess`) so GUI painting
cannot delay the 500 Hz loop; ``--in-process`` keeps them in this interpreter (simpler to debug,
and what injected fakes use).
"""

from __future__ import annotations

import logging
import os
import sys
import threading
import time
from pathlib import Path

from ppcm_gui import __version__
from ppcm_gui.app.console import Console, _settings
from ppcm_gui.app.options import _HEADLESS_ONLY, ConsoleOptions, build_parser
from ppcm_gui.core import paths
from ppcm_gui.core.config import ConfigError, load_config, user_config_path

log = logging.getLogger("ppcm_gui")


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
        from ppcm_gui.headless import main as headless_main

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
        scene=args.scene,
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
