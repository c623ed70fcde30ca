"""The real-time control loop: one thread, deadline-scheduled, owns every control object.

``ControlWorker`` runs Algorithm 1 (:mod:`controller`), the push-pull sequencer and the
calibration at ``config.control.rate_hz`` against any :class:`DriveStation`. The console only
talks to it through :meth:`send` (typed commands, never blocks) and :meth:`drain_snapshots`
(immutable snapshots at ``snapshot_rate_hz``), so a stalled GUI can neither block the loop nor
grow its memory. Every failure ends in a latched, explained safe stop (``SafeStop``); an
exception inside a tick is caught and reported, and the loop keeps running to hold the robot.
"""

from __future__ import annotations

import collections
import contextlib
import math
import queue
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ppcm_gui.control.calibration import Calibration
from ppcm_gui.control.clearance_guard import ClearanceGuard
from ppcm_gui.control.controller import Controller, ControlOutput
from ppcm_gui.control.dispatch import HANDLERS, MOTION, CommandHandlers
from ppcm_gui.control.grippers import (
    ALL_CLOSED,
    ActuatorState,
    BackboneActuator,
    area_of,
    physical_tube_status,
)
from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.control.realtime import (
    GarbageScheduler,
    RealtimeStatus,
    enter_realtime,
    leave_realtime,
)
from ppcm_gui.core import commands as cmd
from ppcm_gui.core.config import Config
from ppcm_gui.core.snapshot import (
    CalibrationState,
    CalibrationView,
    GripperView,
    LoopStats,
    SafeStop,
    SafeStopCause,
    Samples,
    Snapshot,
    TubeStatus,
)
from ppcm_gui.core.station import (
    STATION_SAMPLE_HZ,
    DriveStation,
    GripperState,
    LinkHealth,
    StationFault,
    StationFeedback,
    StationState,
)

SNAPSHOT_QUEUE = 256  # ~5 s at 50 Hz; older snapshots are dropped when nobody drains
MESSAGE_LIMIT = 32  # messages kept for the next snapshot
GOAL_LENGTH_TOL_MM = 0.2  # GoToConfiguration: a section length this close is reached
GOAL_LENGTH_GAIN_PER_S = 2.0  # push-pull speed per mm of remaining length error
GOAL_LENGTH_MIN_SPEED_MM_S = 0.5
CLEAR_RETRY_S = 0.05  # inside that window a refused clear is asked again this often
STARTUP_GRACE_S = 1.0  # before any motion: link hiccups wait (no latch)
# Ride-through: the worker pauses motion (no latch) while the newest feedback is older than this
# and resumes with the next fresh sample; only a silence past the link timeout latches. Chosen
# from the feedback ages measured under load (benchmarks/link_gaps.py, docs/reliability.md):
# p99.9 24 ms with the simulator in the control process on a host at load 18.
FEEDBACK_STALE_S = 0.025
# Headroom probe, over every PROBE_S window of the loop: if the host cannot hold the configured
# rate (more than PROBE_LATE_SHARE of the ticks late, or a tick compute p90 longer than
# PROBE_COMPUTE_SHARE of the period, i.e. no slack left at all), the loop goes down to
# FALLBACK_RATE_HZ with every period-based figure scaled, and says so; it does not go back up by
# itself (a host that was too slow once is likely to be again; reconnecting starts afresh).
PROBE_S = 0.5
PROBE_COMPUTE_SHARE = 1.0
PROBE_LATE_SHARE = 0.1
FALLBACK_RATE_HZ = 250.0
_SPIN_S = 0.0003  # sleep until this close to the deadline, then spin
_SWITCH_INTERVAL_S = 0.0005  # GIL hand-over interval while the loop runs (default 5 ms)
_NO_MOTION = np.zeros(9)


@dataclass(frozen=True, slots=True)
class TickRecord:
    """One control tick for the telemetry recorder (control rate)."""

    t: float
    commanded: np.ndarray  # (3, 3)
    measured: np.ndarray  # (3, 3)
    tension_n: np.ndarray  # (9,)
    position_mm: np.ndarray  # (9,)
    velocity_mm_s: np.ndarray  # (9,) sent
    grippers: tuple[GripperState, ...]
    ballscrew_mm: float
    station_faults: int
    safe_stop: str  # cause value or ""
    period_s: float
    compute_s: float
    compensation: bool
    clearance_mm: float = math.nan  # metal14: guard's minimum clearance (nan: no engine model)
    guard_scale: float = 1.0  # metal14: guard's speed factor toward metal


_switch_lock = threading.Lock()
_switch_users = 0
_switch_saved = 0.005


def _fast_gil_switching(on: bool) -> None:
    """Lower the GIL switch interval while any control loop runs; restore after the last."""
    global _switch_users, _switch_saved
    with _switch_lock:
        if on:
            if _switch_users == 0:
                _switch_saved = sys.getswitchinterval()
                sys.setswitchinterval(min(_switch_saved, _SWITCH_INTERVAL_S))
            _switch_users += 1
        else:
            _switch_users -= 1
            if _switch_users == 0:
                sys.setswitchinterval(_switch_saved)


class _Ring:
    """Fixed-size float ring buffer (loop statistics over the last second)."""

    def __init__(self, size: int) -> None:
        self.data = np.zeros(max(size, 1))
        self.n = 0
        self.i = 0

    def push(self, x: float) -> None:
        self.data[self.i] = x
        self.i = (self.i + 1) % len(self.data)
        self.n = min(self.n + 1, len(self.data))

    def values(self) -> np.ndarray:
        return self.data[: self.n]


class ControlWorker(CommandHandlers):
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
        self._receive = (
            getattr(station, "poll", None) if getattr(station, "polled", False) else None
        )
        self._realtime = realtime
        self._rt_status = RealtimeStatus.off(
            "real-time off in the configuration" if not realtime else "loop not started"
        )
        self._rate_note = ""
        self._backend = backend
        self._clock = clock
        self._owns_station = owns_station
        self._on_tick = on_tick
        self.controller = Controller(config, model)
        self.model = self.controller.model
        self.actuator = BackboneActuator(config.drive, config.sections)
        self.guard = ClearanceGuard(config, self.model)  # metal14: inactive without an engine
        self._calibration = self._make_calibration(config)
        self._calibrating = False
        self._want_nominal_calibration = calibrated
        self._commands: queue.SimpleQueue = queue.SimpleQueue()
        self._snapshots: collections.deque[Snapshot] = collections.deque(maxlen=SNAPSHOT_QUEUE)
        self._snap_lock = threading.Lock()
        self._latest: Snapshot | None = None
        self._thread: threading.Thread | None = None
        self._stop_event = threading.Event()
        self._shutdown_requested = False
        self._messages: list[str] = []
        self._safe_stop: SafeStop | None = None
        self._ack_deadline: float | None = None
        self._clear_sent_t = -math.inf  # the last authenticated clear, inside an ack window
        self._velocity_t: float | None = None  # when the last velocity command arrived
        self._goal_lengths: np.ndarray | None = None  # GoToConfiguration's s, one tube at a time
        self._goal_section: int | None = None  # the tube being pushed toward its goal length
        self._manual_active = False  # a manual SetGrippers state is held by the actuator
        self._break_armed = np.zeros(9, dtype=bool)
        self._slack_since = np.full(9, math.nan)
        self._slack_watch = False  # any tendon in _slack_since (skips the arrays when none)
        self._t_start: float | None = None
        self._last_tick: float | None = None
        self._last_out: ControlOutput | None = None
        self._last_fb: StationFeedback | None = None
        self._last_health: LinkHealth | None = None
        self._switch_restored = False
        self._last_ballscrew: tuple[int, float] | None = None  # (tick index, position)
        self._last_grippers: tuple[bool, bool, bool, bool] = ALL_CLOSED  # last sent
        self._paused = False  # feedback stale: motion paused, not latched
        self._ticks = 0
        self._sent = np.zeros(9)
        self._seq = 0
        self._late_run = 0
        self.overruns = 0
        self._startup_cleared = False
        self._startup_hold = False
        self._moved = False  # any motion command accepted yet (ends the start-up grace)
        self._configure_rates()
        self._t_period = _Ring(int(config.control.rate_hz))
        self._t_compute = _Ring(int(config.control.rate_hz))

    # ------------------------------------------------------------------ public API
    def start(self) -> None:
        """Start the loop thread (once)."""
        if self._thread is not None:
            raise RuntimeError("ControlWorker already started")
        _fast_gil_switching(True)
        self._thread = threading.Thread(target=self._run, name="ppcm-control", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        """Stop motion, hold grippers, end and join the loop; closes the station only if owned."""
        self._stop_event.set()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                raise RuntimeError(f"control thread did not stop within {timeout} s")
            if not self._switch_restored:
                self._switch_restored = True
                _fast_gil_switching(False)
        self._hold_station()
        if self._owns_station:
            self._station.close()

    def send(self, command: cmd.Command) -> None:
        """Queue a command for the next tick; thread-safe, never blocks."""
        self._commands.put(command)

    def drain_snapshots(self) -> list[Snapshot]:
        """All pending snapshots, oldest first."""
        with self._snap_lock:
            out = list(self._snapshots)
            self._snapshots.clear()
        return out

    def latest_snapshot(self) -> Snapshot | None:
        return self._latest

    def is_alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def config(self) -> Config:
        return self.controller.config

    @property
    def safe_stop(self) -> SafeStop | None:
        return self._safe_stop

    # ------------------------------------------------------------------ the loop
    def _configure_rates(self) -> None:
        c = self.controller.config.control
        self._period = 1.0 / c.rate_hz
        self._snap_every = max(1, round(c.rate_hz / c.snapshot_rate_hz))
        cap = self._snap_every * 4
        self._buf_t = np.zeros(cap)
        self._buf_tension = np.zeros((cap, 9))
        self._buf_kappa = np.zeros((cap, 3))
        self._buf_kappa_cmd = np.zeros((cap, 3))
        self._buf_n = 0
        self._ticks_since_snap = 0

    def _run(self) -> None:
        """Deadline scheduling: next += period; sleep to just before it, then spin."""
        if self._realtime:
            self._rt_status = enter_realtime()
        garbage = GarbageScheduler() if self._realtime else None
        clock = self._clock
        next_t = clock()
        probe_end = next_t + PROBE_S
        probe: list[tuple[float, bool]] = []  # (compute s, late) over the probe window
        try:
            while not self._stop_event.is_set() and not self._shutdown_requested:
                remaining = next_t - clock()
                if remaining > _SPIN_S:
                    time.sleep(remaining - _SPIN_S)
                while clock() < next_t:  # brief spin; sleep(0) hands the GIL to other threads
                    time.sleep(0)
                start = clock()
                late = start - next_t > 0.5 * self._period
                self.tick(start)
                next_t += self._period
                end = clock()
                behind = end - next_t > 0.5 * self._period
                if behind:  # the tick overran its period: resynchronise, never burst
                    next_t = end
                if late or behind:
                    self.overruns += 1
                    self._late_run += 1
                else:
                    self._late_run = 0
                if probe_end is not None:
                    probe.append((end - start, late or behind))
                    if end >= probe_end:
                        lowered = self._probe_headroom(probe)
                        probe = []
                        probe_end = None if lowered else end + PROBE_S
                if garbage is not None:
                    garbage.maybe_collect(next_t - clock(), self._period)
        finally:
            if self._realtime:
                leave_realtime()
        self._hold_station()

    def _probe_headroom(self, probe: list[tuple[float, bool]]) -> bool:
        """Go down to FALLBACK_RATE_HZ if the host could not hold the configured rate over the
        window; True once the rate is as low as it goes (the probe stops)."""
        rate = self.controller.config.control.rate_hz
        if rate <= FALLBACK_RATE_HZ:
            return True
        if len(probe) < 10:
            return False
        compute = np.array([c for c, _ in probe])
        p90 = float(np.percentile(compute, 90))
        late = sum(lt for _, lt in probe) / len(probe)
        if p90 <= PROBE_COMPUTE_SHARE * self._period and late <= PROBE_LATE_SHARE:
            return False
        self.controller.update_params({"rate_hz": FALLBACK_RATE_HZ})
        self._configure_rates()
        self._t_period = _Ring(int(FALLBACK_RATE_HZ))
        self._t_compute = _Ring(int(FALLBACK_RATE_HZ))
        self._late_run = 0
        self._rate_note = (
            f"host too slow for {rate:g} Hz (tick p90 {p90 * 1e3:.2f} ms, {100 * late:.0f} % "
            f"late): running at {FALLBACK_RATE_HZ:g} Hz"
        )
        self._message(self._rate_note)
        return True

    @property
    def realtime_status(self) -> RealtimeStatus:
        return self._rt_status

    def tick(self, now: float) -> None:
        """One control tick at time ``now`` (public for lock-step runs and tests)."""
        t0 = time.perf_counter()  # compute cost is host time, whatever clock ``now`` is on
        self._ticks += 1
        period = self._period if self._last_tick is None else now - self._last_tick
        self._last_tick = now
        if self._t_start is None:
            self._t_start = now
        try:
            if self._receive is not None:  # a driver without a receive thread: drain it here
                self._receive()
            fb = self._station.latest()
            if fb is not None and self._want_nominal_calibration:
                self.controller.calibrate(fb.tendon_position_mm)  # station starts calibrated
                self._want_nominal_calibration = False
            if fb is not None:
                self._last_fb = fb  # commands see this tick's feedback (grippers, ballscrew)
            self._process_commands(now)
            self._tick_body(now, period, fb)
        except Exception as exc:  # the loop must survive anything and say what happened
            self._latch(SafeStopCause.EXCEPTION, f"{type(exc).__name__}: {exc}", now)
            self._hold_station()
        try:
            self._station.send_heartbeat()
        except Exception as exc:  # pragma: no cover - a driver that raises on send
            self._message(f"heartbeat failed: {exc}")
        compute = time.perf_counter() - t0
        self._t_period.push(period)
        self._t_compute.push(compute)
        self._record(now, period, compute)

    # ------------------------------------------------------------------ tick body
    def _tick_body(self, now: float, period: float, fb: StationFeedback | None) -> None:
        station = self._station
        health = station.health()
        self._last_fb, self._last_health = fb, health
        if fb is None:
            self._hold_station()
            waited = now - (self._t_start or now)
            if waited > self.controller.config.control.link_timeout_s and not health.connected:
                self._latch(
                    SafeStopCause.LINK_LOST, f"no feedback from the station for {waited:.2f} s", now
                )
            return
        if self._late_run > self.controller.config.control.deadline_miss_limit:
            self._latch(
                SafeStopCause.DEADLINE,
                f"{self._late_run} consecutive ticks late by more than half a period "
                f"({self._period * 500:.2f} ms)",
                now,
            )
        self._startup_watchdog(now, fb)
        self._startup_hold = False
        if self._safe_stop is None:
            self._check_causes(now, fb, health)
        if self._safe_stop is not None:
            self._during_safe_stop(now, fb, health)
            return
        if self._startup_hold:
            self._hold_station()
            return
        if self._feedback_stale(now, fb):
            return
        dt = min(max(period, 0.2 * self._period), 5.0 * self._period)
        if self._calibrating:
            self._calibration_tick(now, fb)
            return
        if not self.controller.calibrated:
            self._hold_station()
            return
        if self._velocity_t is not None and now - self._velocity_t > cmd.VELOCITY_TIMEOUT_S:
            self._velocity_t = None
            self.controller.stop()
            self.actuator.request(None, 0.0)
            self._message(
                f"velocity command not refreshed within {cmd.VELOCITY_TIMEOUT_S} s: stopped"
            )
        if self._goal_lengths is not None:
            self._request_goal_length()
        if self.guard.active:  # metal14 clearance guard: slow/stop motion toward metal
            note = self.guard.tick(
                self.controller.measured, self.controller.commanded, self.controller,
                self.actuator, operating=self._velocity_t is not None,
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
            self._during_safe_stop(now, fb, health)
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
            self._during_safe_stop(now, fb, health)
            return
        self._send(out.tendon_velocity_mm_s, act.gripper_cmd, act.ballscrew_velocity_mm_s)

    def _feedback_stale(self, now: float, fb: StationFeedback) -> bool:
        """Ride-through: feedback a few periods old pauses motion (tension held, grippers as
        they are, no latch); the next fresh sample resumes. The link timeout latches."""
        age = now - fb.t
        if age <= FEEDBACK_STALE_S:
            if self._paused:
                self._paused = False
                self._message("station feedback fresh again: motion resumed")
            return False
        if not self._paused:
            self._paused = True
            self._message(f"station feedback {age * 1e3:.0f} ms old: motion paused")
        self._sent = _NO_MOTION
        self._station.send_tendon_velocities(_NO_MOTION)
        self._station.command_drive(self._last_grippers, 0.0)
        return True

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

    def _in_startup(self, now: float) -> bool:
        """First second of the loop, before anything was commanded to move."""
        return (
            self._t_start is not None and now - self._t_start < STARTUP_GRACE_S and not self._moved
        )

    def _startup_watchdog(self, now: float, fb: StationFeedback) -> None:
        """A station that latched its watchdog before this loop ran becomes a safe stop.

        It is never cleared without the operator (issue 13): the watchdog latched because the
        previous control loop stopped (a crash, a kill, a restart), possibly in mid-motion,
        and the operator, not the new loop, must decide that the robot may be released. The
        acknowledge sends the authenticated clear; the station refuses it while its cause
        persists.
        """
        if self._startup_cleared or self._t_start is None:
            return
        self._startup_cleared = True
        if fb.state == StationState.SAFE_HOLD and StationFault.WATCHDOG in fb.faults:
            self._latch(
                SafeStopCause.STATION_FAULT,
                "the station has held the robot since before this console started (watchdog "
                f"latched, faults {_fault_names(fb.faults)}): check the robot, then acknowledge "
                "to release it",
                now,
            )

    def _cause(self, now: float, fb: StationFeedback, health: LinkHealth, *, latch: bool) -> str:
        """First active safe-stop cause ("" if none); latches it when ``latch``."""
        c = self.controller.config.control

        def hit(cause: SafeStopCause, detail: str) -> str:
            if latch and cause is SafeStopCause.LINK_LOST and self._in_startup(now):
                self._startup_hold = True  # the robot has not moved yet: wait, do not latch
                self._message(f"waiting for the station: {detail}")
            elif latch:
                self._latch(cause, detail, now)
            return detail

        age = now - fb.t
        if health.integrity:
            return hit(SafeStopCause.BUS_INTEGRITY, health.integrity)
        if not health.connected or health.heartbeat_age_s > c.link_timeout_s:
            return hit(
                SafeStopCause.LINK_LOST,
                f"no station heartbeat for {health.heartbeat_age_s:.3f} s "
                f"(limit {c.link_timeout_s} s)",
            )
        if age > c.link_timeout_s:
            return hit(
                SafeStopCause.LINK_LOST,
                f"no new station feedback for {age:.3f} s (limit {c.link_timeout_s} s)",
            )
        if fb.state in (StationState.SAFE_HOLD, StationState.FAULT) or fb.faults:
            return hit(
                SafeStopCause.STATION_FAULT,
                f"station {fb.state.name}, faults {_fault_names(fb.faults)}",
            )
        tensions = fb.tendon_tension_n
        worst = int(np.argmax(tensions))
        if tensions[worst] > c.tension_ceiling_n:
            return hit(
                SafeStopCause.TENSION_CEILING,
                f"tendon {worst + 1} at {tensions[worst]:.1f} N above the ceiling "
                f"{c.tension_ceiling_n:g} N",
            )
        return ""

    def _check_causes(self, now: float, fb: StationFeedback, health: LinkHealth) -> None:
        if self._cause(now, fb, health, latch=True):
            return
        self._check_break(now, fb)

    def _check_break(self, now: float, fb: StationFeedback) -> None:
        """A tendon that was taut and stays slack while compensation holds it taut has broken.

        "How long" is counted in station samples, the station's own clock: a late tick that
        sees one sample after a gap must not take the gap for slack time.
        """
        c = self.controller.config.control
        tensions = fb.tendon_tension_n
        station_t = fb.sample / STATION_SAMPLE_HZ
        active = (
            self.controller.compensation and self.controller.calibrated and not self._calibrating
        )
        taut_level = max(2.0 * c.slack_threshold_n, 0.5 * c.tension_ref_n)
        self._break_armed |= tensions > taut_level
        watched = (tensions < c.slack_threshold_n) & self._break_armed
        if not watched.any():  # the usual tick: nothing slack that was taut
            if self._slack_watch:
                self._slack_since[:] = math.nan
                self._slack_watch = False
            return
        self._slack_watch = True
        self._slack_since = np.where(
            watched,
            np.where(np.isnan(self._slack_since), station_t, self._slack_since),
            math.nan,
        )
        if not active:
            return
        slack_s = station_t - self._slack_since
        broken = np.flatnonzero(slack_s >= c.break_detect_time_s - 1e-9)
        if broken.size:
            i = int(broken[0])
            self._break_armed[i] = False
            self._latch(
                SafeStopCause.TENDON_BREAK,
                f"tendon {i + 1} at {tensions[i]:.2f} N below the slack threshold "
                f"{c.slack_threshold_n:g} N for {slack_s[i]:.3f} s of station samples while "
                "it should be taut",
                now,
            )
            self._slack_since[i] = math.nan

    # ------------------------------------------------------------------ safe stop
    def _latch(self, cause: SafeStopCause, detail: str, now: float) -> None:
        if self._safe_stop is not None:
            return
        self._safe_stop = SafeStop(cause, detail, now)
        self._ack_deadline = None
        self._message(f"SAFE STOP ({cause.value}): {detail}")
        self.controller.stop()
        self._velocity_t = None
        self._goal_lengths = None
        self.actuator.request(None, 0.0)
        self.actuator.abort(f"{cause.value}: {detail}")
        if self._calibrating:
            self._calibration.cancel()
            self._calibrating = False
        self._hold_station()
        try:  # also for a station fault: the station holds already, and so the console says
            self._station.emergency_stop()
        except Exception as exc:  # pragma: no cover - driver raising on send
            self._message(f"emergency stop frame failed: {exc}")

    def _during_safe_stop(self, now: float, fb: StationFeedback, health: LinkHealth) -> None:
        """Hold, keep measuring for the display, and clear the latch once acknowledged + clear."""
        self._hold_station()
        if self.controller.calibrated:
            with contextlib.suppress(ValueError):
                self.controller.measure(fb.tendon_position_mm, fb.tendon_tension_n)
        if self._ack_deadline is None:
            return
        reason = self._cause(now, fb, health, latch=False)
        if not reason:
            self._message(f"safe stop cleared ({self._safe_stop.cause.value})")
            self._safe_stop = None
            self._ack_deadline = None
            self._late_run = 0
            self._slack_since[:] = math.nan
            self.controller.hold()
            self.actuator.request(None, 0.0)
            # consume the actuator's one-shot report of our own abort; it goes FAULT -> IDLE
            self.actuator.step(
                now,
                fb.grippers,
                fb.ballscrew_position_mm,
                self.controller.commanded[:, 2],
                fb.pressure_mpa,
            )
        elif now > self._ack_deadline:
            self._ack_deadline = None
            self._message(f"safe stop not cleared, cause still present: {reason}")
        elif (
            fb.state in (StationState.SAFE_HOLD, StationState.FAULT)
            and now - self._clear_sent_t >= CLEAR_RETRY_S
        ):
            # Still inside the operator's acknowledge window: the station refused (its cause
            # persisted a moment longer, or the clear answered a challenge it had renewed),
            # so ask again with the newest challenge; never after the window.
            self._station.clear_faults()
            self._clear_sent_t = now

    def _hold_station(self) -> None:
        """Tendons stopped, all grippers closed, ballscrew stopped."""
        self._sent = _NO_MOTION
        self._last_grippers = ALL_CLOSED
        try:
            self._station.send_tendon_velocities(_NO_MOTION)
            self._station.command_drive(ALL_CLOSED, 0.0)
        except Exception as exc:  # pragma: no cover - a driver that raises on send
            self._message(f"stop command failed: {exc}")

    def _send(self, velocity: np.ndarray, grippers: tuple, ballscrew: float) -> None:
        self._sent = velocity
        self._last_grippers = grippers
        self._station.send_tendon_velocities(velocity)
        self._station.command_drive(grippers, ballscrew)

    # ------------------------------------------------------------------ calibration
    @staticmethod
    def _make_calibration(config: Config) -> Calibration:
        return Calibration(config.control, config.sections)

    def _calibration_tick(self, now: float, fb: StationFeedback) -> None:
        out = self._calibration.step(now, fb.tendon_tension_n, fb.tendon_position_mm)
        grippers = out.gripper_cmd if out.gripper_cmd is not None else ALL_CLOSED
        state = out.state
        if state is CalibrationState.RUNNING:
            self._send(np.asarray(out.tendon_velocity_mm_s, dtype=float), grippers, 0.0)
            return
        self._calibrating = False
        self._hold_station()
        if state is CalibrationState.CALIBRATED:
            r = self._calibration.result
            self.controller.calibrate(
                r.tendon_positions_mm, r.tensions_n, np.asarray(r.section_lengths_mm, dtype=float)
            )
            self._message("calibration done: " + out.message)
        elif state is CalibrationState.FAILED:
            self._latch(SafeStopCause.CALIBRATION, out.message, now)
        else:
            self._message("calibration " + state.value + ": " + out.message)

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
        if self._safe_stop is not None:
            return f"safe stop latched ({self._safe_stop.cause.value}); acknowledge first"
        if self._calibrating:
            return "calibration running"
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
            self._end_manual_grippers()
            self._goal_lengths = None  # a new motion command replaces a go-to
            self._moved = True
        handler(self, c, now)

    def _set_velocity(self, cdot: np.ndarray, section: int | None, s_dot: float, now: float):
        if not np.all(np.isfinite(cdot)) or not math.isfinite(s_dot):
            raise ValueError(f"velocity must be finite, got {cdot.tolist()}, s_dot {s_dot!r}")
        for msg in self.controller.set_velocity(cdot):
            self._message(msg)
        limit = self.controller.config.control.s_rate_max_mm_s
        if abs(s_dot) > limit:
            self._message(f"s_dot {s_dot:g} mm/s clamped to {limit:g} mm/s")
            s_dot = math.copysign(limit, s_dot)
        self.actuator.request(section if s_dot else None, s_dot)
        self._velocity_t = now if (np.any(cdot[:, :2]) or s_dot) else None
        self.guard.operator(cdot, section if s_dot else None, s_dot)  # metal14 clearance guard

    def _request_goal_length(self) -> None:
        """Push-pull toward GoToConfiguration's lengths: the tube furthest off first, slowing
        as it nears (the sequencer ramps and re-grips); done within GOAL_LENGTH_TOL_MM."""
        assert self._goal_lengths is not None
        err = self._goal_lengths - self.controller.commanded[:, 2]
        k = self._goal_section
        if k is None or abs(err[k]) <= GOAL_LENGTH_TOL_MM:  # finish a tube before the next
            k = int(np.argmax(np.abs(err)))
            self._goal_section = k
        if abs(err[k]) <= GOAL_LENGTH_TOL_MM:
            self._goal_lengths = self._goal_section = None
            self.actuator.request(None, 0.0)
            return
        limit = self.controller.config.control.s_rate_max_mm_s
        speed = min(limit, max(GOAL_LENGTH_MIN_SPEED_MM_S, GOAL_LENGTH_GAIN_PER_S * abs(err[k])))
        self.actuator.request(k, math.copysign(speed, err[k]))

    def _set_grippers(self, closed: tuple[bool, ...]) -> None:
        if len(closed) != 4:
            raise ValueError(f"closed = {closed!r}: expected 4 booleans (a, b, c, d)")
        if self._motion_refusal():
            raise ValueError(self._motion_refusal())
        if self.actuator.state is not ActuatorState.IDLE or self._velocity_t is not None:
            raise ValueError("grippers are set manually only while nothing moves")
        fb = self._last_fb
        if fb is None:
            raise ValueError("no station feedback yet: gripper state unknown")
        # The actuator validates against Table I and closes the union of the present and the
        # target jaws before it opens any, so no tube is ever held by nothing in between.
        self.actuator.set_manual(tuple(bool(x) for x in closed), fb.ballscrew_position_mm)
        self._manual_active = any(not x for x in closed[:3]) or not closed[3]

    def _end_manual_grippers(self) -> None:
        """Motion starts from all closed: a manual gripper state does not outlive it."""
        if self._manual_active and self._last_fb is not None:
            self._manual_active = False
            self.actuator.set_manual(ALL_CLOSED, self._last_fb.ballscrew_position_mm)

    def _message(self, text: str) -> None:
        """Queue a message for the next snapshot; repeats of a queued one are dropped."""
        if len(self._messages) < MESSAGE_LIMIT and text not in self._messages:
            self._messages.append(text)

    # ------------------------------------------------------------------ snapshots
    def _record(self, now: float, period: float, compute: float) -> None:
        out = self._last_out
        fb = self._last_fb
        meas = self.controller.measured
        commanded = self.controller.commanded
        tension = fb.tendon_tension_n if fb is not None else np.zeros(9)
        i = self._buf_n
        if i < len(self._buf_t):
            self._buf_t[i] = now
            self._buf_tension[i] = tension
            self._buf_kappa[i] = meas[:, 0]
            self._buf_kappa_cmd[i] = commanded[:, 0]
            self._buf_n += 1
        if self._on_tick is not None and fb is not None:
            self._on_tick(
                TickRecord(
                    t=now,
                    commanded=commanded,
                    measured=meas,
                    tension_n=tension,
                    position_mm=fb.tendon_position_mm,
                    velocity_mm_s=self._sent,
                    grippers=fb.grippers,
                    ballscrew_mm=fb.ballscrew_position_mm,
                    station_faults=int(fb.faults),
                    safe_stop=self._safe_stop.cause.value if self._safe_stop else "",
                    period_s=period,
                    compute_s=compute,
                    compensation=self.controller.compensation,
                    clearance_mm=self.guard.gap_mm,  # metal14
                    guard_scale=self.guard.scale,
                )
            )
        self._ticks_since_snap += 1
        if self._ticks_since_snap >= self._snap_every:
            self._ticks_since_snap = 0
            self._publish(now, out)

    def _publish(self, now: float, out: ControlOutput | None) -> None:
        n = self._buf_n
        samples = Samples(
            t=_ro(self._buf_t[:n].copy()),
            tension_n=_ro(self._buf_tension[:n].copy()),
            kappa=_ro(self._buf_kappa[:n].copy()),
            kappa_cmd=_ro(self._buf_kappa_cmd[:n].copy()),
        )
        self._buf_n = 0
        fb = self._last_fb
        health = self._last_health or LinkHealth(False, math.inf, 0, 0)
        meas = self.controller.measured
        try:
            tip = self.model.tip_pose(meas)
        except ValueError:
            tip = np.eye(4)
        self._seq += 1
        snap = Snapshot(
            seq=self._seq,
            t=now,
            configuration=_ro(meas),
            commanded=_ro(self.controller.commanded),
            velocity_cmd=_ro(out.cdot.copy() if out is not None else np.zeros((3, 3))),
            tip_pose=_ro(np.array(tip, dtype=float)),
            tendon_tension_n=_ro(fb.tendon_tension_n.copy() if fb else np.zeros(9)),
            tendon_position_mm=_ro(fb.tendon_position_mm.copy() if fb else np.zeros(9)),
            tendon_velocity_mm_s=_ro(np.array(self._sent, dtype=float)),
            samples=samples,
            grippers=self._gripper_view(fb),
            calibration=self._calibration_view(),
            safe_stop=self._safe_stop,
            station_faults=fb.faults if fb else StationFault.NONE,
            link=health,
            loop=self._loop_stats(),
            compensation=self.controller.compensation,
            backend=self._backend,
            messages=tuple(self._messages),
            clearance=self.guard.view(),  # metal14
        )
        self._messages = []
        with self._snap_lock:
            self._snapshots.append(snap)
        self._latest = snap

    def _gripper_view(self, fb: StationFeedback | None) -> GripperView:
        if fb is None:
            states = (GripperState.FAULT,) * 4
            return GripperView(states, 0, math.nan, math.nan, physical_tube_status(states, 0), "")
        area = area_of(fb.ballscrew_position_mm, self.config.drive)
        return GripperView(
            states=fb.grippers,
            d_area=area,
            ballscrew_mm=fb.ballscrew_position_mm,
            pressure_mpa=fb.pressure_mpa,
            tubes=physical_tube_status(fb.grippers, area),
            sequence=self.actuator.sequence_text,
        )

    def _calibration_view(self) -> CalibrationView:
        cal = self._calibration
        result = cal.result
        stamp = result.timestamp if result is not None else None
        if self._calibrating:
            return CalibrationView(cal.state, float(cal.progress), cal.message, stamp)
        if self.controller.calibrated:
            return CalibrationView(CalibrationState.CALIBRATED, 1.0, cal.message or "", stamp)
        return CalibrationView(cal.state, float(cal.progress), cal.message or "", stamp)

    def _loop_stats(self) -> LoopStats:
        periods = self._t_period.values()
        compute = self._t_compute.values()
        note = "; ".join(x for x in (self._rate_note, "real-time: " + self._rt_status.summary) if x)
        if periods.size == 0:
            return LoopStats(0.0, 0.0, 0.0, 0.0, self.overruns, note)
        jitter = np.abs(periods - self._period) * 1e3
        p50, p99 = np.percentile(jitter, (50, 99))
        return LoopStats(
            rate_hz=float(1.0 / periods.mean()) if periods.mean() > 0 else 0.0,
            jitter_p50_ms=float(p50),
            jitter_p99_ms=float(p99),
            tick_compute_us=float(np.median(compute) * 1e6),
            overruns=self.overruns,
            note=note,
        )


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def _fault_names(faults: StationFault) -> str:
    if not faults:
        return "none"
    return "|".join(f.name for f in StationFault if f and f in faults and f.name)
