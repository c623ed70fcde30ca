"""The console's log: a rotating, timestamped file in the platform log directory.

What an investigation after an incident needs is in it: every safe stop, fault, command
refusal, connect and disconnect (the ``ppcm_gui`` loggers write them), and python-can's own
warnings, which would otherwise land on stderr as stray lines. Only the console's own warnings
and errors also go to stderr, one line each.
"""

from __future__ import annotations

import logging
import logging.handlers
import sys
from pathlib import Path

from ppcm_gui.core import paths

LOG_NAME = "ppcm-gui.log"
MAX_BYTES = 2_000_000
BACKUPS = 5
FORMAT = "%(asctime)s.%(msecs)03d %(levelname)-7s %(name)s: %(message)s"
DATEFMT = "%Y-%m-%d %H:%M:%S"


def setup_logging(
    directory: Path | None = None, *, stderr_level: int | None = logging.WARNING
) -> Path | None:
    """Install the rotating file handler (and a one-line stderr handler); returns the log file.

    Idempotent: a second call replaces the handlers it installed. If the directory cannot be
    created the console still starts, logging to stderr only, and None is returned.
    """
    close_logging()
    root, ours = logging.getLogger(), logging.getLogger("ppcm_gui")
    _saved_level.append(root.level)
    root.setLevel(logging.INFO)
    formatter = logging.Formatter(FORMAT, DATEFMT)
    path: Path | None = None
    folder = paths.log_dir() if directory is None else Path(directory)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / LOG_NAME
        fh: logging.Handler = logging.handlers.RotatingFileHandler(
            path, maxBytes=MAX_BYTES, backupCount=BACKUPS, encoding="utf-8"
        )
    except OSError as exc:
        print(f"ppcm-gui: no log file in {folder}: {exc}", file=sys.stderr)
        fh = logging.NullHandler()
        path = None
    fh.setFormatter(formatter)
    fh._ppcm = True  # type: ignore[attr-defined]
    root.addHandler(fh)
    if stderr_level is not None:
        sh = logging.StreamHandler(sys.stderr)
        sh.setLevel(stderr_level)
        sh.setFormatter(logging.Formatter("ppcm-gui: %(message)s"))
        sh._ppcm = True  # type: ignore[attr-defined]
        ours.addHandler(sh)
    return path


_saved_level: list[int] = []


def close_logging() -> None:
    """Flush and remove the handlers :func:`setup_logging` installed (tests, clean exit)."""
    if _saved_level:
        logging.getLogger().setLevel(_saved_level.pop())
    for logger in (logging.getLogger(), logging.getLogger("ppcm_gui")):
        for h in list(logger.handlers):
            if getattr(h, "_ppcm", False):
                logger.removeHandler(h)
                h.close()
