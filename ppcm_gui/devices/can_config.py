"""Which CAN adapter to open, and where that choice came from.

An adapter set up for other python-can tools (``CAN_INTERFACE``/``CAN_CHANNEL``/``CAN_BITRATE``/
``CAN_CONFIG``, or the ``[default]`` section of ``~/.canrc`` and python-can's other config files)
works here without repeating it. Precedence, first that names an interface wins:

1. the command line (``--interface``; ``--channel``/``--bitrate`` override any source),
2. the ``[can]`` table of the user's ppcm config file (the tool's own, explicit setting),
3. python-can's configuration, read with its own ``can.util`` loaders,
4. the built-in default: the embedded simulator.

The source is reported so the operator can see why a given adapter was opened.
``PPCM_PYTHON_CAN_CONFIG=0`` skips step 3 (the test suite sets it, so a workstation's own
``~/.canrc`` never sends the tests to real hardware).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can
import can.util

from ppcm_gui.devices.factory import BitrateError, StationOpenError

if TYPE_CHECKING:
    from ppcm_gui.core.config import CanConfig, Config

IGNORE_ENV = "PPCM_PYTHON_CAN_CONFIG"


@dataclass(frozen=True)
class CanChoice:
    interface: str
    channel: str
    bitrate: int
    source: str  # e.g. "command line", "python-can: ~/.canrc"

    @property
    def summary(self) -> str:
        return f"CAN {self.interface}:{self.channel} at {self.bitrate} bit/s, from {self.source}"


def python_can_source(path: str | os.PathLike[str] | None = None) -> tuple[dict[str, Any], str]:
    """python-can's own configuration (environment, then its files) and which source gave it.

    Returns ``({}, "")`` when python-can is not configured or ``PPCM_PYTHON_CAN_CONFIG=0``.
    ``path`` replaces the config-file search (tests); the environment is read as python-can
    reads it.
    """
    if os.environ.get(IGNORE_ENV, "1").strip() == "0":
        return {}, ""
    env = can.util.load_environment_config()
    if env.get("interface") or env.get("bustype"):
        names = ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG")
        shown = "/".join(n for n in names if os.environ.get(n))
        return env, f"python-can: environment {shown}"
    files = [str(path)] if path is not None else list(can.util.CONFIG_FILES)
    found: dict[str, Any] = {}
    where = ""
    for name in files:  # python-can reads them in order, later files replacing earlier values
        full = os.path.expanduser(name)
        if not os.path.isfile(full):
            continue
        cfg = can.util.load_file_config(full)
        if cfg.get("interface") or cfg.get("bustype"):
            found, where = {**found, **cfg}, name
        elif cfg:
            found = {**found, **cfg}
    if not where:
        return {}, ""
    return found, f"python-can: {where}"


def resolve_can(
    config: Config,
    interface: str | None = None,
    channel: str | None = None,
    bitrate: int | None = None,
    *,
    defaults: CanConfig | None = None,
    python_can_path: str | os.PathLike[str] | Path | None = None,
) -> CanChoice:
    """The adapter to open; raises :class:`StationOpenError` for a python-can config it refuses.

    ``defaults`` is the built-in ``CanConfig`` (read from the packaged defaults when None), to
    tell a user-file ``[can]`` table from the defaults.
    """
    if defaults is None:
        from ppcm_gui.core.config import load_config

        defaults = load_config(use_user_file=False).can
    own = config.can
    base: dict[str, Any]
    if interface:
        base = {"interface": interface}
        source = "command line"
        if own.interface == interface:
            base = {"interface": interface, "channel": own.channel, "bitrate": own.bitrate}
    elif own != defaults:
        base = {"interface": own.interface, "channel": own.channel, "bitrate": own.bitrate}
        source = "ppcm config [can]"
    else:
        raw, source = python_can_source(python_can_path)
        if raw:
            try:
                base = dict(can.util.load_config(config=raw))
            except (can.CanError, ValueError, TypeError) as exc:
                raise StationOpenError(
                    f"python-can configuration ({source}) refused: {exc}; fix it, or pass "
                    "--interface explicitly (virtual = the embedded simulator)"
                ) from exc
        else:
            base = {"interface": defaults.interface}
            source = "built-in default (embedded simulator)"
    iface = str(base["interface"])
    chan = channel or base.get("channel") or own.channel
    rate = bitrate or base.get("bitrate") or own.bitrate
    if (channel or bitrate) and source != "command line":
        source += " + command line"
    return CanChoice(iface, str(chan), _int(rate), source)


def _int(value: object) -> int:
    """The bitrate as an int (python-can's files give text); anything else is refused here."""
    if isinstance(value, int | str):
        try:
            return int(value)
        except ValueError:
            pass
    raise BitrateError(
        f"bitrate = {value!r}: not a whole number of bit/s; try --bitrate 1000000 "
        "(or the adapter's configured rate)"
    )
