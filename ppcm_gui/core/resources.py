"""Locate files under ``resources/`` in an installed wheel or a source checkout.

The wheel ships ``resources/`` as ``ppcm_gui/_resources`` (see ``pyproject.toml``); a source or
editable checkout keeps it at the repository root. Both are found the same way.
"""

from __future__ import annotations

from importlib import resources as _ir
from pathlib import Path

_PACKAGED = "_resources"


def resources_dir() -> Path:
    """The directory holding ``ppcm.toml``, ``ppcm.dbc``, scenes and icons."""
    packaged = Path(str(_ir.files("ppcm_gui") / _PACKAGED))
    if (packaged / "ppcm.toml").is_file():
        return packaged
    checkout = Path(__file__).resolve().parents[2] / "resources"
    if (checkout / "ppcm.toml").is_file():
        return checkout
    raise FileNotFoundError(
        f"ppcm-gui resources not found (looked in {packaged} and {checkout}); reinstall the package"
    )


def resource_path(*parts: str) -> Path:
    """Path of one resource file, e.g. ``resource_path("scenes", "compressor.toml")``."""
    path = resources_dir().joinpath(*parts)
    if not path.exists():
        raise FileNotFoundError(f"resource {'/'.join(parts)} not found in {resources_dir()}")
    return path
