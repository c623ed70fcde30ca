"""Teleoperation mapping: raw input states -> section velocity commands and button actions.

Mappings are TOML files (``resources/input/*.toml``, user overrides in
``<config dir>/ppcm-gui/input/``). Each axis role (bend, rotate, push_pull) has dead zone, expo
curve, scale and inversion; buttons select sections and trigger actions; an optional dead-man
button must be held for any motion. A bad mapping file is refused with its line and reason and
the built-in mappings stay in force.

Safety: no device, no dead-man, a disconnect or all axes in their dead zones each give zero
motion, sent as one :class:`StopMotion` the moment motion ends. While moving, the command is
re-sent on every update so the worker's dead-man timeout never fires during a held stick.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ppcm_gui.console.modes import (
    POLL_DT_S,
    CameraSteering,
    PathRecorder,
    PlatformMode,
    Retraction,
)
from ppcm_gui.control.kinematics import ManipulatorModel
from ppcm_gui.core.commands import (
    Command,
    EmergencyStop,
    SetConfigurationVelocity,
    SetSectionVelocity,
    StopMotion,
)
from ppcm_gui.core.config import ControlConfig
from ppcm_gui.core.resources import resources_dir
from ppcm_gui.devices.joystick import InputState

AXIS_ROLES = ("bend", "rotate", "push_pull")
BUTTON_ACTIONS = (
    "select_proximal",
    "select_middle",
    "select_distal",
    "capture",
    "straighten",
    "emergency_stop",
    "mode_next",
)
SECTION_OF_ACTION = {"select_proximal": 0, "select_middle": 1, "select_distal": 2}
#: Teleoperation modes, in ``mode_next`` order (see docs/teleoperation.md).
MODES = ("section", "camera", "platform", "retract")
ConfigurationProvider = Callable[[], "np.ndarray | None"]


class MappingError(ValueError):
    """A mapping file is invalid; ``line`` is 1-based or None when unknown."""

    def __init__(self, source: str, line: int | None, reason: str) -> None:
        where = f"{source}:{line}" if line else source
        super().__init__(f"{where}: {reason}")
        self.source, self.line, self.reason = source, line, reason


@dataclass(frozen=True, slots=True)
class AxisMapping:
    axis: int
    invert: bool = False
    dead_zone: float = 0.1
    expo: float = 0.0
    scale: float = 1.0

    def shape(self, raw: float) -> float:
        """Dead zone (rescaled so output starts at 0), expo blend, scale, inversion."""
        x = -raw if self.invert else raw
        mag = abs(x)
        if not math.isfinite(x) or mag <= self.dead_zone:
            return 0.0
        y = min(1.0, (mag - self.dead_zone) / (1.0 - self.dead_zone))
        y = (1.0 - self.expo) * y + self.expo * y**3
        return math.copysign(y * self.scale, x)


@dataclass(frozen=True, slots=True)
class Mapping:
    name: str
    match: tuple[str, ...]
    axes: dict[str, AxisMapping]
    buttons: dict[str, int]
    deadman_button: int | None
    source: str

    def matches(self, device_name: str) -> bool:
        low = device_name.lower()
        return any(m.lower() in low for m in self.match)


def _line_of(text: str, key: str, table: str | None = None) -> int | None:
    """1-based line where ``key`` is set (inside ``[table]`` when given)."""
    in_table = table is None
    for n, line in enumerate(text.splitlines(), 1):
        stripped = line.split("#", 1)[0].strip()
        header = re.fullmatch(r"\[\s*([^\]]+?)\s*\]", stripped)
        if header:
            in_table = table is None or header.group(1) == table
            if table is not None and header.group(1) == table and key == "":
                return n
            continue
        if in_table and re.match(rf"{re.escape(key)}\s*=", stripped):
            return n
    return None


def parse_mapping(text: str, source: str = "<mapping>") -> Mapping:
    """Validate a mapping file's text; raises :class:`MappingError` with line and reason."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        raise MappingError(
            source, int(m.group(1)) if m else None, f"not valid TOML: {exc}"
        ) from exc

    def fail(reason: str, key: str, table: str | None = None) -> MappingError:
        return MappingError(source, _line_of(text, key, table), reason)

    allowed_top = {"name", "match", "deadman_button", "axes", "buttons"}
    for key in data:
        if key not in allowed_top:
            raise fail(f"unknown key {key!r}; allowed: {', '.join(sorted(allowed_top))}", key)
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise fail("'name' must be a non-empty string", "name")
    match = data.get("match", [])
    if not isinstance(match, list) or not all(isinstance(m, str) for m in match):
        raise fail("'match' must be a list of strings", "match")
    deadman = data.get("deadman_button")
    if deadman is not None and (
        not isinstance(deadman, int) or isinstance(deadman, bool) or not 0 <= deadman < 64
    ):
        raise fail(
            f"deadman_button = {deadman!r}: expected a button index in [0, 63]", "deadman_button"
        )

    axes_raw = data.get("axes", {})
    if not isinstance(axes_raw, dict):
        raise fail("'axes' must be a table", "axes")
    axes: dict[str, AxisMapping] = {}
    for role, spec in axes_raw.items():
        table = f"axes.{role}"
        if role not in AXIS_ROLES:
            raise fail(f"unknown axis role {role!r}; allowed: {', '.join(AXIS_ROLES)}", "", table)
        if not isinstance(spec, dict):
            raise fail(f"[{table}] must be a table", role)
        axes[role] = _axis(spec, table, fail)

    buttons_raw = data.get("buttons", {})
    if not isinstance(buttons_raw, dict):
        raise fail("'buttons' must be a table", "buttons")
    buttons: dict[str, int] = {}
    for action, index in buttons_raw.items():
        if action not in BUTTON_ACTIONS:
            raise fail(
                f"unknown button action {action!r}; allowed: {', '.join(BUTTON_ACTIONS)}",
                action,
                "buttons",
            )
        if not isinstance(index, int) or isinstance(index, bool) or not 0 <= index < 64:
            raise fail(
                f"{action} = {index!r}: expected a button index in [0, 63]", action, "buttons"
            )
        if index == deadman:
            raise fail(f"{action} = {index}: that button is the dead-man button", action, "buttons")
        buttons[action] = index
    used: dict[int, str] = {}
    for role, ax in axes.items():
        if ax.axis in used:
            raise fail(
                f"axis {ax.axis} is mapped to both {used[ax.axis]} and {role}",
                "axis",
                f"axes.{role}",
            )
        used[ax.axis] = role
    return Mapping(name, tuple(match), axes, buttons, deadman, source)


def _axis(spec: dict, table: str, fail: Callable[..., MappingError]) -> AxisMapping:
    limits = {"dead_zone": (0.0, 0.9), "expo": (0.0, 1.0), "scale": (-1.0, 1.0)}
    for key in spec:
        if key not in ("axis", "invert", *limits):
            raise fail(
                f"unknown key {key!r} in [{table}]; allowed: axis, invert, dead_zone, expo, scale",
                key,
                table,
            )
    axis = spec.get("axis")
    if not isinstance(axis, int) or isinstance(axis, bool) or not 0 <= axis < 32:
        raise fail(f"axis = {axis!r}: expected an axis index in [0, 31]", "axis", table)
    invert = spec.get("invert", False)
    if not isinstance(invert, bool):
        raise fail(f"invert = {invert!r}: expected true or false", "invert", table)
    values = {}
    for key, (lo, hi) in limits.items():
        value = spec.get(key, AxisMapping.__dataclass_fields__[key].default)
        if isinstance(value, bool) or not isinstance(value, int | float) or not lo <= value <= hi:
            raise fail(f"{key} = {value!r}: out of range, allowed [{lo}, {hi}]", key, table)
        values[key] = float(value)
    return AxisMapping(axis=axis, invert=invert, **values)


def load_mapping(path: Path) -> Mapping:
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MappingError(str(path), None, f"cannot be read: {exc}") from exc
    return parse_mapping(text, str(path))


def user_mapping_dir() -> Path:
    from ppcm_gui.core.paths import config_dir

    return config_dir() / "input"


def load_mappings(user_dir: Path | None = None) -> tuple[dict[str, Mapping], list[str]]:
    """Built-in mappings by file stem, with valid user files of the same stem (or new ones)
    replacing them; returns the mappings and the errors of refused user files."""
    mappings = {p.stem: load_mapping(p) for p in sorted((resources_dir() / "input").glob("*.toml"))}
    errors: list[str] = []
    folder = user_mapping_dir() if user_dir is None else user_dir
    if folder.is_dir():
        for path in sorted(folder.glob("*.toml")):
            try:
                mappings[path.stem] = load_mapping(path)
            except MappingError as exc:
                errors.append(f"{exc} (built-in mapping kept)")
    return mappings, errors


def mapping_for(device_name: str, mappings: dict[str, Mapping]) -> Mapping:
    """The mapping whose ``match`` names the device; else the generic one (empty ``match``)."""
    for mapping in mappings.values():
        if mapping.match and mapping.matches(device_name):
            return mapping
    for mapping in mappings.values():
        if not mapping.match:
            return mapping
    raise LookupError("no generic mapping (one with match = []) is installed")


@dataclass(frozen=True, slots=True)
class TeleopOutput:
    """What the mapper made of one input state (for the status bar and tests)."""

    section: int
    velocity: tuple[float, float, float]  # kappa_dot [1/(mm s)], phi_dot [rad/s], s_dot [mm/s]
    moving: bool
    connected: bool
    deadman_held: bool
    actions: tuple[str, ...]  # button presses (rising edges) this update
    mode: str = "section"  # one of MODES
    cdot: tuple[tuple[float, float, float], ...] | None = None  # (3, 3) sent outside "section"


_ZERO = (0.0, 0.0, 0.0)


class TeleopMapper:
    """Turns input states into worker commands; call :meth:`update` from the poller thread.

    ``send`` must be thread-safe and non-blocking (the worker's ``send``). Section selection,
    mode changes and emergency stop are handled here; every action also goes to ``on_action``
    (the console's capture, straighten, mode display).

    Modes other than "section" need ``configuration_provider`` (the newest measured (3, 3)
    configuration, or None when there is none) and ``model``; without them only "section" is
    available. While driving in any mode but "retract", the measured configuration is recorded in
    :attr:`recorder`, which "retract" drives backwards with the push-pull axis pulled back.
    """

    def __init__(
        self,
        mappings: dict[str, Mapping],
        control: ControlConfig,
        send: Callable[[Command], None],
        *,
        on_action: Callable[[str], None] | None = None,
        configuration_provider: ConfigurationProvider | None = None,
        path_provider: ConfigurationProvider | None = None,
        model: ManipulatorModel | None = None,
        camera_sections: tuple[int, ...] = (2,),
        recorder: PathRecorder | None = None,
        dt: float = POLL_DT_S,
    ) -> None:
        self._mappings = mappings
        self._send = send
        self._on_action = on_action
        self._control = control
        self._limits = (
            control.kappa_rate_max_per_mm_s,
            math.radians(control.phi_rate_max_deg_s),
            control.s_rate_max_mm_s,
        )
        self.section = 2
        self._mapping: Mapping | None = None
        self._device = ""
        self._pressed: tuple[bool, ...] = ()
        self._moving = False
        self._provider = configuration_provider
        # Follow-the-leader records and retraces the *commanded* path when given one: it is what
        # the operator drove and it is free of load-cell noise (the measured curvature jitters
        # by more than a waypoint spacing, so a measured path can never be retraced exactly).
        self._path_provider = path_provider or configuration_provider
        self._mode = "section"
        self._recorder = recorder if recorder is not None else PathRecorder()
        self._camera: CameraSteering | None = None
        self._platform: PlatformMode | None = None
        self._retraction: Retraction | None = None
        self._dt = dt
        if model is not None and configuration_provider is not None:
            self._camera = CameraSteering(model, control, camera_sections, dt=dt)
            self._platform = PlatformMode(model, control, dt=dt)
        self.error: str | None = None  # last reason a mode gave no motion (provider, model)
        self.last = TeleopOutput(self.section, _ZERO, False, False, False, ())

    @property
    def mapping(self) -> Mapping | None:
        return self._mapping

    @property
    def mappings(self) -> dict[str, Mapping]:
        return dict(self._mappings)

    def set_mappings(self, mappings: dict[str, Mapping]) -> None:
        """Use new mappings (e.g. after the mapping editor saved one); stops motion first."""
        self._stop_if_moving()
        self._mappings = dict(mappings)
        self._mapping, self._device, self._pressed = None, "", ()

    # ------------------------------------------------------------------ modes
    @property
    def mode(self) -> str:
        return self._mode

    @property
    def available_modes(self) -> tuple[str, ...]:
        return MODES if self._camera is not None else ("section",)

    def set_mode(self, mode: str) -> None:
        """Switch mode (the console's toolbar); stops any motion first. ValueError if unknown."""
        if mode not in self.available_modes:
            allowed = ", ".join(repr(m) for m in self.available_modes)
            hint = "" if self._camera is not None else " (the others need a configuration provider)"
            raise ValueError(f"mode = {mode!r}: allowed {allowed}{hint}")
        if mode == self._mode:
            return
        self._stop_if_moving()
        self._mode = mode
        self._retraction = (
            Retraction(self._recorder, self._control, dt=self._dt) if mode == "retract" else None
        )

    def next_mode(self) -> str:
        modes = self.available_modes
        self.set_mode(modes[(modes.index(self._mode) + 1) % len(modes)])
        return self._mode

    @property
    def camera_sections(self) -> tuple[int, ...]:
        return self._camera.sections if self._camera is not None else ()

    @camera_sections.setter
    def camera_sections(self, sections: tuple[int, ...]) -> None:
        if self._camera is None:
            raise ValueError("camera mode needs a configuration provider and a model")
        self._camera.sections = sections

    @property
    def recorder(self) -> PathRecorder:
        return self._recorder

    @property
    def retraction_done(self) -> bool:
        """In "retract": the recorded path is used up (the robot is back at its start)."""
        return self._retraction is not None and self._retraction.done

    # ------------------------------------------------------------------ input
    def update(self, state: InputState) -> TeleopOutput:
        if not state.connected:
            self._mapping, self._device, self._pressed = None, "", ()
            self._stop_if_moving()
            self.last = TeleopOutput(self.section, _ZERO, False, False, False, (), self._mode, None)
            return self.last
        if state.device != self._device or self._mapping is None:
            self._device = state.device
            self._mapping = mapping_for(state.device, self._mappings)
            self._pressed = ()
        mapping = self._mapping
        actions = self._edges(mapping, state.buttons)
        for action in actions:
            self._act(action)
        deadman = True
        if mapping.deadman_button is not None and mapping.deadman_button < len(state.buttons):
            deadman = state.buttons[mapping.deadman_button]
        stick = [0.0, 0.0, 0.0]
        if deadman and "emergency_stop" not in actions:
            for i, role in enumerate(AXIS_ROLES):
                ax = mapping.axes.get(role)
                if ax is not None and ax.axis < len(state.axes):
                    stick[i] = ax.shape(state.axes[ax.axis])
        if self._mode == "section":
            self.last = self._section_update(stick, deadman, actions)
        else:
            self.last = self._mode_update(stick, deadman, actions)
        return self.last

    def _section_update(
        self, stick: list[float], deadman: bool, actions: tuple[str, ...]
    ) -> TeleopOutput:
        velocity = tuple(x * lim for x, lim in zip(stick, self._limits, strict=True))
        moving = any(v != 0.0 for v in velocity)
        if moving:
            kd, pd, sd = velocity
            self._send(SetSectionVelocity(self.section, kappa_dot=kd, phi_dot=pd, s_dot=sd))
            self._moving = True
            if self._provider is not None:
                self._record(self._configuration(self._path_provider))
        else:
            self._stop_if_moving()
        return TeleopOutput(self.section, velocity, moving, True, deadman, actions, "section")

    def _mode_update(
        self, stick: list[float], deadman: bool, actions: tuple[str, ...]
    ) -> TeleopOutput:
        bend, rotate, push_pull = stick
        asked = push_pull < 0.0 if self._mode == "retract" else any(stick)
        cdot = None
        if asked:
            retract = self._mode == "retract"
            C = self._configuration(self._path_provider if retract else self._provider)
            if C is not None:
                cdot = self._mode_velocity(C, bend, rotate, push_pull)
            if cdot is not None and np.any(cdot):
                self._send(SetConfigurationVelocity(_as_tuple(cdot)))
                self._moving = True
                if not retract:
                    self._record(self._configuration(self._path_provider))
            else:
                cdot = None
        if cdot is None:
            self._stop_if_moving()
        return TeleopOutput(
            self.section,
            _ZERO,
            cdot is not None,
            True,
            deadman,
            actions,
            self._mode,
            _as_tuple(cdot) if cdot is not None else None,
        )

    def _mode_velocity(
        self, C: np.ndarray, bend: float, rotate: float, push_pull: float
    ) -> np.ndarray | None:
        """The mode's (3, 3) velocity; None (no motion, ``error`` set) if the model refuses C."""
        try:
            if self._mode == "camera":
                assert self._camera is not None
                return self._camera.velocity(C, up=bend, right=rotate)
            if self._mode == "platform":
                assert self._platform is not None
                return self._platform.velocity(C, right=rotate, up=bend, forward=push_pull)
            assert self._retraction is not None
            return self._retraction.velocity(C, speed=-push_pull)
        except ValueError as exc:
            self.error = f"{self._mode} mode: {exc}"
            return None

    def _configuration(self, provider: ConfigurationProvider | None = None) -> np.ndarray | None:
        """The provider's configuration, or None (with ``error``) if it has none or fails."""
        provider = provider or self._provider
        assert provider is not None
        try:
            C = provider()
        except Exception as exc:  # the console's provider must never kill the input thread
            self.error = f"configuration provider failed: {exc}"
            return None
        if C is None:
            self.error = "no measured configuration"
            return None
        return np.asarray(C, dtype=float)

    def _record(self, C: np.ndarray | None) -> None:
        if C is None:
            return
        try:
            self._recorder.add(C)
        except ValueError as exc:
            self.error = f"path recorder: {exc}"

    # ------------------------------------------------------------------ buttons
    def _edges(self, mapping: Mapping, buttons: tuple[bool, ...]) -> tuple[str, ...]:
        prev = self._pressed
        self._pressed = buttons
        out = []
        for action, index in mapping.buttons.items():
            now = index < len(buttons) and buttons[index]
            before = index < len(prev) and prev[index]
            if now and not before:
                out.append(action)
        return tuple(out)

    def _act(self, action: str) -> None:
        if action == "emergency_stop":
            self._send(EmergencyStop("joystick emergency stop"))
            self._moving = False
        elif action in SECTION_OF_ACTION and SECTION_OF_ACTION[action] != self.section:
            self._stop_if_moving()
            self.section = SECTION_OF_ACTION[action]
        elif action == "mode_next":
            self.next_mode()
        if self._on_action is not None:
            self._on_action(action)

    def _stop_if_moving(self) -> None:
        if self._moving:
            self._send(StopMotion())
            self._moving = False


def _as_tuple(cdot: np.ndarray) -> tuple[tuple[float, float, float], ...]:
    return tuple((float(r[0]), float(r[1]), float(r[2])) for r in cdot)


# ----------------------------------------------------------------------------- mapping editing


class InputCapture:
    """Detect which axis or button the operator moves, relative to a rest reading.

    An axis counts when it leaves its rest value by more than ``threshold`` (so a stick that
    rests off-centre, or a trigger resting at -1, is not mistaken for a deflection); a button
    when it goes from released to pressed. The largest axis deflection wins; buttons win ties.
    """

    def __init__(self, rest: InputState, threshold: float = 0.5) -> None:
        if not rest.connected:
            raise ValueError("no input device connected: nothing to capture")
        self.rest = rest
        self.threshold = threshold

    def detect(self, state: InputState) -> tuple[str, int, bool] | None:
        """("button", index, False), ("axis", index, inverted) or None; inverted when the
        deflection is negative (stick up on most pads), so "moving it" sets the direction."""
        if not state.connected or state.device != self.rest.device:
            return None
        for i, pressed in enumerate(state.buttons):
            before = i < len(self.rest.buttons) and self.rest.buttons[i]
            if pressed and not before:
                return ("button", i, False)
        best, best_delta = None, self.threshold
        for i, value in enumerate(state.axes):
            rest = self.rest.axes[i] if i < len(self.rest.axes) else 0.0
            delta = value - rest
            if abs(delta) > best_delta:
                best, best_delta = ("axis", i, delta < 0), abs(delta)
        return best


def mapping_to_toml(mapping: Mapping) -> str:
    """TOML text of a mapping (round-trips through :func:`parse_mapping`)."""

    def q(text: str) -> str:
        out = []
        for ch in text:
            if ch in '"\\':
                out.append("\\" + ch)
            elif ord(ch) < 0x20 or ord(ch) == 0x7F:
                out.append(f"\\u{ord(ch):04x}")  # TOML forbids raw control characters
            else:
                out.append(ch)
        return '"' + "".join(out) + '"'

    lines = [f"name = {q(mapping.name)}", f"match = [{', '.join(q(m) for m in mapping.match)}]"]
    if mapping.deadman_button is not None:
        lines.append(f"deadman_button = {mapping.deadman_button}")
    for role in AXIS_ROLES:
        ax = mapping.axes.get(role)
        if ax is None:
            continue
        lines += [
            "",
            f"[axes.{role}]",
            f"axis = {ax.axis}",
            f"invert = {'true' if ax.invert else 'false'}",
            f"dead_zone = {ax.dead_zone!r}",
            f"expo = {ax.expo!r}",
            f"scale = {ax.scale!r}",
        ]
    lines += ["", "[buttons]"]
    lines += [f"{action} = {index}" for action, index in mapping.buttons.items()]
    return "\n".join(lines) + "\n"
