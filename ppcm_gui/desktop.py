"""``ppcm-gui --install-desktop-entry``: a launcher in the desktop's menu, with the icon.

Follows the freedesktop.org conventions (a ``.desktop`` file under ``$XDG_DATA_HOME/applications``
and the SVG icon in the ``hicolor`` theme), for the current user only, so no root is needed
and a reinstall of the venv just means running it again. Linux/BSD desktops only: Windows and
macOS get a one-line note instead.
"""

from __future__ import annotations

import os
import shlex
import shutil
import sys
from pathlib import Path

import platformdirs

from ppcm_gui.core.resources import resource_path

APP_ID = "ppcm-gui"


def entry_text(exec_cmd: str) -> str:
    return (
        "[Desktop Entry]\n"
        "Type=Application\n"
        "Version=1.0\n"
        "Name=PPCM inspection console\n"
        "GenericName=Continuum robot console\n"
        "Comment=Operator console of the push-pull continuum robot for aeroengine inspection\n"
        f"Exec={exec_cmd}\n"
        f"Icon={APP_ID}\n"
        "Terminal=false\n"
        "Categories=Science;Engineering;\n"
        f"StartupWMClass={APP_ID}\n"
    )


def launcher_command() -> str:
    """The absolute command that starts this installation's console."""
    script = Path(sys.argv[0]).resolve() if sys.argv and sys.argv[0] else None
    if script is not None and script.name == APP_ID and script.is_file():
        return shlex.quote(str(script))
    found = shutil.which(APP_ID)
    if found:
        return shlex.quote(str(Path(found).resolve()))
    return f"{shlex.quote(sys.executable)} -m ppcm_gui.app"


def install(data_home: Path | None = None, exec_cmd: str | None = None) -> tuple[Path, Path]:
    """Write the desktop entry and the icon; returns both paths (raises OSError on failure)."""
    base = Path(data_home) if data_home is not None else platformdirs.user_data_path()
    apps = base / "applications"
    icons = base / "icons" / "hicolor" / "scalable" / "apps"
    apps.mkdir(parents=True, exist_ok=True)
    icons.mkdir(parents=True, exist_ok=True)
    icon = icons / f"{APP_ID}.svg"
    shutil.copyfile(resource_path("icons", f"{APP_ID}.svg"), icon)
    entry = apps / f"{APP_ID}.desktop"
    tmp = entry.with_suffix(".desktop.part")
    tmp.write_text(entry_text(exec_cmd or launcher_command()), encoding="utf-8")
    os.replace(tmp, entry)
    return entry, icon


def main() -> int:
    if sys.platform.startswith(("win", "darwin")):
        print(
            "ppcm-gui: desktop entries are a Linux desktop convention; on Windows pin "
            "ppcm-gui.exe from the venv's Scripts folder, on macOS add it to the Dock",
            file=sys.stderr,
        )
        return 2
    try:
        entry, icon = install()
    except OSError as exc:
        print(f"ppcm-gui: cannot install the desktop entry: {exc}", file=sys.stderr)
        return 1
    print(f"installed {entry} and {icon}")
    return 0
