"""Live ``[control]`` parameter changes, validated exactly like a config file."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from ppcm_gui.core.config import Config, ConfigError, config_from_dict


def config_to_dict(config: Config) -> dict[str, Any]:
    """The nested dict ``config_from_dict`` accepts (tuples as lists, derived names dropped)."""

    def conv(value: Any) -> Any:
        if dataclasses.is_dataclass(value):
            return {
                f.name: conv(getattr(value, f.name))
                for f in dataclasses.fields(value)
                if f.name != "name"
            }
        if isinstance(value, tuple):
            return [conv(v) for v in value]
        return value

    result: dict[str, Any] = conv(config)
    return result


def with_control_changes(config: Config, changes: Mapping[str, Any]) -> Config:
    """``config`` with some ``[control]`` keys changed, validated like a config file.

    Raises :class:`ConfigError` naming the key, value and allowed range; nothing is applied then.
    """
    data = config_to_dict(config)
    unknown = sorted(set(changes) - set(data["control"]))
    if unknown:
        raise ConfigError(
            f"control.{unknown[0]}: unknown key (value {changes[unknown[0]]!r}); "
            f"allowed keys: {', '.join(sorted(data['control']))}"
        )
    data["control"].update(changes)
    return config_from_dict(data)
