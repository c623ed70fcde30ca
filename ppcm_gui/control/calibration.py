"""Power-up calibration by constant-force control on every tendon (paper section IV).

With every gripper open the backbones slide freely; each tendon is first relaxed, then wound in
by a PI loop on its tension until all nine sit at F_ref for ``steady_time_s`` while the operator
guides the backbone straight by hand. The motor positions at that steady state define the
straight, shortest posture. Pure logic: time comes in as an argument, the result's wall-clock
stamp from an injected clock, so it is tested without threads.
"""

from __future__ import annotations

import enum
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ppcm_gui.core.atomic import write_atomic
from ppcm_gui.core.config import SECTION_NAMES, ControlConfig, SectionsConfig
from ppcm_gui.core.snapshot import CalibrationState
from ppcm_gui.core.station import N_TENDONS

FILE_FORMAT = "ppcm-calibration"
FILE_VERSION = 1
ALL_OPEN = (False, False, False, False)
_ZEROS = np.zeros(N_TENDONS)
_ZEROS.setflags(write=False)


class CalibrationFileError(ValueError):
    """A stored calibration is unreadable, malformed or out of range."""


def _readonly(values: Any, n: int, key: str) -> np.ndarray:
    arr = np.array(values, dtype=float)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise CalibrationFileError(f"{key} = {values!r}: expected {n} finite numbers")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class CalibrationResult:
    """The steady state the calibration ended in: defines the straight, shortest posture."""

    timestamp: float  # time.time() when stored
    section_lengths_mm: tuple[float, float, float]
    tendon_positions_mm: np.ndarray  # (9,) motor positions at the steady state
    tensions_n: np.ndarray  # (9,) tensions at the steady state

    def __post_init__(self) -> None:
        if not (isinstance(self.timestamp, int | float) and math.isfinite(self.timestamp)):
            raise CalibrationFileError(f"timestamp = {self.timestamp!r}: expected a finite time")
        lengths = _readonly(self.section_lengths_mm, 3, "section_lengths_mm")
        object.__setattr__(self, "section_lengths_mm", tuple(float(x) for x in lengths))
        positions = _readonly(self.tendon_positions_mm, N_TENDONS, "tendon_positions_mm")
        object.__setattr__(self, "tendon_positions_mm", positions)
        object.__setattr__(self, "tensions_n", _readonly(self.tensions_n, N_TENDONS, "tensions_n"))

    def to_json(self) -> str:
        return json.dumps(
            {
                "format": FILE_FORMAT,
                "version": FILE_VERSION,
                "timestamp": self.timestamp,
                "section_lengths_mm": list(self.section_lengths_mm),
                "tendon_positions_mm": self.tendon_positions_mm.tolist(),
                "tensions_n": self.tensions_n.tolist(),
            },
            indent=2,
        )

    @classmethod
    def from_json(cls, text: str) -> CalibrationResult:
        """Parse and validate; every problem is a :class:`CalibrationFileError` naming the key."""
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise CalibrationFileError(f"calibration: not valid JSON: {exc}") from exc
        if not isinstance(data, dict):
            raise CalibrationFileError(f"calibration: expected a JSON object, got {data!r:.60}")
        if data.get("format") != FILE_FORMAT:
            raise CalibrationFileError(
                f"format = {data.get('format')!r}: not a calibration file, expected {FILE_FORMAT!r}"
            )
        if data.get("version") != FILE_VERSION:
            raise CalibrationFileError(
                f"version = {data.get('version')!r}: unsupported, allowed {FILE_VERSION}"
            )
        keys = ("timestamp", "section_lengths_mm", "tendon_positions_mm", "tensions_n")
        for key in keys:
            if key not in data:
                raise CalibrationFileError(f"{key}: missing in calibration")
        unknown = sorted(set(data) - {"format", "version", *keys})
        if unknown:
            raise CalibrationFileError(f"{unknown[0]}: unknown key in calibration")
        ts = data["timestamp"]
        if isinstance(ts, bool) or not isinstance(ts, int | float):
            raise CalibrationFileError(f"timestamp = {ts!r}: expected a finite time")
        for key in keys[1:]:
            values = data[key]
            if not isinstance(values, list) or not all(
                isinstance(v, int | float) and not isinstance(v, bool) for v in values
            ):
                raise CalibrationFileError(f"{key} = {values!r:.80}: expected a list of numbers")
        return cls(
            timestamp=float(ts),
            section_lengths_mm=tuple(data["section_lengths_mm"]),
            tendon_positions_mm=np.array(data["tendon_positions_mm"], dtype=float),
            tensions_n=np.array(data["tensions_n"], dtype=float),
        )


def save_result(result: CalibrationResult, path: Path | str) -> None:
    """Write atomically (temp file in the same directory + os.replace): never a half file."""
    write_atomic(Path(path), result.to_json().encode("utf-8"))


def load_result(path: Path | str, sections: SectionsConfig | None = None) -> CalibrationResult:
    """Read and validate a stored result; with ``sections``, lengths must be in their ranges."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise CalibrationFileError(f"{path}: cannot be read: {exc}") from exc
    try:
        result = CalibrationResult.from_json(text)
        if sections is not None:
            check_lengths(result.section_lengths_mm, sections)
    except ValueError as exc:
        raise CalibrationFileError(f"{path}: {exc}") from exc
    return result


def _s_min(sections: SectionsConfig) -> tuple[float, float, float]:
    return (sections.proximal.s_min_mm, sections.middle.s_min_mm, sections.distal.s_min_mm)


def check_lengths(lengths: Any, sections: SectionsConfig) -> tuple[float, float, float]:
    """Validate measured section lengths against each section's [s_min, s_max]."""
    try:
        values = tuple(float(x) for x in lengths)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"section_lengths_mm = {lengths!r}: expected 3 numbers") from exc
    if len(values) != 3:
        raise ValueError(f"section_lengths_mm = {lengths!r}: expected 3 numbers")
    for name, sec, x in zip(SECTION_NAMES, sections, values, strict=True):
        if not (math.isfinite(x) and sec.s_min_mm <= x <= sec.s_max_mm):
            raise ValueError(
                f"section_lengths_mm ({name}) = {x!r}: out of range, allowed "
                f"[{sec.s_min_mm:g}, {sec.s_max_mm:g}]"
            )
    return values[0], values[1], values[2]


@dataclass(frozen=True, slots=True)
class CalibrationOutput:
    tendon_velocity_mm_s: np.ndarray  # (9,) read-only; zeros when not running
    gripper_cmd: tuple[bool, bool, bool, bool] | None  # all open while running, else None
    state: CalibrationState
    progress: float  # 0..1
    message: str


class _Phase(enum.Enum):
    RELAX = "relax"  # pay out every taut tendon until all are slack
    TENSION = "tension"  # PI on tension toward F_ref until steady


def _tendons(indices: np.ndarray, values: np.ndarray | None = None) -> str:
    if values is None:
        return ", ".join(str(int(i) + 1) for i in indices)
    return ", ".join(f"{int(i) + 1} ({values[i]:.2f} N)" for i in indices)


class Calibration:
    """The constant-force calibration state machine; :meth:`step` once per control tick."""

    def __init__(
        self,
        control: ControlConfig,
        sections: SectionsConfig,
        *,
        timeout_s: float = 30.0,
        steady_time_s: float = 1.0,
        tolerance_n: float = 0.3,
        speed_limit_mm_s: float = 5.0,
        broken_wind_mm: float = 20.0,
        clock: Callable[[], float] = time.time,
    ) -> None:
        for key, value in (
            ("timeout_s", timeout_s),
            ("steady_time_s", steady_time_s),
            ("tolerance_n", tolerance_n),
            ("speed_limit_mm_s", speed_limit_mm_s),
            ("broken_wind_mm", broken_wind_mm),
        ):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{key} = {value!r}: out of range, allowed > 0")
        if steady_time_s >= timeout_s:
            raise ValueError(
                f"steady_time_s = {steady_time_s!r}: out of range, allowed < timeout_s = "
                f"{timeout_s!r}"
            )
        if control.tension_ref_n - tolerance_n <= control.slack_threshold_n:
            raise ValueError(
                f"tolerance_n = {tolerance_n!r}: out of range, allowed < "
                f"{control.tension_ref_n - control.slack_threshold_n:g} (tension_ref_n minus "
                "slack_threshold_n), or a slack tendon would count as calibrated"
            )
        self._c = control
        self._sections = sections
        self.timeout_s = float(timeout_s)
        self.steady_time_s = float(steady_time_s)
        self.tolerance_n = float(tolerance_n)
        self.speed_limit_mm_s = float(speed_limit_mm_s)
        self.broken_wind_mm = float(broken_wind_mm)
        self._clock = clock
        self._state = CalibrationState.UNCALIBRATED
        self._progress = 0.0
        self._message = "not calibrated since power-up"
        self._result: CalibrationResult | None = None
        self._lengths = _s_min(sections)
        self._t_last: float | None = None
        self._reset(0.0)

    # --- operator side ---------------------------------------------------------------------
    def start(
        self, now: float, section_lengths_mm: tuple[float, float, float] | None = None
    ) -> None:
        """(Re)start; ``section_lengths_mm`` measured by the operator, default s_min of each."""
        if section_lengths_mm is None:
            self._lengths = _s_min(self._sections)
        else:
            self._lengths = check_lengths(section_lengths_mm, self._sections)
        self._reset(now)
        self._state = CalibrationState.RUNNING
        self._progress = 0.0
        self._message = "opening grippers, relaxing tendons"

    def cancel(self) -> None:
        """Stop at once (tendons stop where they are); a stored earlier result is kept."""
        if self._state is CalibrationState.RUNNING:
            self._state = CalibrationState.CANCELLED
            self._message = "calibration cancelled by the operator"

    @property
    def state(self) -> CalibrationState:
        return self._state

    @property
    def progress(self) -> float:
        return self._progress

    @property
    def message(self) -> str:
        return self._message

    @property
    def result(self) -> CalibrationResult | None:
        """The last successful result (a later failed run does not erase it)."""
        return self._result

    # --- control tick ----------------------------------------------------------------------
    def step(
        self, now: float, tensions_n: np.ndarray, tendon_positions_mm: np.ndarray
    ) -> CalibrationOutput:
        if self._state is not CalibrationState.RUNNING:
            return self._output(_ZEROS)
        tension = np.asarray(tensions_n, dtype=float)
        position = np.asarray(tendon_positions_mm, dtype=float)
        if tension.shape != (N_TENDONS,) or position.shape != (N_TENDONS,):
            raise ValueError(
                f"tensions_n shape {tension.shape}, tendon_positions_mm shape {position.shape}: "
                f"expected ({N_TENDONS},) each"
            )
        bad = np.flatnonzero(~(np.isfinite(tension) & np.isfinite(position)))
        if bad.size:
            i = bad[0]
            return self._fail(
                f"tendon {i + 1}: tension {float(tension[i])!r} N / position "
                f"{float(position[i])!r} mm not finite"
            )
        high = np.flatnonzero(tension > self._c.tension_ceiling_n)
        if high.size:
            return self._fail(
                f"tendons {_tendons(high, tension)} above tension_ceiling_n "
                f"{self._c.tension_ceiling_n:g} N"
            )
        dt = 0.0 if self._t_last is None else min(max(now - self._t_last, 0.0), 0.1)
        self._t_last = now
        if now - self._t_start > self.timeout_s:
            return self._fail(self._timeout_reason(tension))
        if self._phase is _Phase.RELAX:
            velocity = self._relax(tension, position)
        else:
            velocity = self._tension(now, dt, tension, position)
        if self._state is not CalibrationState.RUNNING:
            return self._output(_ZEROS)
        velocity.setflags(write=False)
        return self._output(velocity)

    # --- internals -------------------------------------------------------------------------
    def _reset(self, now: float) -> None:
        self._phase = _Phase.RELAX
        self._t_start = now
        self._t_last = None
        self._steady_since: float | None = None
        self._relax_from: np.ndarray | None = None
        self._wind_from: np.ndarray | None = None
        self._integral = np.zeros(N_TENDONS)

    def _output(self, velocity: np.ndarray) -> CalibrationOutput:
        running = self._state is CalibrationState.RUNNING
        return CalibrationOutput(
            tendon_velocity_mm_s=velocity,
            gripper_cmd=ALL_OPEN if running else None,
            state=self._state,
            progress=self._progress,
            message=self._message,
        )

    def _fail(self, reason: str) -> CalibrationOutput:
        self._state = CalibrationState.FAILED
        self._message = f"calibration failed: {reason}"
        return self._output(_ZEROS)

    def _relax(self, tension: np.ndarray, position: np.ndarray) -> np.ndarray:
        """Pay every taut tendon out so the backbone starts from a relaxed, unloaded state."""
        if self._relax_from is None:
            self._relax_from = position.copy()
        taut = tension > self._c.slack_threshold_n
        paid = position - self._relax_from
        stuck = np.flatnonzero(taut & (paid > self.broken_wind_mm))
        if stuck.size:
            self._fail(
                f"tendons {_tendons(stuck, tension)} still taut after paying out "
                f"{self.broken_wind_mm:g} mm: jammed tendon or stuck load cell"
            )
            return _ZEROS
        n_taut = int(np.count_nonzero(taut))
        self._progress = 0.1 * (1.0 - n_taut / N_TENDONS)
        if n_taut == 0:
            self._phase = _Phase.TENSION
            self._wind_from = position.copy()
            self._message = "tensioning tendons to F_ref"
            return np.zeros(N_TENDONS)
        self._message = f"relaxing tendons {_tendons(np.flatnonzero(taut))}"
        return np.where(taut, self.speed_limit_mm_s, 0.0)

    def _tension(
        self, now: float, dt: float, tension: np.ndarray, position: np.ndarray
    ) -> np.ndarray:
        """PI on tension error -> tendon velocity: too high pays out (+), too low winds in (-)."""
        c = self._c
        assert self._wind_from is not None
        error = tension - c.tension_ref_n
        slack = tension < c.slack_threshold_n
        wound = self._wind_from - position
        broken = np.flatnonzero(slack & (wound > self.broken_wind_mm))
        if broken.size:
            self._fail(
                f"tendons {_tendons(broken, tension)} still slack after winding in "
                f"{self.broken_wind_mm:g} mm: broken or unhooked"
            )
            return _ZEROS
        # Integrate only on an engaged tendon: winding in the slack must not wind up the PI.
        self._integral += np.where(slack, 0.0, error * dt)
        if c.ki_mm_s_per_n_s > 0:
            bound = c.integral_limit_mm_s / c.ki_mm_s_per_n_s
            np.minimum(self._integral, bound, out=self._integral)  # np.clip is 3x slower here
            np.maximum(self._integral, -bound, out=self._integral)
        velocity = c.kp_mm_s_per_n * error + c.ki_mm_s_per_n_s * self._integral
        np.minimum(velocity, self.speed_limit_mm_s, out=velocity)
        np.maximum(velocity, -self.speed_limit_mm_s, out=velocity)

        inside = np.abs(error) <= self.tolerance_n
        n_in = int(np.count_nonzero(inside))
        if n_in == N_TENDONS:
            if self._steady_since is None:
                self._steady_since = now
            held = now - self._steady_since
            if held >= self.steady_time_s:
                self._finish(tension, position)
                return _ZEROS
        else:
            self._steady_since = None
            held = 0.0
        self._progress = 0.1 + 0.6 * n_in / N_TENDONS + 0.3 * held / self.steady_time_s
        self._message = (
            f"tensioning: {n_in}/{N_TENDONS} tendons at {c.tension_ref_n:g} N "
            f"± {self.tolerance_n:g} N, steady {held:.1f}/{self.steady_time_s:g} s"
        )
        return velocity

    def _finish(self, tension: np.ndarray, position: np.ndarray) -> None:
        self._result = CalibrationResult(
            timestamp=float(self._clock()),
            section_lengths_mm=self._lengths,
            tendon_positions_mm=position.copy(),
            tensions_n=tension.copy(),
        )
        self._state = CalibrationState.CALIBRATED
        self._progress = 1.0
        self._message = (
            f"calibrated: all tendons at {self._c.tension_ref_n:g} N ± {self.tolerance_n:g} N "
            f"for {self.steady_time_s:g} s"
        )

    def _timeout_reason(self, tension: np.ndarray) -> str:
        error = np.abs(tension - self._c.tension_ref_n)
        outside = np.flatnonzero(error > self.tolerance_n)
        head = f"timed out after {self.timeout_s:g} s"
        if self._phase is _Phase.RELAX:
            taut = np.flatnonzero(tension > self._c.slack_threshold_n)
            return f"{head} relaxing: tendons {_tendons(taut, tension)} never went slack"
        if outside.size:
            return (
                f"{head}: tendons {_tendons(outside, tension)} never reached "
                f"F_ref = {self._c.tension_ref_n:g} N ± {self.tolerance_n:g} N"
            )
        return (
            f"{head}: tensions did not stay within ± {self.tolerance_n:g} N of F_ref for "
            f"{self.steady_time_s:g} s"
        )
