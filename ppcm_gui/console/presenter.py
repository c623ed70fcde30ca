"""The main window's presenter (no Qt): snapshots in, view models out.

The window's GUI tick hands the presenter what arrived (new snapshots, the newest one, the
camera's view, the joystick state); the presenter decides what each view shows this tick and
at what cadence, and turns robot state into text and a severity. Widgets only paint the
:class:`TickView`: they hold no rule about what a snapshot means, so those rules are tested
here without a window.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ppcm_gui.console.camera_service import CameraView
from ppcm_gui.core.snapshot import CalibrationState, CalibrationView, LoopStats, Snapshot
from ppcm_gui.core.station import LinkHealth, StationFault

# The slow views refresh every 3rd tick (~11 Hz at 30 ms: readable, cheaper), each on its own
# phase of the three, so no tick carries all of them: numbers and status on phase 0, the arc
# shapes and the 3-D view on phase 1, the section history on phase 2. Together they made
# every 3rd or 6th tick ~21 ms of GUI-thread CPU against ~9, the GUI thread missed the camera
# for > 33 ms after it, and 9-15 % of the frames were never shown.
SLOW_EVERY = 3
NUMBERS_PHASE, SHAPES_PHASE, SECTIONS_PHASE = 0, 1, 2
STALE_SNAPSHOT_S = 0.3  # no snapshot for this long: the link field says NO DATA
CAMERA_STALE_S = 0.5

# Severities a field is painted with (the widget maps them to theme colours).
OK, WARNING, DANGER, DIM = "", "warning", "danger", "dim"


@dataclass(frozen=True, slots=True)
class Field:
    """One status-bar field: its text, severity and (optional) tooltip."""

    text: str
    level: str = OK
    tip: str | None = None


@dataclass(frozen=True, slots=True)
class StatusView:
    """The robot's status fields, from one snapshot."""

    backend: Field
    link: Field
    loop: Field
    bus: Field
    calibration: Field | None  # None: leave as it is
    faults: Field


@dataclass(frozen=True, slots=True)
class OverlayState:
    """What the video overlay shows of the robot (None: not known)."""

    section: int
    configuration: np.ndarray | None
    tip_pose: np.ndarray | None
    mode: str


@dataclass(frozen=True, slots=True)
class JoystickView:
    name: str
    connected: bool
    error: str | None


@dataclass(frozen=True, slots=True)
class TickView:
    """Everything the window paints in one tick; None = leave that view as it is."""

    snapshots: tuple[Snapshot, ...]  # new snapshots, oldest first (their samples go to the plots)
    latest: Snapshot | None  # newest snapshot, None before the first
    numbers: bool  # slow cadence: numbers and status fields this tick
    shapes: bool  # the arc shapes and the 3-D view redraw this tick (slow, their own phase)
    plot_sections: bool  # the section history plot redraws this tick (slow, its own phase)
    status: StatusView | None
    calibration: CalibrationView | None  # for the calibration dialog, or None
    stale_link: Field | None  # replaces the link field: no data from the control loop
    overlay: OverlayState | None
    camera: CameraView
    camera_status: Field | None
    joystick: Field | None
    message: str | None  # transient status-bar message


def fault_names(faults: StationFault) -> list[str]:
    # iterating a Flag yields its named members only, so name is never None here
    return [str(f.name).lower().replace("_", " ") for f in StationFault if f.value and f in faults]


def link_field(link: LinkHealth) -> Field:
    if link.bus_off:
        return Field("link: BUS OFF", DANGER)
    if not link.connected:
        return Field(f"link: LOST ({link.heartbeat_age_s:.2f} s)", DANGER)
    drops = sum(link.dropped.values()) if link.dropped else 0
    extra = f", {drops} dropped" if drops else ""
    extra += f", {link.bus_errors} errors" if link.bus_errors else ""
    return Field(
        f"link: ok (hb {link.heartbeat_age_s * 1000:.0f} ms{extra})",
        WARNING if link.bus_errors else OK,
    )


def loop_field(loop: LoopStats, nominal_rate_hz: float) -> Field:
    slow = loop.rate_hz < 0.95 * nominal_rate_hz or loop.jitter_p99_ms > 1.0
    lowered = loop.note.startswith("host too slow")
    text = (
        f"loop: {loop.rate_hz:.0f} Hz, jitter p99 {loop.jitter_p99_ms:.2f} ms"
        + (", RT" if "SCHED_FIFO" in loop.note else ", no RT")
        + (" (lowered rate)" if lowered else "")
    )
    return Field(text, WARNING if slow or lowered else OK, loop.note or "control loop")


def calibration_field(cal: CalibrationView) -> Field:
    warn = cal.state in (
        CalibrationState.UNCALIBRATED,
        CalibrationState.FAILED,
        CalibrationState.CANCELLED,
    )
    text = f"calibration: {cal.state.value}"
    if cal.state == CalibrationState.RUNNING:
        text += f" {cal.progress * 100:.0f} %"
    return Field(text, WARNING if warn else OK)


def faults_field(snap: Snapshot) -> Field:
    names = fault_names(snap.station_faults)
    if snap.safe_stop is not None:
        names.insert(0, f"SAFE STOP ({snap.safe_stop.cause.value})")
    return Field("faults: " + (", ".join(names) if names else "none"), DANGER if names else OK)


def status_view(snap: Snapshot, nominal_rate_hz: float) -> StatusView:
    """The status fields of one snapshot."""
    load = snap.link.bus_load_percent
    return StatusView(
        backend=Field(f"backend: {snap.backend}"),
        link=link_field(snap.link),
        loop=loop_field(snap.loop, nominal_rate_hz),
        bus=Field(f"bus load: {load:.0f} %", WARNING if load > 70 else OK),
        calibration=calibration_field(snap.calibration),
        faults=faults_field(snap),
    )


def disconnected_view(reason: str) -> StatusView:
    """Nothing is live any more: never leave the last values looking current."""
    return StatusView(
        backend=Field("backend: disconnected", WARNING),
        link=Field(f"link: {reason}" if reason else "link: —"),
        loop=Field("loop: —"),
        bus=Field("bus: —"),
        calibration=None,
        faults=Field("faults: unknown (disconnected)", WARNING),
    )


def camera_field(view: CameraView) -> Field:
    if view.error:
        return Field(f"camera: {view.error}", WARNING)
    if not math.isfinite(view.age_s) or view.age_s > CAMERA_STALE_S:
        return Field(f"camera: no frames ({view.description})", WARNING)
    return Field(f"camera: {view.fps:.0f} fps")


def joystick_field(js: JoystickView) -> Field:
    """Joystick presence (not a fault: the keyboard and pad always work)."""
    if js.connected:
        return Field(f"joystick: {js.name or 'connected'}")
    if js.error:
        return Field("joystick: unavailable", DIM, js.error)
    return Field("joystick: none", DIM)


def stale_link_field(age_s: float) -> Field:
    return Field(f"NO DATA from control loop ({age_s:.1f} s)", DANGER)


class WindowPresenter:
    """Turns each GUI tick's input into a :class:`TickView` (keeps only the tick count)."""

    def __init__(self, nominal_rate_hz: float, clock: Callable[[], float] = time.perf_counter):
        self.nominal_rate_hz = nominal_rate_hz
        self.clock = clock
        self.ticks = 0

    def present(
        self,
        snapshots: Sequence[Snapshot],
        latest: Snapshot | None,
        *,
        section: int,
        mode: str,
        camera: CameraView,
        joystick: JoystickView,
        control_lost: bool = False,
        retraction_done: bool = False,
    ) -> TickView:
        phase = self.ticks % SLOW_EVERY
        numbers = phase == NUMBERS_PHASE
        shapes = phase == SHAPES_PHASE
        plot_sections = phase == SECTIONS_PHASE
        self.ticks += 1
        new = bool(snapshots)
        status = calibration = stale = None
        overlay: OverlayState | None = None
        if latest is not None:
            # a snapshot drained after the loss must not show the dead link as ok again
            if new and (numbers or latest.safe_stop is not None) and not control_lost:
                status = status_view(latest, self.nominal_rate_hz)
                calibration = latest.calibration
            age = self.clock() - latest.t
            if age > STALE_SNAPSHOT_S and not control_lost:
                stale = stale_link_field(age)
            if numbers:
                overlay = OverlayState(section, latest.configuration, latest.tip_pose, mode)
        else:
            overlay = OverlayState(section, None, None, mode)
        message = None
        if numbers and mode == "retract" and retraction_done:
            message = "retract: recorded path used up (back at start)"
        return TickView(
            snapshots=tuple(snapshots),
            latest=latest,
            numbers=numbers,
            shapes=shapes,
            plot_sections=plot_sections,
            status=status,
            calibration=calibration,
            stale_link=stale,
            overlay=overlay,
            camera=camera,
            camera_status=camera_field(camera) if numbers else None,
            joystick=joystick_field(joystick) if numbers else None,
            message=message,
        )
