"""Fault campaign rows "contact during each motion mode": the robot, moving in a mode, meets metal.

The real ``ControlWorker`` (with its clearance guard) on the real station firmware and plant in
lock-step (``campaign.Rig``), in a small dedicated scene (``SCENE_TOML``: the compressor's port
bore is too tight for a useful one): a wide radial port, a staggered blade row 5.1 mm beside
the straight robot (bending toward phi = 0 meets it) and the edge of a plate 6 mm below its tip
(extending a section meets it). Each mode runs twice:

- **guarded** (the engine model is the scene): the guard slows the motion inside its margin and
  stops it before contact. Stated: no true penetration (plant ground truth every tick), the
  robot came inside the margin, the guard stopped it, no safe stop.
- **override** (``ClearanceOverride``, a deliberate touch, logged): the plant resolves the
  contact. Stated: ground truth reports the contact (object = the metal met), the tube never
  sinks more than 0.3 mm (the stiff penalty: stopped, not driven through), and the limit the
  mode runs into trips a safe stop with its cause: bending pulls the tendons up to the tension
  ceiling; rotating rests the bent section on the blade with the true tensions below the
  ceiling (or reaches it); push-pull stalls the ballscrew against the metal (station fault) or
  bends the sections under the push up to the ceiling. After a stop the motors stop and the
  grippers hold (commands and ground truth).

Modes without motion toward metal (idle) or with the robot straight in the port (calibrating:
it winds the tendons, the robot does not travel) have no row; they are in ``campaign.MODES``.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass, field

import numpy as np

from faults.campaign import ALL_CLOSED, MODES, SETTLE_AFTER_STOP_S, Rig, _start_position
from ppcm_gui.core import commands as cmd
from ppcm_gui.core.config import load_config
from ppcm_gui.core.snapshot import SafeStopCause
from ppcm_gui.core.station import GripperState

SCENE_TOML = """
name = "contact-rows"
description = "wide radial port; a blade row beside the straight robot, a plate edge below its tip"
[engine]
casing_radius_mm = 220.0
hub_radius_mm = 0.0
hub_start_mm = 0.0
hub_end_mm = 0.0
[port]
axial_mm = 0.0
angle_deg = 0.0
tilt_deg = 0.0
diameter_mm = 60.0
[sim]
gravity_m_s2 = 9.81
[[stage]]
name = "ROW"
kind = "rotor"
axial_mm = 17.5
blade_count = 120
hub_radius_mm = 20.0
tip_radius_mm = 205.0
chord_mm = 20.0
stagger_deg = 40.0
thickness_mm = 1.0
[[stage]]
name = "FLOOR"
kind = "stator"
axial_mm = 0.0
blade_count = 1
hub_radius_mm = 30.0
tip_radius_mm = 50.0
chord_mm = 80.0
stagger_deg = 80.0
thickness_mm = 1.0
clocking_deg = 0.0
"""

MAX_DEPTH_MM = 0.3  # the stiff penalty (200 N/mm) sinks the tube F/k: 0.3 mm is 60 N on metal
RUN_S = 8.0  # the mode runs this long at most (virtual time)
GUARD_WATCH_S = 0.5  # guarded rows are watched this long after the guard first stops them
PERIOD_S = 0.002


@dataclass(frozen=True)
class Motion:
    """A mode's motion toward metal: setup commands (each sent once, then run for its seconds,
    clear of metal), then the command refreshed every 50 ms, and the object it meets."""

    command: cmd.Command
    meets: str  # stage name of the metal
    # what may trip when the guard is overridden; None: resting against the metal without a
    # stop is right too (the true tensions stay below the ceiling: the supervisor's check)
    limit: tuple[SafeStopCause | None, ...]
    setup: tuple[tuple[cmd.Command, float], ...] = ()


# pushing into the plate's edge: the ballscrew stalls against it (station fault) or the
# sections bend under the push until a tendon reaches the ceiling, whichever comes first
_PUSH_LIMITS = (SafeStopCause.STATION_FAULT, SafeStopCause.TENSION_CEILING)

CONTACT_MODES: dict[str, Motion] = {
    "bending": Motion(MODES["bending"], "ROW", (SafeStopCause.TENSION_CEILING,)),  # type: ignore[arg-type]
    # the distal bent away from the row (phi = 180 deg) first, then rotated round toward it
    "rotating": Motion(
        cmd.SetSectionVelocity(2, phi_dot=-0.6),
        "ROW",
        (SafeStopCause.TENSION_CEILING, None),  # the blocked rotation rests on the blade
        setup=(
            (
                cmd.GoToConfiguration(((0.0, 0.0, 38.0), (0.0, 0.0, 44.0), (0.004, math.pi, 78.0))),
                4.5,
            ),
        ),
    ),
    **{
        f"push_pull_{k}": Motion(MODES[f"push_pull_{k}"], "FLOOR", _PUSH_LIMITS)  # type: ignore[arg-type]
        for k in (1, 2, 3)
    },
}


@dataclass
class ContactOutcome:
    mode: str
    guarded: bool
    lowest_gap_mm: float = math.inf  # true clearance (plant) over the run
    max_depth_mm: float = 0.0
    max_tension_n: float = 0.0  # true tendon tension over the run
    touched: set[str] = field(default_factory=set)  # stage names (or "casing"/"hub") touched
    inside_margin: bool = False
    guard_stopped: bool = False
    cause: SafeStopCause | None = None
    detail: str = ""
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def row(self) -> str:
        who = "guard" if self.guarded else "override"
        stop = self.cause.value if self.cause else "-"
        touched = ", ".join(sorted(self.touched)) or "-"
        return (
            f"| {self.mode} | {who} | {self.lowest_gap_mm:.3f} | {self.max_depth_mm:.3f} | "
            f"{touched} | {self.max_tension_n:.1f} | {'yes' if self.guard_stopped else 'no'} | "
            f"{stop} | "
            f"{'ok' if self.ok else 'FAIL: ' + '; '.join(self.problems)} |"
        )


def _scene_file() -> str:
    fd, path = tempfile.mkstemp(suffix=".toml", prefix="ppcm-contact-rows-")
    with os.fdopen(fd, "w") as f:
        f.write(SCENE_TOML)
    return path


def run_contact_case(mode: str, *, guarded: bool, seed: int = 0) -> ContactOutcome:
    """One row; every check appends to ``ContactOutcome.problems``."""
    motion = CONTACT_MODES[mode]
    out = ContactOutcome(mode, guarded)
    path = _scene_file()
    try:
        config = load_config(
            use_user_file=False, overrides={"sim": {"scene": path}, "guard": {"engine_model": path}}
        )
        with Rig(config, seed, ballscrew_mm=_start_position(mode, config)) as rig:
            _run(rig, motion, out, guarded)
    finally:
        os.unlink(path)
    return out


def _drive(rig: Rig, command: cmd.Command, seconds: float, each_tick) -> bool:
    """Refresh ``command`` every 50 ms for ``seconds``; ``each_tick`` may end it (True)."""
    ticks = round(seconds / PERIOD_S)
    for i in range(ticks):
        if i % 25 == 0 and rig.worker.safe_stop is None:
            rig.worker.send(command)
        rig.step()
        if each_tick():
            return True
    return False


def _run(rig: Rig, motion: Motion, out: ContactOutcome, guarded: bool) -> None:
    worker, plant = rig.worker, rig.sim.plant
    margin = rig.config.guard.margin_mm
    if motion.setup:  # clear of metal; the guard would end a go-to (it sees no operator rate)
        worker.send(cmd.ClearanceOverride(True, "fault campaign: setup"))
    for command, seconds in motion.setup:
        worker.send(command)
        rig.run(seconds)
    worker.send(cmd.ClearanceOverride(not guarded, "fault campaign: deliberate touch"))
    if plant.sim_clearance().gap_mm < margin + 1.0:
        out.problems.append("setup ended near metal")
    since_stop = [0]
    stage_names = [s.name for s in plant.scene.stages]

    def watch() -> bool:
        near = plant.sim_clearance()
        out.lowest_gap_mm = min(out.lowest_gap_mm, near.gap_mm)
        out.inside_margin |= near.gap_mm < margin
        out.max_tension_n = max(out.max_tension_n, float(plant.sim_tensions().max()))
        for c in plant.sim_contacts():
            out.max_depth_mm = max(out.max_depth_mm, c.depth_mm)
            out.touched.add(stage_names[c.stage] if c.stage is not None else c.kind)
        if worker.safe_stop is not None:
            return True
        if guarded and worker.guard.scale == 0.0:
            out.guard_stopped = True
        if out.guard_stopped and out.inside_margin:  # the operator keeps pushing meanwhile
            since_stop[0] += 1
        return since_stop[0] * PERIOD_S >= GUARD_WATCH_S

    _drive(rig, motion.command, RUN_S, watch)
    stop = worker.safe_stop
    if stop is not None:
        out.cause, out.detail = stop.cause, stop.detail
    if guarded:
        _judge_guarded(out)
    else:
        _judge_override(out, motion, rig.config.control.tension_ceiling_n)
    if stop is not None:
        _judge_hold(out, rig, stop.t)


def _judge_guarded(out: ContactOutcome) -> None:
    if out.lowest_gap_mm <= 0.0 or out.touched:
        out.problems.append(f"penetrated: true gap {out.lowest_gap_mm:.3f} mm, {out.touched}")
    if not out.inside_margin:
        out.problems.append("never came inside the guard's margin: the row tests nothing")
    if not out.guard_stopped:
        out.problems.append("the guard never stopped the motion")
    if out.cause is not None:
        out.problems.append(f"safe stop {out.cause.value}: {out.detail}")


def _judge_override(out: ContactOutcome, motion: Motion, ceiling_n: float) -> None:
    if motion.meets not in out.touched:
        out.problems.append(f"no contact with {motion.meets} reported (touched {out.touched})")
    if out.max_depth_mm > MAX_DEPTH_MM:
        out.problems.append(f"sank {out.max_depth_mm:.3f} mm into the metal (> {MAX_DEPTH_MM})")
    if out.cause not in motion.limit:
        got = out.cause.value if out.cause else "no safe stop"
        want = " or ".join(c.value if c else "no stop" for c in motion.limit)
        out.problems.append(f"expected {want}, got {got} {out.detail}")
    if out.cause is None and out.max_tension_n > ceiling_n:
        out.problems.append(f"true tension {out.max_tension_n:.1f} N above the ceiling, no stop")


def _judge_hold(out: ContactOutcome, rig: Rig, t_stop: float) -> None:
    """After the latch: motors stopped, only all-closed commanded, every gripper closed."""
    rig.run(SETTLE_AFTER_STOP_S)
    plant = rig.sim.plant
    opened = [c for c in rig.gripper_commands_after(t_stop) if c != ALL_CLOSED]
    if opened:
        out.problems.append(f"gripper command {opened[0]} after the safe stop")
    states = plant.read_grippers()
    if any(s is not GripperState.CLOSED for s in states):
        out.problems.append(f"grippers not all closed after the stop: {states}")
    if np.any(plant._motor_vel != 0.0) or plant._ballscrew_vel != 0.0:
        out.problems.append("motors still moving after the safe stop")
