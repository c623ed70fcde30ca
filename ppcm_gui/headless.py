"""``ppcm-gui --headless --script moves.toml --record run.csv``: a scripted run without a GUI.

Runs on the embedded simulator by default (or hardware with ``--interface``), records
control-rate telemetry (with simulator ground truth when there is one) and optionally a
curvature plot. The script is validated completely before the station is even opened.
Exit codes: 0 done, 1 the run ended in a safe stop or a failed step, 2 bad arguments/script,
3 the CAN adapter or an output file could not be opened (one line says what and what to try).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from ppcm_gui.console.script import ScriptError, ScriptRunner, load_script
from ppcm_gui.core import commands as cmd
from ppcm_gui.core.config import ConfigError, load_config
from ppcm_gui.devices.factory import BitrateError

if TYPE_CHECKING:
    from ppcm_gui.control.startup import StationSpec

STARTUP_WAIT_S = 30.0
POLL_S = 0.01


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ppcm-gui --headless", description=__doc__.splitlines()[0])
    p.add_argument("--headless", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--script", required=True, type=Path, help="TOML script of timed steps")
    p.add_argument("--record", type=Path, help="CSV telemetry at the control rate")
    p.add_argument("--plot", type=Path, help="PNG of curvature over time (needs --record)")
    p.add_argument(
        "--interface",
        help="python-can interface (default: ppcm config, then python-can's own configuration "
        "CAN_INTERFACE / ~/.canrc, then virtual = the embedded simulator)",
    )
    p.add_argument("--channel", help="python-can channel")
    p.add_argument("--bitrate", type=int, help="CAN bitrate")
    p.add_argument(
        "--config",
        type=Path,
        help="user config file merged over the defaults (default: the "
        "platform location, see ppcm-gui --print-config-path)",
    )
    p.add_argument("--no-compensation", action="store_true", help="tension compensation off")
    p.add_argument(
        "--uncalibrated",
        action="store_true",
        help="simulator powers up uncalibrated; the script must calibrate",
    )
    p.add_argument(
        "--no-simulator",
        action="store_true",
        help="treat the bus as hardware even on the virtual interface (a station that another "
        "program serves on the same bus): no embedded simulator, the run starts uncalibrated",
    )
    p.add_argument("--seed", type=int, default=0, help="simulator seed")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from ppcm_gui.core.logs import close_logging, setup_logging

    setup_logging(stderr_level=logging.ERROR)  # python-can's warnings go to the file, not here
    try:
        return _main(args)
    finally:
        close_logging()


def _main(args) -> int:
    try:
        config = load_config(args.config)  # the defaults + the user file, like the console
        steps = load_script(args.script, config)
    except (ConfigError, ScriptError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.plot and not args.record:
        print("error: --plot needs --record", file=sys.stderr)
        return 2
    for flag, path in (("--record", args.record), ("--plot", args.plot)):
        problem = output_problem(path)
        if problem:
            print(f"error: {flag} {path}: {problem}", file=sys.stderr)
            return 2
    from ppcm_gui.devices.can_config import resolve_can
    from ppcm_gui.devices.factory import StationOpenError

    try:
        choice = resolve_can(config, args.interface, args.channel, args.bitrate)
        args.interface, args.channel, args.bitrate = (
            choice.interface,
            choice.channel,
            choice.bitrate,
        )
        args.can_source = choice.summary
        return run(config, steps, args)
    except BitrateError as exc:
        return _fail(str(exc), 2)
    except StationOpenError as exc:
        return _fail(str(exc), 3)
    except BrokenPipeError:  # stdout closed early (``| head``): not an error of the run
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except OSError as exc:  # an output file failed after the checks (disk full, permissions)
        if not exc.filename:
            raise
        reason = exc.strerror or exc
        return _fail(f"cannot write {exc.filename}: {reason}; check the disk and the path", 3)


def _fail(message: str, code: int) -> int:
    """One line on stderr and in the log; the exit code."""
    logging.getLogger("ppcm_gui.headless").info("headless run refused: %s", message)
    print(f"error: {message}", file=sys.stderr)
    return code


def output_problem(path: Path | None) -> str:
    """Why ``path`` cannot be written as a new output file ("" when it can), checked up front so
    a typo fails before the station is opened."""
    if path is None:
        return ""
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        return "is a directory; give a file name"
    if not parent.is_dir():
        return f"directory {parent} does not exist; create it first or choose another path"
    if not os.access(parent, os.W_OK):
        return f"directory {parent} is not writable; choose another path"
    return ""


def station_spec(args: argparse.Namespace) -> StationSpec:
    """The station of a headless run: the embedded simulator, or hardware by the CAN choice."""
    from ppcm_gui.control.startup import StationSpec

    return StationSpec(
        interface=args.interface,
        channel=args.channel,
        bitrate=args.bitrate,
        embedded_simulator=False if getattr(args, "no_simulator", False) else None,
        seed=args.seed,
        sim_calibrated=not args.uncalibrated,
    )


def run(config, steps, args) -> int:
    from ppcm_gui.control.startup import start_station
    from ppcm_gui.control.telemetry import TelemetryRecorder, read_telemetry
    from ppcm_gui.core.eventlog import EventLog

    recorder: TelemetryRecorder | None = None

    def record(handle):
        nonlocal recorder
        if not args.record:
            return None
        sim = handle.simulator
        recorder = TelemetryRecorder(args.record, truth=sim.sim_configuration if sim else None)
        return recorder.put

    running = start_station(
        config, station_spec(args), on_tick_for=record, realtime=config.control.realtime
    )
    handle, worker = running.handle, running.worker
    events = EventLog()
    events.connected(handle.description, getattr(args, "can_source", ""))
    status = 0
    try:
        # the script's clock starts with the loop: entering real time (locking memory, say)
        # may take a while, and a step must not run out before the loop has seen it
        t_wait = time.perf_counter() + STARTUP_WAIT_S
        while worker.latest_snapshot() is None and worker.is_alive():
            if time.perf_counter() > t_wait:
                raise RuntimeError(f"the control loop published nothing within {STARTUP_WAIT_S} s")
            time.sleep(POLL_S)
        if args.no_compensation:
            worker.send(cmd.SetCompensation(False))
        runner = ScriptRunner(steps)
        say = (lambda *_: None) if args.quiet else (lambda *a: print(*a, flush=True))
        say(f"running {args.script} on {handle.description} ({len(steps)} steps)")
        if getattr(args, "can_source", ""):
            say(args.can_source)
        label = None
        while not runner.done:
            snap = worker.latest_snapshot()
            for c in runner.update(time.perf_counter(), snap):
                worker.send(c)
            if recorder is not None:
                recorder.phase = runner.label
            if runner.label != label:
                label = runner.label
                say(f"step {runner.index + 1}/{len(steps)} {label}")
            for s in worker.drain_snapshots():
                events.snapshot(s)
                for m in s.messages:
                    say(f"  {m}")
                runner.observe(s)  # a refused step fails the run (exit 1)
                if s.safe_stop is not None:
                    runner.done = True
                    runner.failure = f"safe stop: {s.safe_stop.cause.value}: {s.safe_stop.detail}"
            if not worker.is_alive():
                runner.failure = runner.failure or "control loop ended"
                break
            time.sleep(POLL_S)
        worker.send(cmd.StopMotion())
        time.sleep(0.05)
        if runner.failure:
            events.messages([f"run failed: {runner.failure}"])
            print(f"run failed: {runner.failure}", file=sys.stderr)
            status = 1
        snap = worker.latest_snapshot()
        if snap is not None:
            say(
                f"loop {snap.loop.rate_hz:.0f} Hz, jitter p99 {snap.loop.jitter_p99_ms:.3f} ms, "
                f"compute {snap.loop.tick_compute_us:.0f} us, overruns {snap.loop.overruns}"
            )
            if snap.loop.note:
                say(snap.loop.note)
    finally:
        running.stop()
        if recorder is not None:
            recorder.close()
            if recorder.failure:  # e.g. a full disk: the CSV holds the complete rows only
                print(f"error: {recorder.failure}", file=sys.stderr)
                status = status or 1
            elif recorder.dropped:
                print(f"warning: {recorder.dropped} telemetry rows dropped", file=sys.stderr)
        events.close()
        events.disconnected("run ended")
    if args.plot and args.record:
        import numpy as np

        from ppcm_gui.plot import save_curvature_plot

        data = read_telemetry(args.record)
        names = ("proximal", "middle", "distal")
        truth = np.column_stack([data[f"{n}_kappa_true"] for n in names])
        meas = np.column_stack([data[f"{n}_kappa_meas"] for n in names])
        cmd_k = np.column_stack([data[f"{n}_kappa_cmd"] for n in names])
        shown = truth if np.all(np.isfinite(truth)) else meas
        save_curvature_plot(args.plot, data["t_s"], shown, cmd_k)
    return status


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
