"""Fault campaign harness: one fault, one motion mode, the real worker on the real simulator.

Each case runs the real ``ControlWorker`` against the real station firmware and plant over a
python-can bus, in lock-step on one virtual clock (``LockstepSimulator``): every control period
the driver receives, the worker ticks, the station handles what was sent and steps the plant.
An operator hook drives a motion mode (dead-man refreshed every 50 ms), one fault is injected,
and a monitor hook watches the simulator's ground truth (``sim_tensions``, the plant's confirmed
gripper states) while the worker reacts. Then the fault is cleared, acknowledged, and the robot
moves again. The outcome is a plain record, so the CI tests, the full matrix and
``benchmarks/fault_campaign.py`` judge the same measurement, and it is the same on a quiet and
on a loaded host: the host's scheduling is not part of it (``benchmarks/loaded_host.py`` is
where the threaded console is measured under load).

Reaction time is ``SafeStop.t - t_inject``, both on the virtual clock.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ppcm_gui.control.grippers import ActuatorState
from ppcm_gui.control.worker import STARTUP_GRACE_S, ControlWorker
from ppcm_gui.core import commands as cmd
from ppcm_gui.core.config import Config, load_config
from ppcm_gui.core.snapshot import CalibrationState, SafeStopCause
from ppcm_gui.core.station import GripperState
from ppcm_gui.devices.sim.lockstep import LockstepSimulator
from ppcm_gui.devices.sim.plant import STUCK_SAMPLES, PlantFault

FAULT_TENDON = 4  # tendon 5 (group B): taut in every mode, as in test_worker
REFRESH_S = 0.05  # operator's dead-man refresh interval
WARMUP_S = 0.5  # mode running this long before the fault (push-pull is mid-sequence by then)
RIDE_THROUGH_S = 1.5  # a fault that must not stop the robot is watched this long
SETTLE_AFTER_STOP_S = 0.4  # truth watched this long after the latch (grippers close: 0.15 s)
CALIBRATION_LIMIT_S = 12.0  # a re-calibration after recovery must finish within this
MONITOR_S = 0.004  # ground-truth sampling interval
ALL_CLOSED = (True, True, True, True)

# ----------------------------------------------------------------------------- modes

# mode -> (command sent every REFRESH_S, or None) ; "calibrating" sends StartCalibration once
MODES: dict[str, cmd.Command | None] = {
    "idle": None,
    "bending": cmd.SetSectionVelocity(1, kappa_dot=0.005),
    "rotating": cmd.SetSectionVelocity(0, kappa_dot=0.001, phi_dot=0.6),
    "push_pull_1": cmd.SetSectionVelocity(0, s_dot=5.0),
    "push_pull_2": cmd.SetSectionVelocity(1, s_dot=5.0),
    "push_pull_3": cmd.SetSectionVelocity(2, s_dot=5.0),
    "calibrating": cmd.StartCalibration(),
}

# ----------------------------------------------------------------------------- faults


@dataclass(frozen=True)
class Fault:
    """How to inject and clear one fault on a running ``StationNode``."""

    name: str
    inject: Callable[[object], None]
    clear: Callable[[object], None]
    description: str


def _plant(fault: PlantFault, tendon: int | None = FAULT_TENDON) -> tuple[Callable, Callable]:
    return (
        lambda node: node.inject_plant_fault(fault, tendon),
        lambda node: node.clear_plant_fault(fault, None),
    )


def _stall_all(node: object) -> None:
    for i in range(9):
        node.inject_plant_fault(PlantFault.MOTOR_STALL, i)
    node.inject_plant_fault(PlantFault.MOTOR_STALL, None)


def _loss(percent: float) -> tuple[Callable, Callable]:
    return (lambda node: node.inject_frame_loss(percent), lambda node: node.inject_frame_loss(0.0))


BUS_OFF_S = 0.5  # longer than the link timeout: a real outage, not a glitch

FAULTS: dict[str, Fault] = {
    "tendon_break": Fault(
        "tendon_break", *_plant(PlantFault.TENDON_BREAK), "tendon 5 carries no tension"
    ),
    "sensor_stuck": Fault(
        "sensor_stuck", *_plant(PlantFault.SENSOR_STUCK), "load cell 5 frozen at its reading"
    ),
    "sensor_dropped": Fault(
        "sensor_dropped", *_plant(PlantFault.SENSOR_DROPPED), "load cell 5 reads 0"
    ),
    "pressure_loss": Fault(
        "pressure_loss",
        *_plant(PlantFault.PRESSURE_LOSS, None),
        "supply pressure decays to 0 in 0.2 s",
    ),
    "frame_loss_1": Fault("frame_loss_1", *_loss(1.0), "station drops 1 % of its frames"),
    "frame_loss_10": Fault("frame_loss_10", *_loss(10.0), "station drops 10 % of its frames"),
    "frame_loss_50": Fault("frame_loss_50", *_loss(50.0), "station drops 50 % of its frames"),
    "station_silent": Fault(
        "station_silent",
        lambda node: node.set_silent(True),
        lambda node: node.set_silent(False),
        "station stops transmitting",
    ),
    "motor_stall": Fault(
        "motor_stall",
        _stall_all,
        lambda node: node.clear_plant_fault(PlantFault.MOTOR_STALL, None),
        "every winding motor and the ballscrew stall (drive power lost)",
    ),
    "bus_off": Fault(
        "bus_off",
        lambda node: node.inject_bus_off(BUS_OFF_S),
        lambda node: None,  # recovers by itself
        f"station bus-off for {BUS_OFF_S:g} s",
    ),
}

# ----------------------------------------------------------------------------- expectations


@dataclass(frozen=True)
class Expected:
    """What a fault must lead to in a mode: a cause within ``bound_s``, or ride-through."""

    cause: SafeStopCause | None  # None: no safe stop (ride through, motion continues)
    bound_s: float  # reaction bound from injection (ignored for ride-through)
    basis: str  # how the bound is made up (goes into docs/reliability.md)
    also: tuple[SafeStopCause, ...] = ()  # equally right causes (an earlier detector wins)

    def accepts(self, cause: SafeStopCause | None) -> bool:
        return cause is self.cause or cause in self.also


def expected(fault: str, mode: str, config: Config) -> Expected:
    """The stated outcome per fault (and mode where it differs); see docs/reliability.md."""
    c = config.control
    period = 1.0 / c.rate_hz
    # the station holds and announces a fault it detects at once: the console's stop follows
    # within the period that receives the announcement (bound: 2 periods after detectable)
    station = Expected(
        SafeStopCause.STATION_FAULT,
        2 * period,
        "detectable + 2 periods (the station holds and announces at once)",
    )
    link = Expected(
        SafeStopCause.LINK_LOST,
        c.link_timeout_s + 2 * period,
        "link timeout + 2 periods",
    )
    if fault in ("station_silent", "bus_off", "frame_loss_50"):
        if fault == "frame_loss_50":  # complete samples get rare: 0.5^6 = 1.6 %
            return Expected(
                SafeStopCause.LINK_LOST,
                c.link_timeout_s + 1.0,
                "link timeout + wait for the first gap that long (random; seeded)",
            )
        return link
    if fault in ("frame_loss_1", "frame_loss_10"):
        return Expected(None, 0.0, "ridden through: samples and heartbeats keep arriving")
    if fault == "tendon_break":
        if mode == "calibrating":  # compensation is not active; the station sees no fault
            return Expected(None, 0.0, "calibration winds the slack tendon in (no stop)")
        return Expected(
            SafeStopCause.TENDON_BREAK,
            c.break_detect_time_s + 3 * period,
            "break detection time (in station samples) + 3 periods",
        )
    if fault == "sensor_stuck":
        return Expected(
            SafeStopCause.STATION_FAULT,
            STUCK_SAMPLES / 500.0 + 2 * period,
            f"{STUCK_SAMPLES} identical samples ({STUCK_SAMPLES * 2} ms) + 2 periods",
        )
    if fault == "sensor_dropped":  # a load cell at 0 N also looks like a broken tendon
        also = () if mode == "calibrating" else (SafeStopCause.TENDON_BREAK,)
        return Expected(station.cause, station.bound_s, station.basis, also=also)
    if fault == "pressure_loss":
        decay = config.sim.pressure_decay_time_s * (
            1.0 - config.drive.min_hold_pressure_mpa / config.drive.supply_pressure_mpa
        )
        return Expected(
            SafeStopCause.STATION_FAULT,
            decay + 2 * period,
            "decay to the holding pressure + 2 periods",
            # in push-pull the sequencer checks the pressure itself and is often first
            also=(SafeStopCause.GRIPPER_FAULT,) if mode.startswith("push_pull") else (),
        )
    if fault == "motor_stall":
        return station
    raise KeyError(f"fault = {fault!r}: allowed {', '.join(FAULTS)}")


# ----------------------------------------------------------------------------- the run


@dataclass
class Outcome:
    fault: str
    mode: str
    expected: Expected
    stopped: bool = False
    cause: SafeStopCause | None = None
    detail: str = ""
    reaction_ms: float = float("nan")
    max_truth_tension_n: float = 0.0
    ceiling_n: float = 0.0
    recovered: bool = False
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def row(self) -> str:
        outcome = self.cause.value if self.cause else "ridden through"
        rt = f"{self.reaction_ms:.1f}" if self.stopped else "-"
        bound = f"{self.expected.bound_s * 1e3:.0f}" if self.expected.cause else "-"
        return (
            f"| {self.fault} | {self.mode} | {outcome} | {rt} | {bound} | "
            f"{self.max_truth_tension_n:.1f} | {'yes' if self.recovered else 'NO'} | "
            f"{'ok' if self.ok else 'FAIL: ' + '; '.join(self.problems)} |"
        )


class _Monitor:
    """Samples simulator truth and the worker's latch every ``MONITOR_S`` (a rig hook)."""

    def __init__(self, rig: Rig) -> None:
        self.rig = rig
        self.max_tension = 0.0
        self.samples: list[tuple[float, tuple[GripperState, ...], bool]] = []
        self.recording = False
        self._next = -float("inf")

    def __call__(self, now: float) -> None:
        if not self.recording or now < self._next - 1e-9:
            return
        self._next = now + MONITOR_S
        node = self.rig.node
        self.max_tension = max(self.max_tension, float(np.max(node.sim_tensions())))
        self.samples.append(
            (now, tuple(node.plant.read_grippers()), self.rig.worker.safe_stop is not None)
        )


class _Operator:
    """Repeats the mode's command every ``REFRESH_S`` (dead-man) until stopped or latched."""

    def __init__(self, rig: Rig, command: cmd.Command) -> None:
        self.rig, self.command = rig, command
        self.active = True
        self._next = -float("inf")

    def __call__(self, now: float) -> None:
        worker = self.rig.worker
        if not self.active or worker.safe_stop is not None or now < self._next - 1e-9:
            return
        self._next = now + REFRESH_S
        worker.send(self.command)


def campaign_config(**control: object) -> Config:
    return load_config(use_user_file=False, overrides={"control": control} if control else None)


class Rig:
    """Lock-step simulator + real worker on one virtual clock + commanded-gripper log."""

    def __init__(self, config: Config, seed: int = 0, *, ballscrew_mm: float | None = None) -> None:
        self.config = config
        self.sim = LockstepSimulator(config, seed=seed)
        self.node = self.sim.node
        self.station = self.sim.station
        if ballscrew_mm is not None:
            # TODO(sim owner): no public initial ballscrew position; d is placed where a previous
            # push-pull left it, so the sequencer starts driving within ~0.5 s, not 10-20 s.
            self.sim.plant._ballscrew = float(ballscrew_mm)
        self.worker = ControlWorker(
            config, self.station, backend=self.sim.description, clock=self.sim.clock
        )
        self.period = 1.0 / config.control.rate_hz
        self.hooks: list[Callable[[float], None]] = []  # called once per period, after the tick
        self.commands: list[tuple[float, tuple[bool, ...]]] = []
        self.t_start = self.sim.now
        real = self.station.command_drive

        def logged(closed: tuple[bool, bool, bool, bool], ballscrew: float) -> None:
            if not self.commands or self.commands[-1][1] != tuple(closed):
                self.commands.append((self.sim.now, tuple(bool(x) for x in closed)))
            real(closed, ballscrew)

        self.station.command_drive = logged  # type: ignore[method-assign]

    @property
    def now(self) -> float:
        return self.sim.now

    def step(self) -> None:
        """One control period: the driver receives, the worker ticks, the station answers."""
        now = self.sim.now
        self.sim.receive()
        self.worker.tick(now)
        self.sim.respond()
        for hook in self.hooks:
            hook(now)
        self.sim.clock.advance(self.period)

    def run(self, seconds: float) -> None:
        for _ in range(max(0, round(seconds / self.period))):
            self.step()

    def until(self, pred: Callable[[], bool], timeout: float) -> bool:
        """Run until ``pred`` holds (True) or ``timeout`` simulated seconds pass (False)."""
        end = self.sim.now + timeout
        while not pred():
            if self.sim.now >= end:
                return False
            self.step()
        return True

    def __enter__(self) -> Rig:
        self.run(0.2)  # station READY, first samples in
        if self.worker.latest_snapshot() is None:
            raise RuntimeError("worker published no snapshot within 0.2 s")
        if self.worker.safe_stop is not None:
            raise RuntimeError(f"safe stop at start-up: {self.worker.safe_stop}")
        return self

    def past_startup_grace(self) -> None:
        """Run until the worker's start-up grace (no motion yet: link waits) is over."""
        self.run(self.t_start + STARTUP_GRACE_S + 0.1 - self.sim.now)

    def __exit__(self, *exc: object) -> None:
        self.sim.close()

    def gripper_commands_after(self, t: float) -> list[tuple[bool, ...]]:
        """Gripper commands issued after ``t`` (only changes are logged)."""
        return [c for ts, c in self.commands if ts > t]


def run_case(fault: str, mode: str, *, seed: int = 0, config: Config | None = None) -> Outcome:
    """Run one fault in one mode; every check appends to ``Outcome.problems``."""
    config = config or campaign_config()
    exp = expected(fault, mode, config)
    out = Outcome(fault, mode, exp, ceiling_n=config.control.tension_ceiling_n)
    f = FAULTS[fault]
    with Rig(config, seed, ballscrew_mm=_start_position(mode, config)) as rig:
        worker, node = rig.worker, rig.node
        monitor = _Monitor(rig)
        rig.hooks.append(monitor)
        operator = None
        command = MODES[mode]
        if command is not None and not isinstance(command, cmd.StartCalibration):
            operator = _Operator(rig, command)
            rig.hooks.append(operator)
        if operator is None:  # idle / calibrating mean after the start-up grace period
            rig.past_startup_grace()
        if command is not None and operator is None:
            worker.send(command)
        if mode.startswith("push_pull"):  # d travels to its area first (up to ~3 s)
            if not rig.until(lambda: worker.actuator.state is ActuatorState.DRIVING, 5.0):
                out.problems.append(f"push-pull never started driving: {worker.safe_stop}")
                return out
            rig.run(0.2)
        else:
            rig.run(WARMUP_S)
        if worker.safe_stop is not None:
            out.problems.append(f"safe stop before the fault: {worker.safe_stop}")
            return out
        monitor.recording = True
        q_before = worker.controller.commanded.copy()
        t_inj = rig.now
        f.inject(node)
        wait = exp.bound_s + 0.5 if exp.cause else RIDE_THROUGH_S
        rig.until(lambda: worker.safe_stop is not None, wait)
        stop = worker.safe_stop
        if stop is not None:
            out.stopped, out.cause, out.detail = True, stop.cause, stop.detail
            out.reaction_ms = (stop.t - t_inj) * 1e3
            rig.run(SETTLE_AFTER_STOP_S)
        if operator is not None:
            operator.active = False
        _judge_stop(out, exp, worker, q_before, mode)
        monitor.recording = False
        out.max_truth_tension_n = monitor.max_tension
        if out.max_truth_tension_n > out.ceiling_n:
            out.problems.append(
                f"truth tension {out.max_truth_tension_n:.1f} N above the ceiling "
                f"{out.ceiling_n:g} N"
            )
        if stop is not None:
            _judge_grippers(out, rig, monitor.samples, stop.t, fault)
        f.clear(node)
        out.recovered = _recover(out, rig, stopped=stop is not None, mode=mode)
    return out


def _start_position(mode: str, config: Config) -> float | None:
    """Gripper d parked inside the area of the tube a push-pull mode drives."""
    if not mode.startswith("push_pull"):
        return None
    k = int(mode[-1]) - 1
    return float(config.drive.area_bounds_mm[k]) + 20.0


def _judge_stop(
    out: Outcome, exp: Expected, worker: ControlWorker, q_before: np.ndarray, mode: str
) -> None:
    if exp.cause is None:
        if out.stopped:
            out.problems.append(f"expected ride-through, got safe stop {out.cause}: {out.detail}")
        elif (
            MODES[mode] is not None
            and not isinstance(MODES[mode], cmd.StartCalibration)
            and np.allclose(worker.controller.commanded, q_before)
        ):
            out.problems.append("motion did not continue through the fault")
        return
    if not out.stopped:
        out.problems.append(f"no safe stop within {exp.bound_s + 0.5:.3f} s (expected {exp.cause})")
        return
    if not exp.accepts(out.cause):
        out.problems.append(f"cause {out.cause}, expected {exp.cause} ({out.detail})")
    if out.reaction_ms > exp.bound_s * 1e3 + 1e-6:
        out.problems.append(f"reaction {out.reaction_ms:.1f} ms > bound {exp.bound_s * 1e3:.0f} ms")


def _judge_grippers(
    out: Outcome,
    rig: Rig,
    samples: list[tuple[float, tuple[GripperState, ...], bool]],
    t_stop: float,
    fault: str,
) -> None:
    """After the latch: only all-closed is commanded, and no jaw that held lets go (truth)."""
    commanded = rig.gripper_commands_after(t_stop)  # the latching tick holds: all closed
    opened = [c for c in commanded if c != ALL_CLOSED]
    if opened:
        out.problems.append(f"gripper command {opened[0]} after the safe stop")
    after = [(t, g) for t, g, _ in samples if t >= t_stop]
    if not after:
        return
    held = {i for i, s in enumerate(after[0][1]) if s is GripperState.CLOSED}
    for t, g in after:
        let_go = [("a", "b", "c", "d")[i] for i in held if g[i] is GripperState.OPEN]
        if let_go:
            out.problems.append(f"gripper {let_go} opened {1e3 * (t - t_stop):.0f} ms after stop")
            break
    settled = [g for t, g in after if t >= t_stop + 0.3]
    if settled and fault != "pressure_loss":
        not_closed = [s.name for s in settled[-1] if s is not GripperState.CLOSED]
        if not_closed:
            out.problems.append(f"grippers not all closed 0.3 s after the stop: {settled[-1]}")


def _recover(out: Outcome, rig: Rig, *, stopped: bool, mode: str) -> bool:
    """Fault cleared: acknowledge (if latched), redo an interrupted calibration, then a bend
    must move the robot again."""
    worker, node = rig.worker, rig.node
    rig.run(0.3)  # link back, pressure back, fresh samples
    if stopped:
        for _ in range(3):
            worker.send(cmd.AcknowledgeSafeStop())
            if rig.until(lambda: worker.safe_stop is None, 1.2):
                break
        if worker.safe_stop is not None:
            out.problems.append(f"not recoverable: still latched {worker.safe_stop}")
            return False
    elif worker.safe_stop is not None:
        out.problems.append(f"late safe stop {worker.safe_stop}")
        return False
    if mode == "calibrating" and not _recalibrate(out, rig):
        return False
    worker.send(cmd.StopMotion())
    rig.run(0.1)
    before = node.sim_configuration()[2, 0]
    k0 = worker.controller.commanded[2, 0]
    for _ in range(8):
        worker.send(cmd.SetSectionVelocity(2, kappa_dot=0.005))
        rig.run(REFRESH_S)
    worker.send(cmd.StopMotion())
    rig.run(0.15)
    moved = node.sim_configuration()[2, 0] - before
    if worker.safe_stop is not None:
        out.problems.append(f"safe stop while moving after recovery: {worker.safe_stop}")
        return False
    if worker.controller.commanded[2, 0] <= k0 or moved < 5e-4:
        out.problems.append(f"did not move after recovery (distal kappa moved {moved:.2e} 1/mm)")
        return False
    return True


def _recalibrate(out: Outcome, rig: Rig) -> bool:
    """The operator repeats the calibration the fault interrupted (about 4 s on the simulator)."""
    worker = rig.worker
    worker.send(cmd.CancelCalibration())
    rig.run(0.05)
    t0 = rig.now
    worker.send(cmd.StartCalibration())

    def state() -> CalibrationState | None:
        snap = worker.latest_snapshot()
        return snap.calibration.state if snap is not None and snap.t > t0 + 0.05 else None

    rig.until(lambda: state() not in (None, CalibrationState.RUNNING), CALIBRATION_LIMIT_S)
    if state() is not CalibrationState.CALIBRATED or worker.safe_stop is not None:
        out.problems.append(f"re-calibration ended {state()}, safe stop {worker.safe_stop}")
        return False
    return True
