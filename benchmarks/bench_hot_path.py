"""The control tick's hot path, new against old, A/B in the same process (issue 12, item 6).

    .venv/bin/python benchmarks/bench_hot_path.py [--rounds 15] [--old-tree PATH]

Every figure is a median over interleaved rounds (A, B, A, B, ...), so a busy host slows both
sides alike and the ratio new/old compares; raw microseconds depend on the load (printed).

1. Codec of one tick's frames (console: 3 velocity + 1 drive frame encoded, 6 feedback + a
   heartbeat decoded): the compiled codec against cantools (``encode_reference`` /
   ``decode_reference``, same checks).
2. ``Controller.step``: plain-float pieces against the former numpy formulation
   (``tests/test_controller_formulation.NumpyController``).
3. The control side of a lock-step tick (driver receive + ``ControlWorker.tick`` incl. sends)
   with the compiled codec against the same with cantools' codec.
4. With ``--old-tree PATH`` (a checkout of an older commit): the same lock-step workload run
   in a subprocess from each tree alternately, whole control-side tick before/after.
Baseline printed alongside: a numpy 3x3 matmul.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from ppcm_gui.core import commands as cmd  # noqa: E402
from ppcm_gui.core.config import load_config  # noqa: E402
from ppcm_gui.core.station import GripperState, StationFault, StationState  # noqa: E402
from ppcm_gui.devices.protocol import (  # noqa: E402
    FEEDBACK_IDS,
    AliveCounters,
    FeedbackSample,
    FrameId,
    Protocol,
    default_protocol,
    drive_command_values,
    encode_feedback,
    encode_tendon_velocities,
    heartbeat_values,
)


class CantoolsProtocol(Protocol):
    """The same protocol with cantools' encoder and decoder in the hot path (the old path)."""

    def encode(self, frame_id, counter, values):  # type: ignore[override]
        return self.encode_reference(frame_id, counter, values)

    def decode(self, frame_id, data, **kw):  # type: ignore[override]
        return self.decode_reference(frame_id, data, **kw)


def _per_call_us(fn, n: int) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e6


def ab(label: str, new, old, rounds: int, n: int) -> tuple[float, float]:
    a, b = [], []
    for _ in range(rounds):
        a.append(_per_call_us(new, n))
        b.append(_per_call_us(old, n))
    ma, mb = float(np.median(a)), float(np.median(b))
    _row(label, ma, mb)
    return ma, mb


def _row(label: str, new: float, old: float) -> None:
    print(f"{label:<44} new {new:9.1f} us   old {old:9.1f} us   new/old {new / old:5.2f}")


def codec_tick(proto: Protocol):
    counters = AliveCounters()
    v = np.linspace(-20.0, 20.0, 9)
    fb = FeedbackSample(
        np.linspace(-30.0, 30.0, 9),
        np.linspace(5.0, 12.0, 9),
        (GripperState.CLOSED,) * 4,
        120.0,
        0.6,
    )
    frames = encode_feedback(proto, 3, fb)
    hb = proto.encode(
        FrameId.STATION_HEARTBEAT, 1, heartbeat_values(StationState.READY, StationFault.NONE)
    )
    drive = drive_command_values((True, True, False, True), 2.5)

    def run() -> None:
        encode_tendon_velocities(proto, counters, v)
        proto.encode(FrameId.DRIVE_COMMAND, counters.next(FrameId.DRIVE_COMMAND), drive)
        for fid, data in frames:
            proto.decode(fid, data)
        proto.decode(FrameId.STATION_HEARTBEAT, hb)

    assert len(frames) == len(FEEDBACK_IDS)
    return run


def controller_pair():
    from fakes import FakeStation
    from test_controller_formulation import NumpyController

    from ppcm_gui.control.controller import Controller

    cfg = load_config(use_user_file=False)
    station = FakeStation(cfg, auto=False)
    station.set_configuration(
        np.array([[0.012, 0.5, 60.0], [0.01, -1.0, 70.0], [0.008, 2.0, 100.0]])
    )
    cdot = np.array([[0.002, 0.1, 0.0], [0.0, 0.0, 0.0], [0.001, 0.0, 0.0]])
    p, t = station.positions.copy(), station.tensions + 0.3
    out = []
    for cls in (Controller, NumpyController):
        ctl = cls(cfg, station.model)
        ctl.calibrate(np.zeros(9))
        ctl.measure(p, t)
        ctl.set_velocity(cdot)
        out.append(lambda ctl=ctl: ctl.step(0.002, p, t))
    return out


class LockstepRig:
    """Lock-step simulator + worker; ``control_tick`` runs one period and returns the control
    side's cost (driver receive + worker tick) in seconds."""

    def __init__(self, protocol: Protocol | None = None) -> None:
        from ppcm_gui.control.worker import ControlWorker
        from ppcm_gui.devices.sim import lockstep

        cfg = load_config(use_user_file=False)
        self.sim = lockstep.LockstepSimulator(cfg, seed=0)
        if protocol is not None:  # both ends on the other codec
            self.sim.station._proto = protocol
            self.sim.node._proto = protocol
        self.worker = ControlWorker(cfg, self.sim.station, backend="bench", clock=self.sim.clock)
        self.period = 1.0 / cfg.control.rate_hz
        self.i = 0
        for _ in range(700):
            self.control_tick()

    def control_tick(self) -> float:
        sim, w, i = self.sim, self.worker, self.i
        self.i += 1
        if i % 25 == 0 and i > 600:
            sign = 1 if (i // 1000) % 2 else -1
            w.send(cmd.SetSectionVelocity(i // 500 % 3, kappa_dot=0.002 * sign))
        now = sim.now
        t0 = time.perf_counter()
        sim.receive()
        w.tick(now)
        dt = time.perf_counter() - t0
        sim.respond()
        sim.clock.advance(self.period)
        return dt


def lockstep_ab(rounds: int) -> None:
    rigs = {"new": LockstepRig(), "old": LockstepRig(CantoolsProtocol())}
    res: dict[str, list[float]] = {k: [] for k in rigs}
    for _ in range(rounds):
        for k, rig in rigs.items():
            res[k].append(float(np.median([rig.control_tick() for _ in range(200)])) * 1e6)
    ma, mb = (float(np.median(res[k])) for k in ("new", "old"))
    _row("lock-step control tick (codec only differs)", ma, mb)
    for k, rig in rigs.items():
        assert rig.worker.safe_stop is None, (k, rig.worker.safe_stop)
        rig.sim.close()


_CHILD = r"""
import sys, time, numpy as np
sys.path.insert(0, sys.argv[1] + "/tests")
sys.path.insert(0, sys.argv[2])
import ppcm_gui
assert ppcm_gui.__file__.startswith(sys.argv[1]), ppcm_gui.__file__
from bench_hot_path import LockstepRig
rig = LockstepRig()
t = [rig.control_tick() for _ in range(int(sys.argv[3]))]
print(np.median(t) * 1e6, np.percentile(t, 90) * 1e6, rig.worker.safe_stop is None)
"""


def trees_ab(old_tree: Path, rounds: int) -> None:
    res: dict[str, list[tuple[float, float]]] = {"new": [], "old": []}
    for _ in range(rounds):
        for k, tree in (("new", ROOT), ("old", old_tree)):
            env = dict(os.environ, PYTHONPATH=str(tree))
            out = subprocess.run(
                [sys.executable, "-c", _CHILD, str(tree), str(Path(__file__).parent), "1500"],
                env=env,
                capture_output=True,
                text=True,
                check=True,
                cwd=tree,
            ).stdout.split()
            assert out[2] == "True", f"{k}: a safe stop in the workload"
            res[k].append((float(out[0]), float(out[1])))
    for i, what in enumerate(("median", "p90")):
        a = float(np.median([r[i] for r in res["new"]]))
        b = float(np.median([r[i] for r in res["old"]]))
        _row(f"whole control tick, tree A/B, {what}", a, b)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--old-tree", type=Path)
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} (1 min), cpus {os.cpu_count()}")
    m = np.random.default_rng(0).random((3, 3))
    base = float(np.median([_per_call_us(lambda: m @ m, 2000) for _ in range(args.rounds)]))
    print(f"{'baseline: numpy 3x3 matmul':<44} {base:9.2f} us")
    proto = default_protocol()
    ab(
        "codec, one tick's frames",
        codec_tick(proto),
        codec_tick(CantoolsProtocol()),
        args.rounds,
        200,
    )
    new, old = controller_pair()
    ab("Controller.step", new, old, args.rounds, 200)
    lockstep_ab(args.rounds)
    if args.old_tree:
        trees_ab(args.old_tree, max(3, args.rounds // 3))


if __name__ == "__main__":
    main()
