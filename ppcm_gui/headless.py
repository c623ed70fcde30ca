"""``ppcm-gui --headless --script moves.toml --record run.csv``: a scripted run without a GUI.

Runs on the embedded simulator by default (or hardware with ``--interface``), records
control-rate telemetry (with simulator ground truth when there is one) and optionally a
curvature plot. The script is validated completely before the station is even opened.
Exit codes: 0 done, 1 the run ended in a safe stop or a failed step, 2 bad arguments/script.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ppcm_gui.config import ConfigError, load_config
from ppcm_gui.control import commands as cmd
from ppcm_gui.control.script import ScriptError, ScriptRunner, load_script

POLL_S = 0.01


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ppcm-gui --headless", description=__doc__.splitlines()[0])
    p.add_argument("--headless", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--script", required=True, type=Path, help="TOML script of timed steps")
    p.add_argument("--record", type=Path, help="CSV telemetry at the control rate")
    p.add_argument("--plot", type=Path, help="PNG of curvature over time (needs --record)")
    p.add_argument("--interface", help="python-can interface (default: config, virtual = sim)")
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
    p.add_argument("--seed", type=int, default=0, help="simulator seed")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        config = load_config(args.config)  # the defaults + the user file, like the console
        steps = load_script(args.script, config)
    except (ConfigError, ScriptError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.plot and not args.record:
        print("error: --plot needs --record", file=sys.stderr)
        return 2
    return run(config, steps, args)


def run(config, steps, args) -> int:
    from ppcm_gui.control.telemetry import TelemetryRecorder, curvature_plot, read_telemetry
    from ppcm_gui.control.worker import ControlWorker
    from ppcm_gui.devices.factory import open_station

    handle = open_station(
        config,
        interface=args.interface,
        channel=args.channel,
        bitrate=args.bitrate,
        seed=args.seed,
        sim_calibrated=not args.uncalibrated,
    )
    recorder = None
    worker = None
    status = 0
    try:
        sim = handle.simulator
        if args.record:
            recorder = TelemetryRecorder(args.record, truth=sim.sim_configuration if sim else None)
        worker = ControlWorker(
            config,
            handle.station,
            backend=handle.description,
            # real hardware starts uncalibrated whatever the flag: only the simulator is known
            # to start straight (the same rule as the console's control process)
            calibrated=not args.uncalibrated and sim is not None,
            on_tick=recorder.put if recorder else None,
            realtime=config.control.realtime,
        )
        worker.start()
        if args.no_compensation:
            worker.send(cmd.SetCompensation(False))
        runner = ScriptRunner(steps)
        say = (lambda *_: None) if args.quiet else (lambda *a: print(*a, flush=True))
        say(f"running {args.script} on {handle.description} ({len(steps)} steps)")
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
        if worker is not None:
            worker.stop()
        if recorder is not None:
            recorder.close()
            if recorder.failure:  # e.g. a full disk: the CSV holds the complete rows only
                print(f"error: {recorder.failure}", file=sys.stderr)
                status = status or 1
            elif recorder.dropped:
                print(f"warning: {recorder.dropped} telemetry rows dropped", file=sys.stderr)
        handle.close()
    if args.plot and args.record:
        import cv2
        import numpy as np

        data = read_telemetry(args.record)
        names = ("proximal", "middle", "distal")
        truth = np.column_stack([data[f"{n}_kappa_true"] for n in names])
        meas = np.column_stack([data[f"{n}_kappa_meas"] for n in names])
        cmd_k = np.column_stack([data[f"{n}_kappa_cmd"] for n in names])
        shown = truth if np.all(np.isfinite(truth)) else meas
        cv2.imwrite(str(args.plot), curvature_plot(data["t_s"], shown, cmd_k))
    return status


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
