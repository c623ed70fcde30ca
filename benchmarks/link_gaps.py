"""Gap distributions of the control link, quiet and loaded: the data the ride-through
thresholds are chosen from (docs/reliability.md, "Ride-through").

    .venv/bin/python benchmarks/link_gaps.py [--seconds 60] [--hogs N] [--no-realtime]

What the control process holds (worker + driver + threaded simulator, as in the console's
child process, without a GUI) runs a bending/rotating/push-pull operator for ``--seconds``, once
on the host as it is and once with ``--hogs`` busy loops. Per phase it prints percentiles
(p50, p99, p99.9, max) of:
- the loop period (each tick sends the console heartbeat, so this is the gap the station's
  watchdog sees; compare with control.link_timeout_s);
- the feedback age at each tick (now minus the newest sample's reception stamp; compare with
  the worker's FEEDBACK_STALE_S pause and the link timeout);
- the station's own view: console velocity command age at each station period, i.e. the gap
  that the station's VELOCITY_STALE_S ride-through sees.
and the number of ticks that a given threshold would have paused or latched.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ppcm_gui.control.realtime import raise_process_threads
from ppcm_gui.control.worker import FEEDBACK_STALE_S, ControlWorker
from ppcm_gui.core import commands as cmd
from ppcm_gui.core.config import load_config
from ppcm_gui.devices.factory import open_station
from ppcm_gui.devices.sim import station_node

OPERATION = (
    cmd.SetSectionVelocity(2, kappa_dot=0.004),
    cmd.SetSectionVelocity(1, phi_dot=0.5, kappa_dot=0.001),
    cmd.SetSectionVelocity(2, kappa_dot=-0.004),
    cmd.SetSectionVelocity(0, s_dot=4.0),
    cmd.SetSectionVelocity(0, s_dot=-4.0),
)


def phase(seconds: float, realtime: bool, sim_process: bool) -> dict[str, np.ndarray | int]:
    config = load_config(use_user_file=False)
    if realtime:  # as the control process does: its threads inherit SCHED_FIFO 40
        raise_process_threads()
    try:
        return _phase(config, seconds, realtime, sim_process)
    finally:
        if realtime:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def _phase(config, seconds: float, realtime: bool, sim_process: bool) -> dict:
    # as the console's control process: with the simulator in its own process, the loop also
    # receives itself (no driver thread beside it)
    handle = open_station(config, sim_process=sim_process, receive_in_loop=sim_process)
    periods: list[float] = []
    ages: list[float] = []
    hb_ages: list[float] = []
    cmd_ages: list[float] = []
    station = handle.station
    real_latest = station.latest

    def latest():
        fb = real_latest()
        if fb is not None:
            ages.append(time.perf_counter() - fb.t)
        return fb

    station.latest = latest  # type: ignore[method-assign]
    real_health = station.health

    def health():
        h = real_health()
        hb_ages.append(h.heartbeat_age_s)
        return h

    station.health = health  # type: ignore[method-assign]
    node = handle.simulator
    if not sim_process:  # the station's view: how old the newest velocity command is
        real_commands_now = node._commands_now

        def commands_now(now):
            out = real_commands_now(now)
            newest = max(node._vel_t)
            if newest > -1e30:
                cmd_ages.append(now - newest)
            return out

        node._commands_now = commands_now
    worker = ControlWorker(
        config,
        station,
        backend=handle.description,
        on_tick=lambda r: periods.append(r.period_s),
        realtime=realtime,
    )
    worker.start()
    stops: list[str] = []
    try:
        time.sleep(1.5)
        end = time.perf_counter() + seconds
        k = 0
        while time.perf_counter() < end:
            worker.send(OPERATION[(k // 40) % len(OPERATION)])
            k += 1
            time.sleep(0.05)
            if worker.safe_stop is not None:
                stops.append(f"{worker.safe_stop.cause.value}: {worker.safe_stop.detail}")
                worker.send(cmd.AcknowledgeSafeStop())
                time.sleep(0.3)
        note = worker.latest_snapshot().loop.note
    finally:
        worker.stop()
        handle.close()
    return {
        "period": np.array(periods[500:]) * 1e3,
        "age": np.array(ages[500:]) * 1e3,
        "hb_age": np.array(hb_ages[500:]) * 1e3,
        "cmd_age": np.array(cmd_ages[500:]) * 1e3,
        "stops": stops,
        "note": note,
    }


def _row(label: str, values: np.ndarray) -> str:
    if values.size == 0:
        return f"{label:<34} (no data)"
    p = np.percentile(values, (50, 99, 99.9))
    return (
        f"{label:<34}{p[0]:9.2f}{p[1]:9.2f}{p[2]:9.2f}{values.max():9.2f}  ms ({values.size} ticks)"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--hogs", type=int, default=os.cpu_count() or 2)
    ap.add_argument("--no-realtime", action="store_true")
    ap.add_argument(
        "--sim-process",
        action="store_true",
        help="the simulator in a process of its own (as the console runs it)",
    )
    args = ap.parse_args(argv)
    config = load_config(use_user_file=False)
    thresholds = {
        "feedback pause (worker)": FEEDBACK_STALE_S * 1e3,
        "velocity ride-through (station)": station_node.VELOCITY_STALE_S * 1e3,
        "link timeout / watchdog": config.control.link_timeout_s * 1e3,
    }
    results = {}
    results["quiet"] = phase(args.seconds, not args.no_realtime, args.sim_process)
    hogs = [
        subprocess.Popen(
            [sys.executable, "-c", "while True: pass"],
            preexec_fn=lambda: os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0)),
        )
        for _ in range(args.hogs)
    ]
    try:
        time.sleep(1.0)
        results[f"{args.hogs} hogs"] = phase(args.seconds, not args.no_realtime, args.sim_process)
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    for name, r in results.items():
        print(f"\n{name}: {r['note']}; safe stops {len(r['stops'])}")
        for stop in r["stops"][:5]:
            print(f"  stop: {stop}")
        print(f"{'':<34}{'p50':>9}{'p99':>9}{'p99.9':>9}{'max':>9}")
        print(_row("loop period (heartbeat gap)", r["period"]))
        print(_row("feedback age at the tick", r["age"]))
        print(_row("station heartbeat age at the tick", r["hb_age"]))
        print(_row("velocity command age at station", r["cmd_age"]))
        print(
            "  ticks past the thresholds: "
            + ", ".join(
                f"{k} {v:g} ms: "
                + str(int(np.sum((r["age"] if "worker" in k else r["cmd_age"]) > v)))
                if "link" not in k
                else f"{k} {v:g} ms: {int(np.sum(r['period'] > v))}"
                for k, v in thresholds.items()
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
