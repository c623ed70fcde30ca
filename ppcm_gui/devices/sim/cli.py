"""``ppcm-sim``: run the emulated drive station stand-alone on a CAN adapter (or ``virtual``).

Lets a console on another machine (or another process on a ``vcan`` channel) be tested against
the simulator exactly as against the hardware. Prints one status line per second; Ctrl-C stops
the node and releases the adapter cleanly.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Sequence
from typing import TYPE_CHECKING

import can

from ppcm_gui import __version__
from ppcm_gui.core.config import ConfigError, load_config

if TYPE_CHECKING:  # imported in main(), once the config has loaded
    from ppcm_gui.devices.sim.station_node import StationNode


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="ppcm-sim", description="Emulated PPCM drive station on a python-can bus."
    )
    p.add_argument("--version", action="version", version=f"ppcm-sim {__version__}")
    p.add_argument("--interface", required=True, help="python-can interface, e.g. socketcan")
    p.add_argument("--channel", required=True, help="adapter channel, e.g. can0 or vcan0")
    p.add_argument("--bitrate", type=int, default=None, help="bit/s (default from config)")
    p.add_argument("--rate", type=float, default=500.0, help="station loop rate in Hz")
    p.add_argument("--uncalibrated", action="store_true", help="power up with slack tendons")
    p.add_argument("--seed", type=int, default=0, help="seed of sensor noise and frame loss")
    p.add_argument("--config", default=None, help="user config file (default: platform path)")
    p.add_argument("--duration", type=float, default=None, help=argparse.SUPPRESS)  # tests
    return p


def status_line(node: StationNode) -> str:
    """One line: station mode, faults, traffic and rejects."""
    state, faults = node.sim_state()
    stats = node.sim_stats()
    rejects = sum(node.sim_rejects().values())
    fault_text = (faults.name or str(int(faults))) if faults else "none"
    return (
        f"{state.name:<9} faults={fault_text:<24} "
        f"{node.sim_frames_per_second():6.0f} frames/s "
        f"load {node.sim_bus_load_percent():5.1f} % "
        f"tx {stats['tx_frames']} rx {stats['rx_frames']} rejects {rejects} "
        f"overruns {stats['overruns']}"
    )


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        config = load_config(args.config)
    except ConfigError as exc:
        print(f"ppcm-sim: {exc}", file=sys.stderr)
        return 2
    bitrate = args.bitrate or config.can.bitrate
    from ppcm_gui.devices.sim.plant import Plant
    from ppcm_gui.devices.sim.station_node import StationNode

    try:
        bus = can.Bus(interface=args.interface, channel=args.channel, bitrate=bitrate)
    except (can.CanError, ValueError, OSError, ImportError) as exc:
        print(f"ppcm-sim: cannot open {args.interface}:{args.channel}: {exc}", file=sys.stderr)
        return 1
    stop = threading.Event()
    previous = signal.getsignal(signal.SIGINT)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        try:
            plant = Plant(config, seed=args.seed, calibrated=not args.uncalibrated)
            node = StationNode(bus, plant, config, rate_hz=args.rate, seed=args.seed)
        except (ValueError, ConfigError) as exc:
            print(f"ppcm-sim: {exc}", file=sys.stderr)
            return 2
        node.start()
        print(
            f"ppcm-sim: station on {args.interface}:{args.channel} at {bitrate} bit/s, "
            f"{args.rate:g} Hz; Ctrl-C stops",
            flush=True,
        )
        elapsed = 0.0
        try:
            while not stop.wait(1.0):
                elapsed += 1.0
                print(status_line(node), flush=True)
                if args.duration is not None and elapsed >= args.duration:
                    break
        finally:
            node.stop()
    finally:
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, previous)
        bus.shutdown()
    print("ppcm-sim: stopped", flush=True)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
