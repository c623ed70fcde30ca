"""The console's command line: options and the argument parser (no Qt)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path

from ppcm_gui import __version__


@dataclass
class ConsoleOptions:
    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = None
    camera: str | None = None  # None: the saved choice, else the simulated endoscope (or test)
    # The embedded simulator's world (the plant touches it, the guard keeps clear of it): a
    # scene name or file, "none" = free space, None = the config's, else the endoscope's scene.
    scene: str | None = None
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
    p.add_argument(
        "--scene",
        help="the embedded simulator's world: 'compressor', 'turbine', a scene file or 'none' "
        "(free space); the plant touches it and the clearance guard keeps clear of it "
        "(default: the config's sim.scene, else the simulated endoscope's scene)",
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
