"""Named implementations imported only when first used, as python-can does for interfaces.

A registry maps a kind name to ``"module:attribute"``; :meth:`LazyRegistry.load` imports the
module then. So a caller can name a simulator, a camera kind or a joystick kind without
importing it (and without an import edge the architecture contracts would count: the control
process never imports the simulator unless a spec asks for it).
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any


class LazyRegistry:
    """Kind name -> ``"module:attribute"``, loaded on first use."""

    def __init__(self, what: str, entries: Mapping[str, str]) -> None:
        for name, target in entries.items():
            if target.count(":") != 1:
                raise ValueError(f"{what} {name!r}: target {target!r} is not 'module:attribute'")
        self._what = what
        self._entries = dict(entries)

    def names(self) -> tuple[str, ...]:
        return tuple(sorted(self._entries))

    def load(self, name: str) -> Any:
        """The registered attribute; an unknown name is refused with the allowed ones."""
        target = self._entries.get(name)
        if target is None:
            raise KeyError(f"{self._what} {name!r}: unknown, allowed: {', '.join(self.names())}")
        module, _, attribute = target.partition(":")
        return getattr(importlib.import_module(module), attribute)
