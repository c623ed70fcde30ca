"""The real-time control loop: one thread, deadline-scheduled, owns every control object.

``ControlWorker`` runs Algorithm 1 (:mod:`controller`), the push-pull sequencer and the
calibration at ``config.control.rate_hz`` against any :class:`DriveStation`. The console only
talks to it through :meth:`send` (typed commands, never blocks) and :meth:`drain_snapshots`
(immutable snapshots at ``snapshot_rate_hz``), so a stalled GUI can neither block the loop nor
grow its memory. Every failure ends in a latched, explained safe stop (``SafeStop``); an
exception inside a tick is caught and reported, and the loop keeps running to hold the robot.

The worker is the facade over rooms with one job each, all run on the loop thread:
:mod:`scheduler` (timing, deadline misses, rate fallback), :mod:`supervisor` (safe-stop
causes, latch and release, start-up grace, ride-through), :mod:`dispatch` (one handler per
command type), :mod:`planner` (velocities, go-to goals, manual grippers), :mod:`publisher`
(samples, telemetry records, snapshots) and :mod:`output` (what goes to the station). Its
phase is one :class:`~ppcm_gui.control.lifecycle.Phase`; this module orders one tick.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable

import numpy as np

from ppcm_gui.control.calibration import Calibration
from ppcm_gui.control.clearance_guard import ClearanceGuard
from ppcm_gui.control.controller import Controller, ControlOutput
from ppcm_gui.control.dispatch import HANDLERS, MOTION
from ppcm_gui.control.gripper_states import ALL_CLOSED
from ppcm_gui.control.grippers import BackboneActuator
from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.control.lifecycle import Phase, check_transition
from ppcm_gui.control.output import StationOutput
from ppcm_gui.control.planner import GoalPlanner
from ppcm_gui.control.publisher import SNAPSHOT_QUEUE, SnapshotPublisher, TickRecord
from ppcm_gui.control.realtime import RealtimeStatus
from ppcm_gui.control.scheduler import FALLBACK_RATE_HZ, SPIN_S, LoopScheduler
from ppcm_gui.control.supervisor import FEEDBACK_STALE_S, STARTUP_GRACE_S, SafetySupervisor
from ppcm_gui.core import commands as cmd
from ppcm_gui.core.config import Config
from ppcm_gui.core.snapshot import (
    CalibrationState,
    CalibrationView,
    SafeStop,
    SafeStopCause,
    Snapshot,
    TubeStatus,
)
from ppcm_gui.core.station import DriveStation, LinkHealth, StationFeedback

__all__ = [
    "FALLBACK_RATE_HZ",
    "FEEDBACK_STALE_S",
    "SNAPSHOT_QUEUE",
    "STARTUP_GRACE_S",
    "ControlWorker",
    "TickRecord",
]
_SPIN_S = SPIN_S  # the benchmarks' bare loop uses the same spin margin
# the phases as module constants: on the 500 Hz path, ``Phase.X`` costs an enum class lookup
# (~0.3 us on CPython 3.11) per test, a global ~0.05 us
_UNCONFIGURED, _INACTIVE, _ACTIVE = Phase.UNCONFIGURED, Phase.INACTIVE, Phase.ACTIVE
_CALIBRATING, _SAFE_HOLD, _FINALIZED = Phase.CALIBRATING, Phase.SAFE_HOLD, Phase.FINALIZED


class ControlWorker:
    """Runs the controller at the control rate in its own thread; see module docstring."""

    def __init__(
        self,
        config: Config,
        station: DriveStation,
        *,
        backend: str,
        calibrated: bool = True,
        model: ManipulatorModel | None = None,
        on_tick: Callable[[TickRecord], None] | None = None,
        owns_station: bool = False,
        clock: Callable[[], float] = time.perf_counter,
        realtime: bool = False,
    ) -> None:
        """``realtime`` applies :mod:`realtime` to the loop thread: only where the worker has
        its process to itself (the control child process, headless runs), since the garbage
        collector it manages is the whole interpreter's."""
        self._station = station
        # a driver built without its receive thread (``poll``) is drained by the loop itself
        self._receive: Callable[[], object] | None = (
            getattr(station, "poll", None) if getattr(station, "polled", False) else None
        )
        self._owns_station = owns_station
        self.phase = Phase.UNCONFIGURED
        self.controller = Controller(config, model)
        self.model = self.controller.model
        self.actuator = BackboneActuator(config.drive, config.sections)
        self.guard = ClearanceGuard(config, self.model)  # metal14: inactive without an engine
        self._calibration = Calibration(config.control, config.sections)
        self._want_nominal_calibration = calibrated
        self._commands: queue.SimpleQueue[cmd.Command] = queue.SimpleQueue()
        say = self._say
        self.scheduler = LoopScheduler(
            config.control.rate_hz,
            realtime=realtime,
            clock=clock,
            lower_rate=self._lower_rate,
            say=say,
        )
        self.publisher = SnapshotPublisher(
            self.controller,
            self.actuator,
            self.guard,
            self.scheduler,
            backend=backend,
            on_tick=on_tick,
            calibration_view=self._calibration_view,
        )
        self.output = StationOutput(station, say)
        self.planner = GoalPlanner(self.controller, self.actuator, self.guard, say)
        self.supervisor = SafetySupervisor(
            self.controller,
            self.actuator,
            station,
            self.output,
            self.planner,
            say=say,
            on_latch=self._on_latch,
            on_release=self._on_release,
        )
        self._last_tick: float | None = None
        self._last_out: ControlOutput | None = None
        self._last_fb: StationFeedback | None = None
        self._last_health: LinkHealth | None = None
        self._last_ballscrew: tuple[int, float] | None = None  # (tick index, position)
        self._ticks = 0

    # ------------------------------------------------------------------ public API
    def start(self) -> None:
        """Start the loop thread (once)."""
        self.scheduler.start(self.tick, self.output.hold)

    def stop(self, timeout: float = 2.0) -> None:
        """Stop motion, hold grippers, end and join the loop; closes the station only if owned."""
        self.scheduler.join(timeout)
        self._finalize()
        self.output.hold()
        if self._owns_station:
            self._station.close()

    def send(self, command: cmd.Command) -> None:
        """Queue a command for the next tick; thread-safe, never blocks."""
        self._commands.put(command)

    def drain_snapshots(self) -> list[Snapshot]:
        """All pending snapshots, oldest first."""
        return self.publisher.drain()

    def latest_snapshot(self) -> Snapshot | None:
        return self.publisher.latest

    def is_alive(self) -> bool:
        return self.scheduler.is_alive()

    @property
    def config(self) -> Config:
        return self.controller.config

    @property
    def safe_stop(self) -> SafeStop | None:
        return self.supervisor.safe_stop

    @property
    def realtime_status(self) -> RealtimeStatus:
        return self.scheduler.rt_status

    @property
    def overruns(self) -> int:
        return self.scheduler.overruns

    # the rooms' state under the names the tests and benchmarks have always used
    @property
    def _thread(self) -> threading.Thread | None:
        return self.scheduler.thread

    @property
    def _period(self) -> float:
        return self.scheduler.period

    @property
    def _rate_note(self) -> str:
        return self.scheduler.rate_note

    @property
    def _snap_every(self) -> int:
        return self.publisher.snap_every

    @property
    def _goal_lengths(self) -> np.ndarray | None:
        return self.planner.goal_lengths

    def _probe_headroom(self, probe: list[tuple[float, bool]]) -> bool:
        return self.scheduler.probe_headroom(probe)

    # ------------------------------------------------------------------ lifecycle
    def _enter(self, phase: Phase) -> None:
        self.phase = check_transition(self.phase, phase)

    def _settled(self) -> Phase:
        """The phase of a running worker with no calibration and no latched stop."""
        return Phase.ACTIVE if self.controller.calibrated else Phase.INACTIVE

    def _on_latch(self) -> None:
        if self.phase is Phase.CALIBRATING:
            self._calibration.cancel()
        if self.phase is not Phase.FINALIZED:  # a finalized worker only holds
            self._enter(Phase.SAFE_HOLD)

    def _on_release(self) -> None:
        self.scheduler.late_run = 0
        self._enter(self._settled())

    def _finalize(self) -> None:
        """Shutdown or stop(): the loop ends (terminal phase)."""
        self._enter(Phase.FINALIZED)
        self.scheduler.stop_event.set()

    def _configure_rates(self) -> None:
        c = self.controller.config.control
        self.scheduler.configure(c.rate_hz)
        self.publisher.configure(c.rate_hz, c.snapshot_rate_hz)

    def _lower_rate(self, rate_hz: float) -> None:
        self.controller.update_params({"rate_hz": rate_hz})
        self._configure_rates()

    # ------------------------------------------------------------------ one tick
    def tick(self, now: float) -> None:
        """One control tick at time ``now`` (public for lock-step runs and tests)."""
        t0 = time.perf_counter()  # compute cost is host time, whatever clock ``now`` is on
        self._ticks += 1
        sched = self.scheduler
        period = sched.period if self._last_tick is None else now - self._last_tick
        self._last_tick = now
        if self.phase is _UNCONFIGURED:
            self.supervisor.t_start = now
            self._enter(self._settled())
        try:
            if self._receive is not None:  # a driver without a receive thread: drain it here
                self._receive()
            fb = self._station.latest()
            if fb is not None and self._want_nominal_calibration:
                self.controller.calibrate(fb.tendon_position_mm)  # station starts calibrated
                self._want_nominal_calibration = False
                if self.phase is _INACTIVE:
                    self._enter(_ACTIVE)
            if fb is not None:
                self._last_fb = fb  # commands see this tick's feedback (grippers, ballscrew)
            self._process_commands(now)
            self._tick_body(now, period, fb)
        except Exception as exc:  # the loop must survive anything and say what happened
            self._latch(SafeStopCause.EXCEPTION, f"{type(exc).__name__}: {exc}", now)
            self.output.hold()
        try:
            self._station.send_heartbeat()
        except Exception as exc:  # pragma: no cover - a driver that raises on send
            self._message(f"heartbeat failed: {exc}")
        compute = time.perf_counter() - t0
        sched.periods.push(period)
        sched.computes.push(compute)
        self.publisher.record(
            now,
            period,
            compute,
            self._last_fb,
            self._last_health,
            self._last_out,
            self.output.sent,
            self.supervisor.safe_stop,
        )

    def _tick_body(self, now: float, period: float, fb: StationFeedback | None) -> None:
        health = self._station.health()
        self._last_fb, self._last_health = fb, health
        sup = self.supervisor
        if self.phase is _FINALIZED:
            self.output.hold()
            return
        if fb is None:
            self.output.hold()
            sup.no_feedback(now, health)
            return
        sched = self.scheduler
        if sched.late_run > self.controller.config.control.deadline_miss_limit:
            self._latch(
                SafeStopCause.DEADLINE,
                f"{sched.late_run} consecutive ticks late by more than half a period "
                f"({sched.period * 500:.2f} ms)",
                now,
            )
        sup.startup_watchdog(now, fb)
        sup.startup_hold = False
        if self.phase is not _SAFE_HOLD:
            sup.check_causes(now, fb, health, calibrating=self.phase is _CALIBRATING)
        if self.phase is _SAFE_HOLD:
            sup.during_safe_stop(now, fb, health)
            return
        if sup.startup_hold:
            self.output.hold()
            return
        if sup.feedback_stale(now, fb):
            return
        dt = min(max(period, 0.2 * sched.period), 5.0 * sched.period)
        if self.phase is _CALIBRATING:
            self._calibration_tick(now, fb)
            return
        if self.phase is not _ACTIVE:  # not calibrated: hold
            self.output.hold()
            return
        self.planner.tick(now)
        if self.guard.active:  # metal14 clearance guard: slow/stop motion toward metal
            note = self.guard.tick(
                self.controller.measured, self.controller.commanded, self.controller,
                self.actuator, operating=self.planner.velocity_t is not None,
            )  # fmt: skip
            if note:
                self._message(note)
        act = self.actuator.step(
            now,
            fb.grippers,
            fb.ballscrew_position_mm,
            self.controller.commanded[:, 2],
            fb.pressure_mpa,
        )
        if act.notice:
            self._message(act.notice)
        if act.fault:
            self._latch(SafeStopCause.GRIPPER_FAULT, act.fault, now)
            sup.during_safe_stop(now, fb, health)
            return
        moving, s_dot = self._push_pull_rate(act.tubes, fb.ballscrew_position_mm, dt)
        out = self.controller.step(
            dt,
            fb.tendon_position_mm,
            fb.tendon_tension_n,
            moving_section=moving,
            s_dot_mm_s=s_dot,
        )
        self._last_out = out
        if out.limit_fault:
            self._latch(SafeStopCause.LIMIT_FAULT, out.limit_fault, now)
            sup.during_safe_stop(now, fb, health)
            return
        self.output.send(out.tendon_velocity_mm_s, act.gripper_cmd, act.ballscrew_velocity_mm_s)

    def _push_pull_rate(
        self, tubes: tuple[TubeStatus, ...], ballscrew_mm: float, dt: float
    ) -> tuple[int | None, float]:
        """Section whose tube d holds (confirmed) and its length rate from the measured ballscrew.

        The measured displacement, not the commanded speed, moves C_cmd's s: after a late tick
        or while the ballscrew brakes the two differ, and the section length is what moved.
        The tendon pay-out then follows one tick behind the ballscrew (2 ms).
        """
        last = self._last_ballscrew
        self._last_ballscrew = (self._ticks, ballscrew_mm)
        if TubeStatus.CONTROLLABLE not in tubes or last is None or last[0] != self._ticks - 1:
            return None, 0.0  # not driving, or no reading from the previous tick
        return tubes.index(TubeStatus.CONTROLLABLE), (ballscrew_mm - last[1]) / dt

    def _latch(self, cause: SafeStopCause, detail: str, now: float) -> None:
        self.supervisor.latch(cause, detail, now)

    def _hold_station(self) -> None:
        self.output.hold()

    # ------------------------------------------------------------------ calibration
    def _calibration_tick(self, now: float, fb: StationFeedback) -> None:
        out = self._calibration.step(now, fb.tendon_tension_n, fb.tendon_position_mm)
        grippers = out.gripper_cmd if out.gripper_cmd is not None else ALL_CLOSED
        state = out.state
        if state is CalibrationState.RUNNING:
            self.output.send(np.asarray(out.tendon_velocity_mm_s, dtype=float), grippers, 0.0)
            return
        self.output.hold()
        if state is CalibrationState.CALIBRATED:
            r = self._calibration.result
            assert r is not None  # CALIBRATED always comes with its result
            self.controller.calibrate(
                r.tendon_positions_mm, r.tensions_n, np.asarray(r.section_lengths_mm, dtype=float)
            )
            self._enter(Phase.ACTIVE)
            self._message("calibration done: " + out.message)
        elif state is CalibrationState.FAILED:
            self._enter(self._settled())
            self._latch(SafeStopCause.CALIBRATION, out.message, now)
        else:
            self._enter(self._settled())
            self._message("calibration " + state.value + ": " + out.message)

    def _calibration_view(self) -> CalibrationView:
        cal = self._calibration
        result = cal.result
        stamp = result.timestamp if result is not None else None
        if self.phase is Phase.CALIBRATING:
            return CalibrationView(cal.state, float(cal.progress), cal.message, stamp)
        if self.controller.calibrated:
            return CalibrationView(CalibrationState.CALIBRATED, 1.0, cal.message or "", stamp)
        return CalibrationView(cal.state, float(cal.progress), cal.message or "", stamp)

    # ------------------------------------------------------------------ commands
    def _process_commands(self, now: float) -> None:
        while True:
            try:
                command = self._commands.get_nowait()
            except queue.Empty:
                return
            try:
                self._apply(command, now)
            except (ValueError, TypeError) as exc:
                self._message(f"{type(command).__name__} refused: {exc}")

    def _motion_refusal(self) -> str:
        stop = self.supervisor.safe_stop
        if stop is not None:
            return f"safe stop latched ({stop.cause.value}); acknowledge first"
        if self.phase is Phase.CALIBRATING:
            return "calibration running"
        if self.phase is Phase.FINALIZED:
            return "the control loop has shut down"
        if not self.controller.calibrated:
            return "not calibrated: run the calibration first"
        return ""

    def _apply(self, c: cmd.Command, now: float) -> None:
        """Run the handler registered for the command's type (``control/dispatch.py``)."""
        handler = HANDLERS.get(type(c))
        if handler is None:
            raise TypeError(f"unknown command {c!r}")
        if type(c) in MOTION:
            refusal = self._motion_refusal()
            if refusal:
                raise ValueError(refusal)
            self.planner.end_manual_grippers(self._last_fb)
            self.planner.goal_lengths = None  # a new motion command replaces a go-to
            self.supervisor.moved = True
        handler(self, c, now)

    def _say(self, text: str) -> None:
        """The rooms' message sink: late-bound, so a wrapped ``_message`` sees them all."""
        self._message(text)

    def _message(self, text: str) -> None:
        """Queue a message for the next snapshot; repeats of a queued one are dropped."""
        self.publisher.message(text)
