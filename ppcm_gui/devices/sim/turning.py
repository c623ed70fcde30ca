"""A simulated turning tool that really rotates the rotor stages of a simulated scene.

:class:`SpoolRotation` turns the blades of the spool's rotor stages about the engine axis by
rewriting ``scene.blades`` (one attribute swap, so a renderer thread sees old or new geometry,
never a mix within one array); stators, hub and casing stay. Ground-truth defect positions
(``scene.defects``) are those at spool angle 0; their texture moves with the blade.

Sign convention: tool position ``p`` (degrees, forward > 0) turns the rotors by ``-p`` about
``+X_E``, so at a fixed view the blades pass in increasing index order when turning forward:
the survey's blade number then equals the scene's blade index once blade 0 is the zero blade.

:class:`SimulatedTurningTool` integrates position on a clock the caller injects (simulated time
in tests and benchmarks, ``time.monotonic`` in the console); ``update()`` applies it.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

import numpy as np

from ppcm_gui.devices.sim.scene import BladeArrays, Scene
from ppcm_gui.devices.turning_tool import (
    MAX_RPM,
    Direction,
    ToolState,
    TurningToolError,
    check_rpm,
    index_degrees,
)


class SpoolRotation:
    """Sets the spool angle of a scene: its rotor stages turn, everything else stays."""

    def __init__(self, scene: Scene, stages: tuple[int, ...] | None = None) -> None:
        rotors = tuple(i for i, st in enumerate(scene.stages) if st.kind == "rotor")
        self.stages = rotors if stages is None else tuple(stages)
        for i in self.stages:
            if not 0 <= i < len(scene.stages) or scene.stages[i].kind != "rotor":
                raise ValueError(f"stage {i}: not a rotor stage of scene {scene.name!r}")
        self.scene = scene
        self._base = scene.blades
        self._mask = np.isin(self._base.stage, self.stages)
        self.angle_deg = 0.0

    def set_position(self, position_deg: float) -> None:
        """Tool position in degrees (forward > 0); rotors turn by ``-position_deg``."""
        a = -math.radians(position_deg)
        c, s = math.cos(a), math.sin(a)
        rot = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
        b, m = self._base, self._mask

        def turn(v: np.ndarray) -> np.ndarray:
            out = v.copy()
            out[m] = v[m] @ rot.T
            return out

        self.scene.blades = BladeArrays(
            stage=b.stage,
            index=b.index,
            center=turn(b.center),
            span_dir=turn(b.span_dir),
            chord_dir=turn(b.chord_dir),
            normal=turn(b.normal),
            half_span=b.half_span,
            half_chord=b.half_chord,
            half_thickness=b.half_thickness,
        )
        self.angle_deg = float(position_deg)

    def blade_at_angle(self, stage: int, view_angle_deg: float) -> float:
        """Ground truth: the (fractional) index of the blade of ``stage`` at engine angle
        ``view_angle_deg`` for the current position; integer values = a blade centred there."""
        st = self.scene.stages[stage]
        turned = self.angle_deg if stage in self.stages else 0.0
        pitch = 360.0 / st.blade_count
        return ((view_angle_deg - st.clocking_deg + turned) / pitch) % st.blade_count


class SimulatedTurningTool:
    """A :class:`~ppcm_gui.devices.turning_tool.TurningTool` that drives a :class:`SpoolRotation`.

    ``has_encoder`` chooses whether ``state().position_deg`` reports the position (some real tools
    have no encoder). The motion is exact: constant speed, instant start and stop.
    """

    def __init__(
        self,
        spool: SpoolRotation,
        *,
        clock: Callable[[], float] = time.monotonic,
        has_encoder: bool = True,
        rpm: float = 0.35,
        max_rpm: float = MAX_RPM,
    ) -> None:
        self.spool = spool
        self.description = f"simulated turning tool ({spool.scene.name})"
        self._clock = clock
        self._has_encoder = has_encoder
        self._max_rpm = float(max_rpm)  # above MAX_RPM only for the counting campaign
        self._lock = threading.Lock()
        self._connected = False
        self._running = False
        self._rpm = check_rpm(rpm)
        self._dir = Direction.FORWARD
        self._pos = spool.angle_deg
        self._t = clock()
        self._target: float | None = None  # index move end position

    # ----- TurningTool
    def connect(self) -> None:
        with self._lock:
            self._connected = True
            self._t = self._clock()

    def close(self) -> None:
        self.stop()
        with self._lock:
            self._connected = False

    def start(self) -> None:
        with self._lock:
            self._need()
            self._advance()
            self._target = None
            self._running = True

    def stop(self) -> None:
        with self._lock:
            self._advance()
            self._running = False
            self._target = None
        self.update()

    def set_speed(self, rpm: float) -> None:
        rpm = check_rpm(rpm) if rpm <= MAX_RPM or rpm > self._max_rpm else float(rpm)
        with self._lock:
            self._advance()
            self._rpm = rpm

    def set_direction(self, direction: Direction) -> None:
        with self._lock:
            self._advance()
            self._dir = Direction(direction)

    def turn_by(self, degrees: float) -> None:
        if not math.isfinite(degrees) or abs(degrees) > 3600.0:
            raise TurningToolError(f"turn by {degrees!r} deg: allowed finite, |deg| <= 3600")
        with self._lock:
            self._need()
            self._advance()
            self._target = self._pos + float(degrees)
            self._running = True

    def index(self, blades: int, blade_count: int) -> None:
        self.turn_by(index_degrees(blades, blade_count))

    def state(self) -> ToolState:
        self.update()
        with self._lock:
            return ToolState(
                connected=self._connected,
                running=self._running,
                rpm=self._rpm,
                direction=self._dir,
                position_deg=self._pos if self._has_encoder else None,
                indexing=self._target is not None,
            )

    # ----- simulation
    @property
    def true_position_deg(self) -> float:
        """Ground truth position (also when the tool has no encoder)."""
        with self._lock:
            self._advance()
            return self._pos

    def update(self) -> float:
        """Advance to the clock's time and turn the scene; returns the position in degrees."""
        with self._lock:
            self._advance()
            pos = self._pos
        if pos != self.spool.angle_deg:
            self.spool.set_position(pos)
        return pos

    def _need(self) -> None:
        if not self._connected:
            raise TurningToolError(f"{self.description}: not connected")

    def _advance(self) -> None:
        now = self._clock()
        dt, self._t = max(0.0, now - self._t), now
        if not self._running or dt == 0.0:
            return
        step = self._rpm * 6.0 * dt  # deg
        if self._target is None:
            self._pos += self._dir.sign * step
            return
        left = self._target - self._pos
        if abs(left) <= step:
            self._pos, self._running, self._target = self._target, False, None
        else:
            self._pos += math.copysign(step, left)


__all__ = ["SimulatedTurningTool", "SpoolRotation"]
