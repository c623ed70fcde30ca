"""Benchmark of the CAN link to the simulated station: traffic, codec cost, plant step.

Run: ``.venv/bin/python benchmarks/bench_sim.py [--seconds 5]``

1. Link: the embedded simulator (StationNode + Plant) and the driver on a virtual bus, with a
   500 Hz deadline-scheduled console loop sending what the control worker sends every tick.
   Reports frames/s and worst-case-stuffing bus load seen by node and driver (median of the
   per-second readings), complete feedback samples/s, and the DBC budget for comparison.
2. Codec: encode + decode cost per control tick (console side: 3 velocity + drive + heartbeat
   frames out, 6 feedback frames in), against a baseline of cantools' plain strict
   encode/decode + cantools' profile-2 CRC measured in the same process.
3. Plant step (dt = 2 ms): median and p99, as a fraction of the 2 ms period.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from cantools.autosar.end_to_end import compute_profile2_crc

from ppcm_gui.core.config import load_config
from ppcm_gui.core.station import GripperState
from ppcm_gui.devices.factory import open_station
from ppcm_gui.devices.protocol import (
    FEEDBACK_IDS,
    AliveCounters,
    FeedbackSample,
    FrameId,
    default_protocol,
    drive_command_values,
    encode_feedback,
    encode_tendon_velocities,
)


def bench_link(config, seconds: float) -> None:
    period = 1.0 / config.control.rate_hz
    with open_station(config, seed=0) as handle:
        station, node = handle.station, handle.simulator
        node_load, node_fps, drv_load = [], [], []
        t0 = next_t = time.perf_counter()
        next_report = t0 + 1.0
        first = None
        v = np.zeros(9)
        late = 0
        while True:
            now = time.perf_counter()
            if now - t0 >= seconds:
                break
            v[:] = 2.0 * np.sin(2 * np.pi * 0.5 * (now - t0))
            station.send_tendon_velocities(v)
            station.command_drive((True, True, True, True), 0.0)
            station.send_heartbeat()
            fb = station.latest()
            if fb is not None and first is None:
                first = (fb.sample, now)
            if now >= next_report:
                next_report += 1.0
                node_fps.append(node.sim_frames_per_second())
                node_load.append(node.sim_bus_load_percent())
                drv_load.append(station.health().bus_load_percent)
            next_t += period
            delay = next_t - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            else:
                late += 1
        fb, end = station.latest(), time.perf_counter()
        samples_per_s = (fb.sample - first[0]) / (end - first[1]) if fb and first else 0.0
        h = station.health()
        stats = node.sim_stats()
    budget = sum(r[5] for r in default_protocol().bus_load_budget(config.can.bitrate))
    print(f"link ({seconds:g} s, console at {config.control.rate_hz:g} Hz, {late} late ticks)")
    print(f"  node frames/s         median {statistics.median(node_fps):8.0f}  (3050 tx + console)")
    print(f"  node bus load         median {statistics.median(node_load):8.1f} %")
    print(f"  driver bus load       median {statistics.median(drv_load):8.1f} %")
    print(f"  worst-case DBC budget        {budget:8.1f} %  (limit 70 %)")
    print(f"  ratio measured/budget        {statistics.median(node_load) / budget:8.2f}")
    print(
        f"  complete samples/s           {samples_per_s:8.1f}  "
        f"(node periods {stats['periods']}, overruns {stats['overruns']})"
    )
    print(f"  driver dropped {h.dropped}  node rejects {node.sim_rejects()}")


def _median_us(fn, reps: int) -> float:
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts) * 1e6


def bench_codec(reps: int) -> None:
    proto = default_protocol()
    db = proto.database
    counters = AliveCounters()
    v = np.linspace(-5, 5, 9)
    fb = FeedbackSample(
        np.linspace(-100, 100, 9), np.linspace(1, 60, 9), (GripperState.CLOSED,) * 4, 42.0, 0.6
    )
    fb_frames = encode_feedback(proto, 3, fb)
    drive = drive_command_values((True, False, False, True), 1.5)

    def ours() -> None:
        encode_tendon_velocities(proto, counters, v)
        proto.encode(FrameId.DRIVE_COMMAND, 1, drive)
        proto.encode(FrameId.CONSOLE_HEARTBEAT, 1, {})
        for fid, data in fb_frames:
            proto.decode(fid, data)

    msgs = {m.frame_id: m for m in db.messages}
    plain_v = [
        {
            "Crc": 0,
            "Counter": 1,
            **{f"Velocity{3 * g + k + 1}": float(v[3 * g + k]) for k in range(3)},
        }
        for g in range(3)
    ]
    plain_drive = {"Crc": 0, "Counter": 1, **drive}
    specs = proto.specs

    def baseline() -> None:
        for g, fid in enumerate((0x100, 0x101, 0x102)):
            data = msgs[fid].encode(plain_v[g])
            compute_profile2_crc(data, specs[fid].data_id)
        data = msgs[0x110].encode(plain_drive)
        compute_profile2_crc(data, specs[0x110].data_id)
        data = msgs[0x030].encode({"Crc": 0, "Counter": 1})
        compute_profile2_crc(data, specs[0x030].data_id)
        for fid, data in fb_frames:
            compute_profile2_crc(data, specs[fid].data_id)
            msgs[fid].decode(data)

    ours(), baseline()
    t_ours = _median_us(ours, reps)
    t_base = _median_us(baseline, reps)
    n_frames = 5 + len(FEEDBACK_IDS)
    print(f"codec per console tick ({n_frames} frames: 5 out, 6 in; median of {reps})")
    print(
        f"  ppcm codec (range-checked, E2E)  {t_ours:8.1f} us  ({t_ours / n_frames:.1f} us/frame)"
    )
    print(f"  baseline cantools strict + CRC   {t_base:8.1f} us")
    print(f"  ratio ppcm/baseline              {t_ours / t_base:8.2f}")
    t_node = _median_us(lambda: encode_feedback(proto, 1, fb), reps)
    print(f"  node: encode one feedback sample {t_node:8.1f} us  ({t_node / 20:.1f} % of 2 ms)")


def bench_plant(config, reps: int) -> None:
    try:
        from ppcm_gui.devices.sim.plant import Plant
    except ImportError:
        print("plant: not available")
        return
    plant = Plant(config, seed=0)
    ts = []
    v = np.zeros(9)
    for k in range(reps):
        v[:] = 2.0 * np.sin(2 * np.pi * k / 500)
        t = time.perf_counter()
        plant.step(0.002, v, 0.0, (True, True, True, True))
        ts.append(time.perf_counter() - t)
    med, p99 = np.median(ts) * 1e6, np.percentile(ts, 99) * 1e6
    print(f"plant step dt=2 ms ({reps} steps)")
    print(f"  median {med:8.1f} us   p99 {p99:8.1f} us   ratio median/period {med / 2000:.3f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--reps", type=int, default=2000)
    args = ap.parse_args()
    config = load_config(use_user_file=False)
    bench_codec(args.reps)
    bench_plant(config, args.reps)
    bench_link(config, args.seconds)


if __name__ == "__main__":
    main()
