"""Backbone actuation: the push-pull sequencer over Table I (lookups in :mod:`gripper_states`).

Grippers a, b, c hold tubes 1, 2, 3 (proximal, middle, distal backbone); gripper d rides the
ballscrew and grips tube 1, 2 or 3 depending on the area it is in. Only the four Table I
combinations are safe while d is closed; everything else makes d fight a closed gripper or lets
a tube slide unheld. :class:`BackboneActuator` turns an operator push-pull velocity into the
gripper/ballscrew sequence (docs/push_pull.md), one call per control tick, with time passed in,
so it is tested without threads or clocks.
"""

from __future__ import annotations

import collections
import math

import numpy as np

from ppcm_gui.control.gripper_states import (
    _D_OPEN,
    _F,
    _VALID_IN_AREA,
    ALL_CLOSED,
    RELEASE_PATTERN,
    ActuatorOutput,
    ActuatorState,
    Closed,
    Feedback,
    InvalidGripperState,
    _describe,
    area_of,
    input_fault,
    manual_command,
    physical_tube_status,
    stroke_range,
    tube_status,
    union_closed,
)
from ppcm_gui.core import table_i
from ppcm_gui.core.config import SECTION_NAMES, DriveConfig, SectionsConfig
from ppcm_gui.core.snapshot import TubeStatus
from ppcm_gui.core.station import GRIPPERS, GripperState
from ppcm_gui.core.table_i import AREA_NAMES

# the Table I helpers live in gripper_states; these names stay importable from here
__all__ = ["ActuatorState", "BackboneActuator", "InvalidGripperState", "tube_status"]
_TABLE_I = table_i.TABLE_I  # the one Table I (core/table_i.py), shared with station and plant

STILL_MM = 0.002  # ballscrew travel per step below which it counts as stopped
STILL_TICKS = 2  # ... for this many consecutive steps before the jaws close
# Feedback may lag the carriage by up to the worker's ride-through bound (FEEDBACK_STALE_S,
# 25 ms) plus a period at the slowest rate: positioning d predicts where the carriage is from
# what was commanded over that long, so a late reading does not make it overshoot and hunt.
FEEDBACK_LAG_S = 0.025 + 1.0 / 250.0


class BackboneActuator:
    """The push-pull sequencer: call :meth:`request` as often as wanted, :meth:`step` every tick.

    Stroke policy: when d reaches the end of its area's stroke and the request persists, it
    re-grips (close all, open d, move d to the far end, close d, release, go on) until the
    section reaches s_min/s_max. After a fault it holds all closed until the operator releases
    the request, so a held input never restarts a sequence that just failed.
    """

    def __init__(
        self,
        drive: DriveConfig,
        sections: SectionsConfig,
        *,
        gripper_timeout_s: float | None = None,
        min_stroke_mm: float = 5.0,
        position_tol_mm: float = 0.1,
        end_tol_mm: float = 0.05,
    ) -> None:
        self._drive = drive
        self._s_min = tuple(s.s_min_mm for s in sections)
        self._s_max = tuple(s.s_max_mm for s in sections)
        actuation = max(drive.gripper_open_time_s, drive.gripper_close_time_s)
        self.gripper_timeout_s = (
            3.0 * actuation + 0.5 if gripper_timeout_s is None else float(gripper_timeout_s)
        )
        if not self.gripper_timeout_s > 0:
            raise ValueError(f"gripper_timeout_s = {gripper_timeout_s!r}: allowed > 0")
        if not 0 < min_stroke_mm <= drive.area_stroke_mm:
            raise ValueError(
                f"min_stroke_mm = {min_stroke_mm!r}: out of range, allowed (0, "
                f"{drive.area_stroke_mm}] (drive.area_stroke_mm)"
            )
        self._min_stroke = float(min_stroke_mm)
        self._pos_tol = float(position_tol_mm)
        self._end_tol = float(end_tol_mm)
        self._strokes = tuple(stroke_range(a, drive) for a in (1, 2, 3))
        self._vmax = drive.ballscrew_speed_max_mm_s
        self._two_a = 2.0 * drive.ballscrew_accel_max_mm_s2
        # Ends are approached with this margin, not to the last hundredth: the section lengths
        # the sequencer sees are one tick old (the worker's commanded lengths before this tick's
        # step) and the ramp stops within one tick of velocity change, so braking exactly onto
        # s_min/s_max or the stroke end ran into the station's BALLSCREW_LIMIT (issue 13).
        # Two ticks of travel at full speed at the slowest loop rate (250 Hz) + end_tol.
        self._end_zone = self._end_tol + 2.0 * self._vmax / 250.0

        self._req_section: int | None = None
        self._req_speed = 0.0
        self._state = ActuatorState.IDLE
        self._t0: float | None = None  # entry time of the current wait (None: no wait running)
        self._cmd = ALL_CLOSED
        self._text = ""
        self._section: int | None = None  # section the running sequence serves
        self._target_mm = 0.0
        self._drive_dir: bool | None = None  # direction the DRIVING text was written for
        self._move_timeout = 0.0
        self._v_cmd = 0.0  # ballscrew velocity commanded last tick (ramped at the accel limit)
        self._last_pos: float | None = None  # ballscrew position at the previous step
        self._still = 0  # consecutive steps the ballscrew has not moved (STOPPING)
        self._last_now: float | None = None
        self._pending_fault: str | None = None
        self._dv = 0.0
        self._stop_text = "closing all"
        self._in_flight: collections.deque[tuple[float, float]] = collections.deque()
        self._pending_notice: str | None = None
        self._manual: tuple[bool, bool, bool, bool] | None = None  # operator's held state
        self._last_notice_key: tuple[object, ...] | None = None
        self._tubes = (_F, _F, _F)

    # --- operator side ---------------------------------------------------------------------
    def request(self, section: int | None, s_dot_mm_s: float) -> None:
        """Push-pull velocity of section 0/1/2; None or 0 stops and holds. Cheap; call freely."""
        if section is not None and (
            isinstance(section, bool)
            or not isinstance(section, int | np.integer)
            or not 0 <= section <= 2
        ):
            raise ValueError(f"section = {section!r}: out of range, allowed 0, 1, 2 or None")
        v = float(s_dot_mm_s)
        if not math.isfinite(v):
            raise ValueError(f"s_dot_mm_s = {s_dot_mm_s!r}: expected a finite velocity")
        if section is None or v == 0.0:
            self._req_section, self._req_speed = None, 0.0
            self._last_notice_key = None
        else:
            self._req_section, self._req_speed = int(section), v

    def set_manual(self, closed: tuple[bool, bool, bool, bool], ballscrew_mm: float) -> None:
        """Manual gripper command (SetGrippers), accepted only while IDLE with no request.

        Allowed: a Table I row for d's current area with d closed, or d open with a, b, c
        closed. It is held while idle; a push-pull request first closes all, a fault closes all.
        Raises :class:`InvalidGripperState` naming the combination or the reason.
        """
        if self._state is not ActuatorState.IDLE or self._req_section is not None:
            busy = self._text or "a push-pull request is active"
            raise InvalidGripperState(f"manual gripper command {closed!r} refused while {busy}")
        cmd = manual_command(closed, area_of(ballscrew_mm, self._drive))
        # Close before opening: first the union of what is closed now and in the target (valid
        # whenever both are, as an area has one non-all-closed row), then, confirmed, the target.
        self._cmd = union_closed(self._cmd, cmd)
        self._t0 = None  # the wait for the union starts on the next step
        if cmd == ALL_CLOSED:
            self._manual, self._text = None, ""
        else:
            self._manual, self._text = cmd, "closing first for manual grippers"

    def abort(self, reason: str) -> None:
        """Stop now: all closed, ballscrew stopped, FAULT (held until the request is released)."""
        self._fault(f"aborted: {reason}")

    @property
    def state(self) -> ActuatorState:
        return self._state

    @property
    def sequence_text(self) -> str:
        return self._text

    @property
    def tubes(self) -> tuple[TubeStatus, TubeStatus, TubeStatus]:
        return self._tubes

    # --- control tick ----------------------------------------------------------------------
    def step(
        self,
        now: float,
        grippers: tuple[GripperState, ...],
        ballscrew_mm: float,
        section_lengths_mm: np.ndarray,
        pressure_mpa: float,
    ) -> ActuatorOutput:
        """Advance the sequence by one tick; returns what to command this tick."""
        if len(grippers) != 4:
            raise ValueError(f"grippers = {grippers!r}: expected 4 states (a, b, c, d)")
        pos = float(ballscrew_mm)
        moved = abs(pos - self._last_pos) if self._last_pos is not None else math.inf
        self._last_pos = pos
        area = area_of(pos, self._drive) if math.isfinite(pos) else 0
        self._tubes = physical_tube_status(grippers, area)
        velocity = 0.0
        dt = 0.0 if self._last_now is None else min(max(now - self._last_now, 0.0), 0.1)
        self._last_now = now
        self._dv = 0.5 * self._two_a * dt  # velocity change allowed this tick
        flight = self._in_flight  # travel commanded recently: maybe not in the feedback yet
        flight.append((now, self._v_cmd * dt))
        while flight and now - flight[0][0] > FEEDBACK_LAG_S:
            flight.popleft()
        st: ActuatorState | None = self._state
        if st is not ActuatorState.IDLE and st is not ActuatorState.FAULT:
            where = self._text or self._state.value
            problem = input_fault(self._drive, grippers, pos, pressure_mpa, where)
            if problem:
                self._fault(problem)
                st = None  # hold this tick; FAULT is handled from the next one

        if st is ActuatorState.IDLE:
            if self._manual is not None:
                self._step_manual(now, grippers, area, pressure_mpa, self._manual)
            if self._state is ActuatorState.IDLE and self._req_section is not None:
                self._start(now, pos, section_lengths_mm, pressure_mpa)
        elif st is ActuatorState.FAULT:
            if self._req_section is None:
                self._enter(ActuatorState.IDLE, ALL_CLOSED, "", now)
        elif st is ActuatorState.CLOSING_ALL or st is ActuatorState.CLOSING_D:
            if self._confirmed(grippers, now):
                self._plan(now, pos, area, section_lengths_mm)
        elif st is ActuatorState.OPENING_D:
            if self._req_section is None:
                self._enter(ActuatorState.CLOSING_ALL, ALL_CLOSED, "stopping: closing all", now)
            elif self._confirmed(grippers, now):
                self._begin_move(now, pos, self._req_section, self._req_speed)
        elif st is ActuatorState.MOVING_D:
            velocity = self._move_d(now, grippers, pos)
        elif st is ActuatorState.RELEASING:
            if self._req_section != self._section:
                self._enter(ActuatorState.CLOSING_ALL, ALL_CLOSED, "stopping: closing all", now)
            elif self._confirmed(grippers, now):
                self._enter(ActuatorState.DRIVING, self._cmd, "", now)
                self._drive_dir = None
                velocity = self._drive_velocity(now, grippers, pos, area, section_lengths_mm)
        elif st is ActuatorState.DRIVING:
            velocity = self._drive_velocity(now, grippers, pos, area, section_lengths_mm)
        elif st is ActuatorState.STOPPING:
            velocity = self._ramp(0.0)
            # Close only once the ballscrew has really stopped: the motor lags the ramped
            # command, and a jaw closing on a tube that still moves is a Table I violation the
            # station refuses. A ballscrew that never settles is closed on after the timeout.
            self._still = self._still + 1 if moved <= STILL_MM else 0
            settled = self._still >= STILL_TICKS
            timed_out = self._t0 is not None and now - self._t0 > self.gripper_timeout_s
            if velocity == 0.0 and (settled or timed_out):
                self._enter(ActuatorState.CLOSING_ALL, ALL_CLOSED, self._stop_text, now)
        self._v_cmd = velocity

        fault, self._pending_fault = self._pending_fault, None
        notice, self._pending_notice = self._pending_notice, None
        driving = velocity != 0.0 and (
            self._state is ActuatorState.DRIVING or self._state is ActuatorState.STOPPING
        )
        return ActuatorOutput(
            gripper_cmd=self._cmd,
            ballscrew_velocity_mm_s=velocity,
            moving_section=self._section if driving else None,
            s_dot_mm_s=velocity if driving else 0.0,
            tubes=self._tubes,
            sequence=self._text,
            fault=fault,
            notice=notice,
        )

    # --- internals -------------------------------------------------------------------------
    def _enter(self, state: ActuatorState, cmd: Closed, text: str, now: float | None) -> None:
        self._state, self._cmd, self._text, self._t0 = state, cmd, text, now
        self._manual = None  # any transition ends a manual hold

    def _ramp(self, target: float) -> float:
        """Velocity one tick closer to ``target`` at the ballscrew's acceleration limit.

        Commanding only what the ballscrew can follow keeps ``s_dot_mm_s`` (what the worker pays
        the tendons out by) equal to the real section rate, and stops the tube before a jaw closes.
        """
        v = self._v_cmd
        if target > v + self._dv:
            return v + self._dv
        if target < v - self._dv:
            return v - self._dv
        return target

    def _stop(self, now: float, text: str) -> float:
        """Leave DRIVING: ramp down (STOPPING), then close all with ``text`` shown."""
        self._stop_text = text
        self._enter(ActuatorState.STOPPING, self._cmd, f"stopping the {self._text_section()}", now)
        self._still = 0  # the STOPPING step closes all once the ballscrew has settled
        return self._ramp(0.0)

    def _text_section(self) -> str:
        return f"{SECTION_NAMES[self._section]} section" if self._section is not None else "tube"

    def _fault(self, reason: str) -> None:
        self._enter(ActuatorState.FAULT, ALL_CLOSED, f"fault: {reason}", None)
        self._section = None
        self._pending_fault = reason

    def _notice(self, key: tuple[object, ...], text: str) -> None:
        """Tell the operator once per held request, not every tick the request is repeated."""
        if key != self._last_notice_key:
            self._last_notice_key = key
            self._pending_notice = text

    def _step_manual(
        self, now: float, grippers: Feedback, area: int, pressure: float, manual: Closed
    ) -> None:
        """Apply a pending manual state once its close-first stage is confirmed; keep it valid."""
        if self._t0 is None:
            self._t0 = now
        if self._cmd != manual and self._confirmed(grippers, now):
            self._cmd, self._text = manual, "manual grippers"
        if self._state is not ActuatorState.IDLE:  # the close-first stage timed out
            return
        cmd = self._cmd
        if not pressure >= self._drive.min_hold_pressure_mpa:
            self._fault(
                f"supply pressure {pressure:.3g} MPa below min_hold_pressure_mpa "
                f"{self._drive.min_hold_pressure_mpa:g} MPa while holding manual grippers"
            )
        elif cmd[3] and (cmd[0], cmd[1], cmd[2]) not in _VALID_IN_AREA.get(area, ()):
            self._fault(f"manual {_describe(*cmd[:3], area)} is no longer a Table I state")

    def _confirmed(self, grippers: Feedback, now: float) -> bool:
        """True when every gripper reports what is commanded; faults on the wait's timeout."""
        cmd = self._cmd
        ok = True
        for i in range(4):
            if grippers[i] != (GripperState.CLOSED if cmd[i] else GripperState.OPEN):
                ok = False
                break
        if ok:
            return True
        if self._t0 is not None and now - self._t0 > self.gripper_timeout_s:
            late = [
                f"{GRIPPERS[i]} not {'CLOSED' if cmd[i] else 'OPEN'} ({grippers[i].name})"
                for i in range(4)
                if grippers[i] != (GripperState.CLOSED if cmd[i] else GripperState.OPEN)
            ]
            self._fault(
                f"timeout after {self.gripper_timeout_s:.2f} s while {self._text}: "
                + ", ".join(late)
            )
        return False

    def _holding(self, grippers: Feedback) -> bool:
        """While the ballscrew moves every jaw must stay as confirmed; else fault at once."""
        cmd = self._cmd
        for i in range(4):
            if grippers[i] != (GripperState.CLOSED if cmd[i] else GripperState.OPEN):
                self._fault(
                    f"gripper {GRIPPERS[i]} reports {grippers[i].name} while {self._text}, "
                    f"commanded {'CLOSED' if cmd[i] else 'OPEN'}"
                )
                return False
        return True

    def _room(self, section: int, direction: float, lengths: np.ndarray) -> float:
        """Length the section can still change in ``direction`` before s_min/s_max (mm)."""
        length = float(lengths[section])
        return self._s_max[section] - length if direction > 0 else length - self._s_min[section]

    def _start(self, now: float, pos: float, lengths: np.ndarray, pressure: float) -> None:
        k, v = self._req_section, self._req_speed
        assert k is not None
        name = SECTION_NAMES[k]
        if not pressure >= self._drive.min_hold_pressure_mpa:
            self._notice(
                (k, v > 0, "pressure"),
                f"push-pull of the {name} section refused: supply pressure {pressure:.3g} MPa "
                f"below min_hold_pressure_mpa {self._drive.min_hold_pressure_mpa:g} MPa",
            )
            return
        if self._room(k, v, lengths) <= self._end_zone:
            limit = f"s_max {self._s_max[k]:g}" if v > 0 else f"s_min {self._s_min[k]:g}"
            self._notice(
                (k, v > 0, "limit"),
                f"{name} section at {limit} mm: {'push' if v > 0 else 'pull'} refused",
            )
            return
        if not math.isfinite(pos):
            self._notice((k, v > 0, "pos"), f"ballscrew position {pos!r} unknown: refused")
            return
        self._section = k
        self._enter(ActuatorState.CLOSING_ALL, ALL_CLOSED, "closing all", now)

    def _plan(self, now: float, pos: float, area: int, lengths: np.ndarray) -> None:
        """All grippers confirmed closed: decide the next step from the request as it is now."""
        k, v = self._req_section, self._req_speed
        if k is None:
            self._section = None
            self._enter(ActuatorState.IDLE, ALL_CLOSED, "", now)
            return
        if self._room(k, v, lengths) <= self._end_zone:
            self._section = None
            self._enter(ActuatorState.IDLE, ALL_CLOSED, "", now)
            limit = f"s_max {self._s_max[k]:g}" if v > 0 else f"s_min {self._s_min[k]:g}"
            self._notice((k, v > 0, "limit"), f"{SECTION_NAMES[k]} section reached {limit} mm")
            return
        self._section = k
        lo, hi = self._strokes[k]
        stroke = hi - pos if v > 0 else pos - lo
        in_place = area == k + 1 and lo - self._pos_tol <= pos <= hi + self._pos_tol
        if not in_place or stroke < self._min_stroke:
            self._enter(ActuatorState.OPENING_D, _D_OPEN, "opening d", now)
            return
        opened = [n for n, c in zip("abc", RELEASE_PATTERN[k], strict=True) if not c]
        self._enter(
            ActuatorState.RELEASING,
            (*RELEASE_PATTERN[k], True),
            f"releasing tube {k + 1} (opening {', '.join(opened)})",
            now,
        )

    def _begin_move(self, now: float, pos: float, k: int, v: float) -> None:
        lo, hi = self._strokes[k]
        self._section = k
        self._target_mm = lo if v > 0 else hi
        distance = abs(self._target_mm - pos)
        accel_time = self._vmax / (0.5 * self._two_a)
        self._move_timeout = 3.0 * (distance / self._vmax + accel_time) + 0.5
        regrip = pos >= lo - self._pos_tol and pos <= hi + self._pos_tol
        verb = "re-grip: moving d back in" if regrip else "moving d to"
        self._enter(ActuatorState.MOVING_D, _D_OPEN, f"{verb} area {AREA_NAMES[k + 1]}", now)

    def _move_d(self, now: float, grippers: Feedback, pos: float) -> float:
        if not self._holding(grippers):
            return 0.0
        k = self._req_section
        if k is None:  # released: stop where we are, then close d there (a, b, c are closed)
            velocity = self._ramp(0.0)
            if velocity == 0.0:
                self._enter(ActuatorState.CLOSING_ALL, ALL_CLOSED, "stopping: closing all", now)
            return velocity
        if k != self._section:  # retarget: a, b, c are closed and d is open, so just go there
            self._begin_move(now, pos, k, self._req_speed)
        # Position predicted from the commanded travel the (possibly late) feedback may not
        # show yet: with a lag the plain reading overshoots and hunts (issue 13). Without lag
        # the prediction only brakes a little earlier; at rest it equals the reading.
        in_flight = sum(dx for _, dx in self._in_flight)
        err = self._target_mm - (pos + in_flight)
        settled = in_flight == 0.0  # at rest for a whole lag: the reading is where d is
        if abs(err) <= self._pos_tol and (
            not settled or abs(self._target_mm - pos) <= self._pos_tol
        ):
            # arrived (predicted): ramp down so d closes on a still carriage, and close only
            # once the reading, at rest for a whole lag, confirms the target; if it stopped
            # short, the approach below goes on from the reading (never back: no hunting)
            velocity = self._ramp(0.0)
            if velocity == 0.0 and settled:
                area = AREA_NAMES[k + 1]
                self._enter(ActuatorState.CLOSING_D, ALL_CLOSED, f"closing d in area {area}", now)
            return velocity
        assert self._t0 is not None
        if now - self._t0 > self._move_timeout:
            self._fault(
                f"timeout after {self._move_timeout:.2f} s while {self._text}: d at "
                f"{pos:.2f} mm, target {self._target_mm:.2f} mm"
            )
            return 0.0
        speed = min(self._vmax, math.sqrt(self._two_a * abs(err)))
        return self._ramp(speed if err > 0 else -speed)

    def _drive_velocity(
        self, now: float, grippers: Feedback, pos: float, area: int, lengths: np.ndarray
    ) -> float:
        k = self._section
        assert k is not None
        if self._req_section != k:
            return self._stop(now, "closing all")
        if not self._holding(grippers):
            return 0.0
        if area != k + 1:
            self._fault(f"d left area {AREA_NAMES[k + 1]} at {pos:.2f} mm while {self._text}")
            return 0.0
        v = self._req_speed
        lo, hi = self._strokes[k]
        stroke = hi - pos if v > 0 else pos - lo
        room = self._room(k, v, lengths)
        if room <= self._end_zone or stroke <= self._end_zone:
            # Stop and close all; the plan then re-grips if the request persists and room is left.
            return self._stop(now, "end of stroke: closing all")
        if (v > 0) is not self._drive_dir:  # format the text only when it changes
            self._drive_dir = v > 0
            self._text = f"{'pushing' if v > 0 else 'pulling'} the {SECTION_NAMES[k]} section"
        # Brake on the nearer end so the stop lands short of it (by the end zone) instead of
        # overshooting; on a reversal the ramp first brakes the motion already under way, which
        # this same curve kept slow enough for its own end.
        reach = max(0.0, min(room, stroke) - self._end_zone)
        speed = min(abs(v), self._vmax, math.sqrt(self._two_a * reach))
        cur = self._v_cmd
        if cur != 0.0 and (cur > 0) != (v > 0):
            c_stroke = hi - pos if cur > 0 else pos - lo
            c_reach = max(0.0, min(self._room(k, cur, lengths), c_stroke) - self._end_zone)
            if abs(cur) > math.sqrt(self._two_a * c_reach) + self._dv:
                return self._stop(now, "end of stroke: closing all")  # brake at once
        return self._ramp(speed if v > 0 else -speed)
