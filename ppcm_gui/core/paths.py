"""Where the console keeps its files: the platform's own places, via platformdirs.

Linux follows the XDG base directories (``XDG_CONFIG_HOME`` and friends are honoured), Windows
uses ``%APPDATA%``/``%LOCALAPPDATA%``, macOS ``~/Library``. Inspection data (captures, sessions,
telemetry, video, reports) goes under ONE root the operator can choose: ``--captures`` for a run,
else the saved setting ``captures/dir`` (File > Inspection data folder…), else the platform's
user data directory. Nothing else in the package builds these paths by hand.
"""

from __future__ import annotations

from pathlib import Path

import platformdirs

APP = "ppcm-gui"
#: QSettings key of the inspection data root (the one setting; empty means the default).
DATA_ROOT_KEY = "captures/dir"


def config_dir() -> Path:
    """User configuration (``ppcm.toml``, input mappings): roaming on Windows."""
    return platformdirs.user_config_path(APP, appauthor=False, roaming=True)


def log_dir() -> Path:
    return platformdirs.user_log_path(APP, appauthor=False)


def cache_dir() -> Path:
    return platformdirs.user_cache_path(APP, appauthor=False)


def default_data_root() -> Path:
    """Default inspection data root: ``<user data dir>/inspections``."""
    return platformdirs.user_data_path(APP, appauthor=False) / "inspections"


#: Where captures went before the platform places (kept in use if it holds data).
LEGACY_DATA_ROOT = Path.home() / "ppcm-captures"


def data_root(cli: Path | None = None, saved: object = None) -> Path:
    """The inspection data root: the command line, else the saved setting, else the default.

    An existing ``~/ppcm-captures`` with data in it (the old default) stays the root until the
    operator chooses another, so no earlier session disappears from the console.
    """
    if cli is not None:
        return Path(cli).expanduser()
    text = str(saved or "").strip()
    if text:
        return Path(text).expanduser()
    try:
        if LEGACY_DATA_ROOT.is_dir() and any(LEGACY_DATA_ROOT.iterdir()):
            return LEGACY_DATA_ROOT
    except OSError:
        pass
    return default_data_root()
