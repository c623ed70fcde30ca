"""The worker's snapshot publisher: per-tick samples and records, immutable snapshots.

Every tick it appends the tick's tension and curvatures to preallocated buffers (no
allocation on the usual tick) and hands a :class:`TickRecord` to the telemetry hook if there
is one; every ``snap_every`` ticks it freezes those buffers and the latest state into a
read-only :class:`Snapshot` on a bounded queue (``SNAPSHOT_QUEUE``), so a console that stops
draining loses old snapshots instead of growing the worker's memory. Messages from any room
are queued here for the next snapshot, repeats dropped.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ppcm_gui.control.clearance_guard import ClearanceGuard
from ppcm_gui.control.controller import Controller, ControlOutput
from ppcm_gui.control.gripper_states import area_of, physical_tube_status
from ppcm_gui.control.grippers import BackboneActuator
from ppcm_gui.control.scheduler import LoopScheduler
from ppcm_gui.core.snapshot import (
    CalibrationView,
    GripperView,
    LoopStats,
    SafeStop,
    Samples,
    Snapshot,
)
from ppcm_gui.core.station import GripperState, LinkHealth, StationFault, StationFeedback

SNAPSHOT_QUEUE = 256  # ~5 s at 50 Hz; older snapshots are dropped when nobody drains
MESSAGE_LIMIT = 32  # messages kept for the next snapshot
_NO_LINK = LinkHealth(False, math.inf, 0, 0)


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


class SnapshotPublisher:
    """Buffers, telemetry hook, snapshot queue and messages; see the module docstring."""

    def __init__(
        self,
        controller: Controller,
        actuator: BackboneActuator,
        guard: ClearanceGuard,
        scheduler: LoopScheduler,
        *,
        backend: str,
        on_tick: Callable[[TickRecord], None] | None,
        calibration_view: Callable[[], CalibrationView],
    ) -> None:
        self._controller = controller
        self._actuator = actuator
        self._guard = guard
        self._scheduler = scheduler
        self._backend = backend
        self._on_tick = on_tick
        self._calibration_view = calibration_view
        self._snapshots: deque[Snapshot] = deque(maxlen=SNAPSHOT_QUEUE)
        self._lock = threading.Lock()
        self.latest: Snapshot | None = None
        self._seq = 0
        self.messages: list[str] = []
        self.configure(
            controller.config.control.rate_hz, controller.config.control.snapshot_rate_hz
        )

    def configure(self, rate_hz: float, snapshot_rate_hz: float) -> None:
        """Snapshot decimation and sample buffers for a control rate (drops pending samples)."""
        self.snap_every = max(1, round(rate_hz / snapshot_rate_hz))
        cap = self.snap_every * 4
        self._buf_t = np.zeros(cap)
        self._buf_tension = np.zeros((cap, 9))
        self._buf_kappa = np.zeros((cap, 3))
        self._buf_kappa_cmd = np.zeros((cap, 3))
        self._buf_n = 0
        self._ticks_since_snap = 0

    def message(self, text: str) -> None:
        """Queue a message for the next snapshot; repeats of a queued one are dropped."""
        if len(self.messages) < MESSAGE_LIMIT and text not in self.messages:
            self.messages.append(text)

    def drain(self) -> list[Snapshot]:
        with self._lock:
            out = list(self._snapshots)
            self._snapshots.clear()
        return out

    # ------------------------------------------------------------------ per tick
    def record(
        self,
        now: float,
        period: float,
        compute: float,
        fb: StationFeedback | None,
        health: LinkHealth | None,
        out: ControlOutput | None,
        sent: np.ndarray,
        safe_stop: SafeStop | None,
    ) -> None:
        ctl = self._controller
        meas = ctl.measured
        commanded = ctl.commanded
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
                    velocity_mm_s=sent,
                    grippers=fb.grippers,
                    ballscrew_mm=fb.ballscrew_position_mm,
                    station_faults=int(fb.faults),
                    safe_stop=safe_stop.cause.value if safe_stop else "",
                    period_s=period,
                    compute_s=compute,
                    compensation=ctl.compensation,
                    clearance_mm=self._guard.gap_mm,  # metal14
                    guard_scale=self._guard.scale,
                )
            )
        self._ticks_since_snap += 1
        if self._ticks_since_snap >= self.snap_every:
            self._ticks_since_snap = 0
            self._publish(now, fb, health, out, sent, safe_stop)

    def _publish(
        self,
        now: float,
        fb: StationFeedback | None,
        health: LinkHealth | None,
        out: ControlOutput | None,
        sent: np.ndarray,
        safe_stop: SafeStop | None,
    ) -> None:
        n = self._buf_n
        samples = Samples(
            t=_ro(self._buf_t[:n].copy()),
            tension_n=_ro(self._buf_tension[:n].copy()),
            kappa=_ro(self._buf_kappa[:n].copy()),
            kappa_cmd=_ro(self._buf_kappa_cmd[:n].copy()),
        )
        self._buf_n = 0
        ctl = self._controller
        meas = ctl.measured
        try:
            tip = ctl.model.tip_pose(meas)
        except ValueError:
            tip = np.eye(4)
        self._seq += 1
        snap = Snapshot(
            seq=self._seq,
            t=now,
            configuration=_ro(meas),
            commanded=_ro(ctl.commanded),
            velocity_cmd=_ro(out.cdot.copy() if out is not None else np.zeros((3, 3))),
            tip_pose=_ro(np.array(tip, dtype=float)),
            tendon_tension_n=_ro(fb.tendon_tension_n.copy() if fb else np.zeros(9)),
            tendon_position_mm=_ro(fb.tendon_position_mm.copy() if fb else np.zeros(9)),
            tendon_velocity_mm_s=_ro(np.array(sent, dtype=float)),
            samples=samples,
            grippers=self._gripper_view(fb),
            calibration=self._calibration_view(),
            safe_stop=safe_stop,
            station_faults=fb.faults if fb else StationFault.NONE,
            link=health or _NO_LINK,
            loop=self._loop_stats(),
            compensation=ctl.compensation,
            backend=self._backend,
            messages=tuple(self.messages),
            clearance=self._guard.view(),  # metal14
        )
        self.messages = []
        with self._lock:
            self._snapshots.append(snap)
        self.latest = snap

    def _gripper_view(self, fb: StationFeedback | None) -> GripperView:
        if fb is None:
            states = (GripperState.FAULT,) * 4
            return GripperView(states, 0, math.nan, math.nan, physical_tube_status(states, 0), "")
        area = area_of(fb.ballscrew_position_mm, self._controller.config.drive)
        return GripperView(
            states=fb.grippers,
            d_area=area,
            ballscrew_mm=fb.ballscrew_position_mm,
            pressure_mpa=fb.pressure_mpa,
            tubes=physical_tube_status(fb.grippers, area),
            sequence=self._actuator.sequence_text,
        )

    def _loop_stats(self) -> LoopStats:
        sched = self._scheduler
        periods = sched.periods.values()
        compute = sched.computes.values()
        note = "; ".join(x for x in (sched.rate_note, "real-time: " + sched.rt_status.summary) if x)
        if periods.size == 0:
            return LoopStats(0.0, 0.0, 0.0, 0.0, sched.overruns, note)
        jitter = np.abs(periods - sched.period) * 1e3
        p50, p99 = np.percentile(jitter, (50, 99))
        return LoopStats(
            rate_hz=float(1.0 / periods.mean()) if periods.mean() > 0 else 0.0,
            jitter_p50_ms=float(p50),
            jitter_p99_ms=float(p99),
            tick_compute_us=float(np.median(compute) * 1e6),
            overruns=sched.overruns,
            note=note,
        )


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a
