"""Scripted runs: a TOML list of timed steps, validated whole before anything moves.

Example::

    [[step]]
    label = "a"                 # optional, recorded in the telemetry "phase" column
    section = "proximal"        # motion step: section + velocities + duration
    kappa_dot = 0.002           # 1/(mm s); phi_dot rad/s (or phi_dot_deg deg/s); s_dot mm/s
    duration_s = 4

    [[step]]
    wait_s = 1                  # hold still

    [[step]]
    grippers = "close_all"      # or [a, b, c, d] booleans

    [[step]]
    compensation = false        # optional compensation_mode = "group" | "per_tendon"

Other steps: ``straighten = true`` (with optional ``timeout_s``), ``calibrate = true`` (optional
``section_lengths_mm``, ``timeout_s``), ``params = { kp_mm_s_per_n = 0.8 }``. A bad script is
refused with its line number and the reason (:class:`ScriptError`). :class:`ScriptRunner` turns
steps into worker commands as time passes; it re-sends velocities so the dead-man never fires.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ppcm_gui.core import commands as cmd
from ppcm_gui.core.config import (
    COMPENSATION_MODES,
    SECTION_NAMES,
    Config,
    ConfigError,
    check_control_value,
)
from ppcm_gui.core.snapshot import CalibrationState, Snapshot

if TYPE_CHECKING:
    from ppcm_gui.control.worker import ControlWorker

RESEND_S = 0.05  # velocity refresh period, well inside commands.VELOCITY_TIMEOUT_S
_GRIPPER_WORDS = {"close_all": (True, True, True, True)}
_LENGTH_RANGE_MM = (1.0, 2000.0)  # any section length a config allows; a config narrows it
_LABEL_MAX = 200
_KINDS = ("section", "wait_s", "grippers", "compensation", "straighten", "calibrate", "params")
_ALLOWED = {
    "section": {
        "section",
        "kappa_dot",
        "phi_dot",
        "phi_dot_deg",
        "s_dot",
        "until_s_mm",
        "duration_s",
        "label",
    },
    "wait_s": {"wait_s", "label"},
    "grippers": {"grippers", "label"},
    "compensation": {"compensation", "compensation_mode", "label"},
    "straighten": {"straighten", "timeout_s", "label"},
    "calibrate": {"calibrate", "section_lengths_mm", "timeout_s", "label"},
    "params": {"params", "label"},
}


class ScriptError(ValueError):
    """A script that cannot run: ``line`` (1-based, None if unknown) and the reason."""

    def __init__(self, source: str, line: int | None, reason: str) -> None:
        where = f"{source}:{line}" if line else source
        super().__init__(f"{where}: {reason}")
        self.source, self.line, self.reason = source, line, reason


@dataclass(frozen=True)
class Step:
    """One validated step; ``kind`` names the action (one of _KINDS)."""

    kind: str
    label: str = ""
    duration_s: float = 0.0  # motion, wait; the timeout of straighten/calibrate
    section: int = 0
    kappa_dot: float = 0.0
    phi_dot: float = 0.0
    s_dot: float = 0.0
    until_s_mm: float | None = None  # push-pull: finish when the commanded s reaches this
    grippers: tuple[bool, bool, bool, bool] = (True, True, True, True)
    compensation: bool = True
    compensation_mode: str | None = None
    section_lengths_mm: tuple[float, float, float] | None = None
    params: dict[str, Any] = field(default_factory=dict)
    line: int | None = None


def load_script(path: str | Path, config: Config | None = None) -> list[Step]:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScriptError(str(path), None, f"cannot be read: {exc}") from exc
    return parse_script(text, str(path), config)


def parse_script(text: str, source: str = "<script>", config: Config | None = None) -> list[Step]:
    """Validate a whole script; raises ScriptError naming the line and the reason.

    Every number is checked for type, finiteness and range here, before anything moves. With
    ``config`` the calibration lengths must also lie in each section's [s_min, s_max] and the
    ``params`` changes must pass the config's cross-field rules.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        raise ScriptError(source, int(m.group(1)) if m else None, f"not valid TOML: {exc}") from exc
    unknown = sorted(set(data) - {"step"})
    if unknown:
        raise ScriptError(
            source,
            _key_line(text, None, unknown[0]),
            f"unknown top-level key {unknown[0]!r}; a script is a list of [[step]] tables",
        )
    raw = data.get("step")
    if not isinstance(raw, list) or not raw:
        raise ScriptError(source, None, "no [[step]] tables: nothing to run")
    return [_parse_step(text, source, i, s, config) for i, s in enumerate(raw)]


def _header_lines(text: str) -> list[int]:
    return [
        i + 1 for i, ln in enumerate(text.splitlines()) if re.match(r"\s*\[\[\s*step\s*\]\]", ln)
    ]


def _key_line(text: str, index: int | None, key: str) -> int | None:
    """Line of ``key`` inside the ``index``-th [[step]] block (or the header when not found)."""
    lines = text.splitlines()
    headers = _header_lines(text)
    if index is None:
        lo, hi = 0, headers[0] - 1 if headers else len(lines)
    else:
        if index >= len(headers):
            return None
        lo = headers[index]
        hi = headers[index + 1] - 1 if index + 1 < len(headers) else len(lines)
    pattern = re.compile(rf"\s*{re.escape(key)}\s*=")
    for i in range(lo, hi):
        if pattern.match(lines[i]):
            return i + 1
    return headers[index] if index is not None else None


def _parse_step(text: str, source: str, i: int, raw: Any, config: Config | None) -> Step:
    header = _key_line(text, i, "\0")

    def fail(key: str | None, reason: str) -> ScriptError:
        line = _key_line(text, i, key) if key else header
        return ScriptError(source, line, f"step {i + 1}: {reason}")

    if not isinstance(raw, dict):
        raise fail(None, "expected a table")
    kinds = [k for k in _KINDS if k in raw]
    if len(kinds) != 1:
        what = ", ".join(kinds) if kinds else "none"
        raise fail(
            kinds[1] if len(kinds) > 1 else None,
            f"exactly one action key expected ({', '.join(_KINDS)}), got {what}",
        )
    kind = kinds[0]
    extra = sorted(set(raw) - _ALLOWED[kind])
    if extra:
        raise fail(
            extra[0],
            f"key {extra[0]!r} does not belong to a {kind!r} step; allowed: "
            f"{', '.join(sorted(_ALLOWED[kind]))}",
        )

    def number(key: str, lo: float, hi: float, default: float | None = None) -> float:
        if key not in raw:
            if default is None:
                raise fail(None, f"{key} is required")
            return default
        v = raw[key]
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise fail(key, f"{key} = {v!r}: expected a number in [{lo:g}, {hi:g}]")
        if not lo <= v <= hi:
            raise fail(key, f"{key} = {v!r}: out of range, allowed [{lo:g}, {hi:g}]")
        return float(v)

    label = raw.get("label", "")
    if not isinstance(label, str) or len(label) > _LABEL_MAX:
        raise fail("label", f"label = {label!r:.80}: expected a string of at most {_LABEL_MAX}")
    line = header
    if kind == "section":
        name = raw["section"]
        if name not in SECTION_NAMES:
            raise fail(
                "section", f"section = {name!r}: allowed {', '.join(map(repr, SECTION_NAMES))}"
            )
        if "phi_dot" in raw and "phi_dot_deg" in raw:
            raise fail("phi_dot_deg", "give phi_dot or phi_dot_deg, not both")
        if "until_s_mm" in raw and not raw.get("s_dot"):
            raise fail("until_s_mm", "until_s_mm needs a non-zero s_dot (push or pull)")
        phi = number("phi_dot", -100.0, 100.0, 0.0)
        if "phi_dot_deg" in raw:
            phi = math.radians(number("phi_dot_deg", -3600.0, 3600.0))
        return Step(
            kind,
            label,
            duration_s=number("duration_s", 1e-3, 86400.0),
            section=SECTION_NAMES.index(name),
            kappa_dot=number("kappa_dot", -1.0, 1.0, 0.0),
            phi_dot=phi,
            s_dot=number("s_dot", -1000.0, 1000.0, 0.0),
            until_s_mm=number("until_s_mm", 1.0, 2000.0) if "until_s_mm" in raw else None,
            line=line,
        )
    if kind == "wait_s":
        return Step(kind, label, duration_s=number("wait_s", 0.0, 86400.0), line=line)
    if kind == "grippers":
        g = raw["grippers"]
        if isinstance(g, str) and g in _GRIPPER_WORDS:
            closed = _GRIPPER_WORDS[g]
        elif isinstance(g, list) and len(g) == 4 and all(isinstance(x, bool) for x in g):
            closed = tuple(g)
        else:
            raise fail(
                "grippers",
                f"grippers = {g!r}: allowed {', '.join(map(repr, _GRIPPER_WORDS))} or a list "
                "of 4 booleans [a, b, c, d] (true = closed)",
            )
        return Step(kind, label, grippers=closed, line=line)
    if kind == "compensation":
        on = raw["compensation"]
        if not isinstance(on, bool):
            raise fail("compensation", f"compensation = {on!r}: expected true or false")
        mode = raw.get("compensation_mode")
        if mode is not None and mode not in COMPENSATION_MODES:
            raise fail(
                "compensation_mode",
                f"compensation_mode = {mode!r}: allowed {', '.join(map(repr, COMPENSATION_MODES))}",
            )
        return Step(kind, label, compensation=on, compensation_mode=mode, line=line)
    if kind == "straighten":
        if raw["straighten"] is not True:
            raise fail("straighten", f"straighten = {raw['straighten']!r}: only true is meaningful")
        return Step(kind, label, duration_s=number("timeout_s", 0.1, 3600.0, 30.0), line=line)
    if kind == "calibrate":
        if raw["calibrate"] is not True:
            raise fail("calibrate", f"calibrate = {raw['calibrate']!r}: only true is meaningful")
        lengths = raw.get("section_lengths_mm")
        if lengths is not None:
            lengths = _section_lengths(lengths, config, lambda r: fail("section_lengths_mm", r))
        return Step(
            kind,
            label,
            duration_s=number("timeout_s", 1.0, 3600.0, 60.0),
            section_lengths_mm=lengths,
            line=line,
        )
    params = raw["params"]
    if not isinstance(params, dict) or not params:
        raise fail("params", f"params = {params!r}: expected a non-empty table of [control] keys")
    try:
        checked = {key: check_control_value(key, value) for key, value in params.items()}
        if config is not None:
            from ppcm_gui.control.params import with_control_changes

            with_control_changes(config, checked)
    except ConfigError as exc:
        raise fail("params", f"params: {exc}") from None
    return Step(kind, label, params=checked, line=line)


def _section_lengths(
    value: Any, config: Config | None, fail: Callable[[str], ScriptError]
) -> tuple[float, float, float]:
    """Three finite lengths, each in its section's range (the config's, or any config's)."""
    if not isinstance(value, list) or len(value) != 3:
        raise fail(f"section_lengths_mm = {value!r:.80}: expected 3 numbers")
    out = []
    for k, (x, name) in enumerate(zip(value, SECTION_NAMES, strict=True)):
        lo, hi = _LENGTH_RANGE_MM
        if config is not None:
            lo, hi = config.sections[k].s_min_mm, config.sections[k].s_max_mm
        if isinstance(x, bool) or not isinstance(x, int | float):
            raise fail(f"section_lengths_mm[{k}] ({name}) = {x!r}: expected a number")
        if not math.isfinite(x) or not lo <= x <= hi:
            raise fail(
                f"section_lengths_mm[{k}] ({name}) = {x!r}: out of range, allowed [{lo:g}, {hi:g}]"
            )
        out.append(float(x))
    return (out[0], out[1], out[2])


class ScriptRunner:
    """Feeds a worker the commands of a script as time passes (no threads, no clock)."""

    def __init__(self, steps: list[Step]) -> None:
        self.steps = list(steps)
        self.index = -1
        self._t_step = 0.0
        self._last_send = -math.inf
        self.done = False
        self.failure: str | None = None
        self._sent: dict[str, int] = {}  # command type name -> step that last sent it
        self._seen_seq = -1

    @property
    def label(self) -> str:
        if 0 <= self.index < len(self.steps):
            return self.steps[self.index].label
        return ""

    @property
    def duration_hint_s(self) -> float:
        """Sum of the timed steps (a lower bound of the run time)."""
        return sum(s.duration_s for s in self.steps if s.kind in ("section", "wait_s"))

    def update(self, now: float, snapshot: Snapshot | None) -> list[cmd.Command]:
        """Commands to send now; advances through the steps."""
        out: list[cmd.Command] = []
        if snapshot is not None:
            self.observe(snapshot)
        if self.done:
            return out
        if self.index < 0:
            self._enter(0, now, out)
        while not self.done:
            step = self.steps[self.index]
            finished = self._finished(step, now, snapshot)
            if finished:
                if step.kind == "section":
                    out.append(cmd.StopMotion())
                if self.index + 1 >= len(self.steps):
                    self.done = True
                    break
                self._enter(self.index + 1, now, out)
                continue
            if step.kind == "section" and now - self._last_send >= RESEND_S:
                out.append(self._velocity(step))
                self._last_send = now
            break
        return out

    def observe(self, snapshot: Snapshot) -> None:
        """Fail the run when the worker refused a command this script sent.

        The worker reports a refusal as a snapshot message ``"<Command> refused: why"``;
        without this check a refused step counted as done and the run ended "successfully".
        Pass every snapshot (the latest alone may skip the one carrying the message).
        """
        if snapshot.seq == self._seen_seq or self.failure is not None:
            return
        self._seen_seq = snapshot.seq
        for message in snapshot.messages:
            name, sep, why = message.partition(" refused: ")
            if sep and name in self._sent:
                step = self._sent[name]
                self.failure = f"step {step + 1} ({self.steps[step].kind}): {name} refused: {why}"
                self.done = True
                return

    def _enter(self, index: int, now: float, out: list[cmd.Command]) -> None:
        first = len(out)
        self._enter_step(index, now, out)
        for c in out[first:]:
            self._sent[type(c).__name__] = index

    def _enter_step(self, index: int, now: float, out: list[cmd.Command]) -> None:
        self.index = index
        self._t_step = now
        step = self.steps[index]
        if step.kind == "section":
            out.append(self._velocity(step))
            self._last_send = now
        elif step.kind == "grippers":
            out.append(cmd.SetGrippers(step.grippers))
        elif step.kind == "compensation":
            if step.compensation_mode is not None:
                out.append(cmd.UpdateControlParams({"compensation_mode": step.compensation_mode}))
            out.append(cmd.SetCompensation(step.compensation))
        elif step.kind == "straighten":
            out.append(cmd.Straighten())
        elif step.kind == "calibrate":
            out.append(cmd.StartCalibration(step.section_lengths_mm))
        elif step.kind == "params":
            out.append(cmd.UpdateControlParams(dict(step.params)))

    @staticmethod
    def _velocity(step: Step) -> cmd.SetSectionVelocity:
        return cmd.SetSectionVelocity(step.section, step.kappa_dot, step.phi_dot, step.s_dot)

    def _finished(self, step: Step, now: float, snap: Snapshot | None) -> bool:
        elapsed = now - self._t_step
        if step.kind == "section" and step.until_s_mm is not None:
            if snap is not None and snap.t > self._t_step:
                s = float(snap.commanded[step.section, 2])
                if (s - step.until_s_mm) * (1 if step.s_dot > 0 else -1) >= -0.05:
                    return True
            return self._timeout(
                step, elapsed, f"s of section {step.section} to {step.until_s_mm:g} mm"
            )
        if step.kind in ("section", "wait_s"):
            return elapsed >= step.duration_s - 1e-9
        if step.kind == "straighten":
            if (
                snap is not None
                and snap.t > self._t_step
                and float(snap.commanded[:, 0].max()) < 1e-9
            ):
                return True
            return self._timeout(step, elapsed, "straighten")
        if step.kind == "calibrate":
            if snap is not None and snap.t > self._t_step + 0.1:
                state = snap.calibration.state
                if state is CalibrationState.CALIBRATED:
                    return True
                if state in (CalibrationState.FAILED, CalibrationState.CANCELLED):
                    self.failure = f"calibration {state.value}: {snap.calibration.message}"
                    self.done = True
                    return False
            return self._timeout(step, elapsed, "calibrate")
        return True  # instantaneous steps

    def _timeout(self, step: Step, elapsed: float, what: str) -> bool:
        if elapsed >= step.duration_s:
            self.failure = f"step {self.index + 1} ({what}) timed out after {step.duration_s:g} s"
            self.done = True
        return False


def run_lockstep(
    worker: ControlWorker,
    steps: list[Step],
    advance: Callable[[float], None],
    *,
    dt: float | None = None,
    t0: float = 0.0,
    on_step: Callable[[float, ScriptRunner], None] | None = None,
    settle_s: float = 0.5,
) -> ScriptRunner:
    """Run a script with the worker's ``tick`` and a plant ``advance(dt)`` in lock-step.

    No threads and no wall clock: simulated time advances one control period per tick, so a
    run is as fast as the computation allows and fully deterministic. ``on_step(now, runner)``
    is called after every tick (e.g. to tag telemetry). Stops early on a safe stop.
    """
    period = dt if dt is not None else 1.0 / worker.config.control.rate_hz
    runner = ScriptRunner(steps)
    now = t0
    tail = settle_s
    while tail > 0:
        for c in runner.update(now, worker.latest_snapshot()):
            worker.send(c)
        worker.tick(now)
        advance(period)
        now += period
        if on_step is not None:
            on_step(now, runner)
        if worker.safe_stop is not None:
            runner.failure = runner.failure or (
                f"safe stop: {worker.safe_stop.cause.value}: {worker.safe_stop.detail}"
            )
            break
        if runner.done:
            tail -= period
    return runner
