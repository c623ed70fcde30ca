"""The worker's safety supervisor: every safe-stop cause, the latch, and its release.

Each tick it judges the station's data by the station's own stamps and counters (link and
heartbeat age, station faults, tension ceiling, a tendon break counted in station samples,
deadline misses reported by the scheduler) and latches the first cause found into a
:class:`SafeStop`: motion stopped, grippers closed, the station told to hold. The latch is
released only after the operator acknowledges *and* the cause has cleared within
``ACK_WINDOW_S``. Link hiccups before anything moved wait instead of latching (start-up
grace), and feedback a few periods old pauses motion without a latch (ride-through).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable

import numpy as np

from ppcm_gui.control.controller import Controller
from ppcm_gui.control.grippers import BackboneActuator
from ppcm_gui.control.output import StationOutput
from ppcm_gui.control.planner import GoalPlanner
from ppcm_gui.core.snapshot import SafeStop, SafeStopCause
from ppcm_gui.core.station import (
    STATION_SAMPLE_HZ,
    DriveStation,
    LinkHealth,
    StationFault,
    StationFeedback,
    StationState,
)

ACK_WINDOW_S = 1.0  # after AcknowledgeSafeStop the cause must clear within this time
CLEAR_RETRY_S = 0.05  # inside that window a refused clear is asked again this often
STARTUP_GRACE_S = 1.0  # before any motion: link hiccups wait (no latch)
# Ride-through: the worker pauses motion (no latch) while the newest feedback is older than this
# and resumes with the next fresh sample; only a silence past the link timeout latches. Chosen
# from the feedback ages measured under load (benchmarks/link_gaps.py, docs/reliability.md):
# p99.9 24 ms with the simulator in the control process on a host at load 18.
FEEDBACK_STALE_S = 0.025


class SafetySupervisor:
    """Safe-stop causes, latch, acknowledge, start-up grace, ride-through; see module doc.

    ``on_latch`` and ``on_release`` tell the worker (its lifecycle) that a stop latched or
    cleared; ``say`` queues a message for the next snapshot.
    """

    def __init__(
        self,
        controller: Controller,
        actuator: BackboneActuator,
        station: DriveStation,
        output: StationOutput,
        planner: GoalPlanner,
        *,
        say: Callable[[str], None],
        on_latch: Callable[[], None],
        on_release: Callable[[], None],
    ) -> None:
        self._controller = controller
        self._actuator = actuator
        self._station = station
        self._output = output
        self._planner = planner
        self._say = say
        self._on_latch = on_latch
        self._on_release = on_release
        self.safe_stop: SafeStop | None = None
        self._ack_deadline: float | None = None
        self._clear_sent_t = -math.inf  # the last authenticated clear, inside an ack window
        self._break_armed = np.zeros(9, dtype=bool)
        self._slack_since = np.full(9, math.nan)
        self._slack_watch = False  # any tendon in _slack_since (skips the arrays when none)
        self.t_start: float | None = None  # the first tick
        self._startup_cleared = False
        self.startup_hold = False  # this tick: waiting for the station in the start-up grace
        self.moved = False  # any motion command accepted yet (ends the start-up grace)
        self._paused = False  # feedback stale: motion paused, not latched

    # ------------------------------------------------------------------ latch and release
    def latch(self, cause: SafeStopCause, detail: str, now: float) -> None:
        if self.safe_stop is not None:
            return
        self.safe_stop = SafeStop(cause, detail, now)
        self._ack_deadline = None
        self._say(f"SAFE STOP ({cause.value}): {detail}")
        self._controller.stop()
        self._planner.cancel()
        self._actuator.request(None, 0.0)
        self._actuator.abort(f"{cause.value}: {detail}")
        self._output.hold()
        try:  # also for a station fault: the station holds already, and so the console says
            self._station.emergency_stop()
        except Exception as exc:  # pragma: no cover - driver raising on send
            self._say(f"emergency stop frame failed: {exc}")
        self._on_latch()  # the worker's phase (and calibration) last: the robot is held first

    def acknowledge(self, now: float) -> None:
        """The operator's acknowledge: the only place a clear is sent from."""
        if self.safe_stop is not None:
            self._station.clear_faults()
            self._clear_sent_t = now
            self._ack_deadline = now + ACK_WINDOW_S

    def during_safe_stop(self, now: float, fb: StationFeedback, health: LinkHealth) -> None:
        """Hold, keep measuring for the display, and clear the latch once acknowledged + clear
        (``on_release`` then tells the worker)."""
        self._output.hold()
        if self._controller.calibrated:
            with contextlib.suppress(ValueError):
                self._controller.measure(fb.tendon_position_mm, fb.tendon_tension_n)
        if self._ack_deadline is None or self.safe_stop is None:
            return
        reason = self.cause(now, fb, health, latch=False)
        if not reason:
            self._say(f"safe stop cleared ({self.safe_stop.cause.value})")
            self.safe_stop = None
            self._ack_deadline = None
            self._slack_since[:] = math.nan
            self._controller.hold()
            self._actuator.request(None, 0.0)
            # consume the actuator's one-shot report of our own abort; it goes FAULT -> IDLE
            self._actuator.step(
                now,
                fb.grippers,
                fb.ballscrew_position_mm,
                self._controller.commanded[:, 2],
                fb.pressure_mpa,
            )
            self._on_release()
        elif now > self._ack_deadline:
            self._ack_deadline = None
            self._say(f"safe stop not cleared, cause still present: {reason}")
        elif (
            fb.state in (StationState.SAFE_HOLD, StationState.FAULT)
            and now - self._clear_sent_t >= CLEAR_RETRY_S
        ):
            # Still inside the operator's acknowledge window: the station refused (its cause
            # persisted a moment longer, or the clear answered a challenge it had renewed),
            # so ask again with the newest challenge; never after the window.
            self._station.clear_faults()
            self._clear_sent_t = now

    # ------------------------------------------------------------------ causes
    def no_feedback(self, now: float, health: LinkHealth) -> None:
        """Nothing from the station yet: latch only past the link timeout with no link."""
        waited = now - (self.t_start or now)
        if waited > self._controller.config.control.link_timeout_s and not health.connected:
            self.latch(
                SafeStopCause.LINK_LOST, f"no feedback from the station for {waited:.2f} s", now
            )

    def in_startup(self, now: float) -> bool:
        """First second of the loop, before anything was commanded to move."""
        return self.t_start is not None and now - self.t_start < STARTUP_GRACE_S and not self.moved

    def startup_watchdog(self, now: float, fb: StationFeedback) -> None:
        """A station that latched its watchdog before this loop ran becomes a safe stop.

        It is never cleared without the operator (issue 13): the watchdog latched because the
        previous control loop stopped (a crash, a kill, a restart), possibly in mid-motion,
        and the operator, not the new loop, must decide that the robot may be released. The
        acknowledge sends the authenticated clear; the station refuses it while its cause
        persists.
        """
        if self._startup_cleared or self.t_start is None:
            return
        self._startup_cleared = True
        if fb.state == StationState.SAFE_HOLD and StationFault.WATCHDOG in fb.faults:
            self.latch(
                SafeStopCause.STATION_FAULT,
                "the station has held the robot since before this console started (watchdog "
                f"latched, faults {fault_names(fb.faults)}): check the robot, then acknowledge "
                "to release it",
                now,
            )

    def cause(self, now: float, fb: StationFeedback, health: LinkHealth, *, latch: bool) -> str:
        """First active safe-stop cause ("" if none); latches it when ``latch``."""
        c = self._controller.config.control

        def hit(cause: SafeStopCause, detail: str) -> str:
            if latch and cause is SafeStopCause.LINK_LOST and self.in_startup(now):
                self.startup_hold = True  # the robot has not moved yet: wait, do not latch
                self._say(f"waiting for the station: {detail}")
            elif latch:
                self.latch(cause, detail, now)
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
                f"station {fb.state.name}, faults {fault_names(fb.faults)}",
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

    def check_causes(
        self, now: float, fb: StationFeedback, health: LinkHealth, *, calibrating: bool
    ) -> None:
        if self.cause(now, fb, health, latch=True):
            return
        self._check_break(now, fb, calibrating)

    def _check_break(self, now: float, fb: StationFeedback, calibrating: bool) -> None:
        """A tendon that was taut and stays slack while compensation holds it taut has broken.

        "How long" is counted in station samples, the station's own clock: a late tick that
        sees one sample after a gap must not take the gap for slack time.
        """
        ctl = self._controller
        c = ctl.config.control
        tensions = fb.tendon_tension_n
        station_t = fb.sample / STATION_SAMPLE_HZ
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
        if not (ctl.compensation and ctl.calibrated and not calibrating):
            return
        slack_s = station_t - self._slack_since
        broken = np.flatnonzero(slack_s >= c.break_detect_time_s - 1e-9)
        if broken.size:
            i = int(broken[0])
            self._break_armed[i] = False
            self.latch(
                SafeStopCause.TENDON_BREAK,
                f"tendon {i + 1} at {tensions[i]:.2f} N below the slack threshold "
                f"{c.slack_threshold_n:g} N for {slack_s[i]:.3f} s of station samples while "
                "it should be taut",
                now,
            )
            self._slack_since[i] = math.nan

    # ------------------------------------------------------------------ ride-through
    def feedback_stale(self, now: float, fb: StationFeedback) -> bool:
        """Ride-through: feedback a few periods old pauses motion (tension held, grippers as
        they are, no latch); the next fresh sample resumes. The link timeout latches."""
        age = now - fb.t
        if age <= FEEDBACK_STALE_S:
            if self._paused:
                self._paused = False
                self._say("station feedback fresh again: motion resumed")
            return False
        if not self._paused:
            self._paused = True
            self._say(f"station feedback {age * 1e3:.0f} ms old: motion paused")
        self._output.pause()
        return True


def fault_names(faults: StationFault) -> str:
    if not faults:
        return "none"
    return "|".join(f.name for f in StationFault if f and f in faults and f.name)
