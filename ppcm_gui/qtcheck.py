"""Before Qt starts: can its platform plugin load? If not, one line naming what is missing.

When ``libqxcb.so`` cannot load, Qt aborts with a hint about ``libxcb-cursor0`` whatever is
really missing. The plugin's own dependency list (``ldd`` on the plugin, which resolves the
whole chain) names the real gaps; they are reported with their Debian/Ubuntu package names.
Only the xcb plugin on Linux is checked, when Qt would take it (offscreen, a Wayland session
without an explicit ``QT_QPA_PLATFORM=xcb`` and other systems pass through).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

_MISSING = re.compile(r"^\s*(\S+)\s+=>\s+not found", re.MULTILINE)


def xcb_plugin() -> Path | None:
    """The xcb platform plugin PySide6 would load, if present."""
    try:
        import PySide6
    except ImportError:  # pragma: no cover - a broken install fails at import anyway
        return None
    path = Path(PySide6.__file__).parent / "Qt" / "plugins" / "platforms" / "libqxcb.so"
    return path if path.is_file() else None


def missing_libraries(plugin: Path, ldd: str | None = None) -> list[str]:
    """Shared libraries the plugin needs and the loader cannot find (sorted, unique)."""
    ldd = ldd or shutil.which("ldd")
    if ldd is None:
        return []
    try:
        out = subprocess.run(
            [ldd, str(plugin)], capture_output=True, text=True, timeout=10, check=False
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return []
    return sorted(set(_MISSING.findall(out)))


def debian_package(soname: str) -> str:
    """Debian's package name for a shared library: libxcb-icccm.so.4 -> libxcb-icccm4."""
    m = re.match(r"^(lib[^.]+)\.so\.(\d+)", soname)
    if not m:
        return soname
    name, major = m.group(1).lower(), m.group(2)
    return f"{name}-{major}" if name[-1].isdigit() else f"{name}{major}"


def explain_platform_failure(
    env: dict | None = None, plugin: Path | None = None, cache: Path | None = None
) -> str:
    """The one-line reason Qt's platform plugin cannot load; empty when it can or is not checked.

    A passed check is remembered in ``cache`` (default: the user cache directory) for this
    plugin file, so only the first start pays for ``ldd`` (about 0.2 s on a loaded machine).
    """
    env = os.environ if env is None else env
    if not sys.platform.startswith("linux"):
        return ""
    platform = env.get("QT_QPA_PLATFORM", "")
    if platform and not platform.startswith("xcb"):
        return ""
    if not platform and env.get("WAYLAND_DISPLAY"):
        return ""  # Qt may take its wayland plugin there: only an explicit xcb is checked
    if not env.get("DISPLAY"):
        return (
            "no X display (DISPLAY is not set); start it from a desktop session, under "
            "'xvfb-run', or without a display with QT_QPA_PLATFORM=offscreen"
        )
    plugin = plugin or xcb_plugin()
    if plugin is None:
        return ""
    if cache is None:
        from ppcm_gui.core.paths import cache_dir

        cache = cache_dir() / "qt-platform-ok"
    stamp = _stamp(plugin)
    try:
        if cache.read_text(encoding="utf-8") == stamp:
            return ""
    except OSError:
        pass
    missing = missing_libraries(plugin)
    if not missing:
        try:
            cache.parent.mkdir(parents=True, exist_ok=True)
            cache.write_text(stamp, encoding="utf-8")
        except OSError:
            pass  # no cache: the check simply runs again next time
        return ""
    packages = " ".join(dict.fromkeys(debian_package(m) for m in missing))
    return (
        f"Qt's xcb platform plugin cannot load: missing {', '.join(missing)}; on Debian/Ubuntu "
        f"install them with 'sudo apt-get install {packages}' (or run without a display with "
        "QT_QPA_PLATFORM=offscreen)"
    )


def _stamp(plugin: Path) -> str:
    try:
        st = plugin.stat()
    except OSError:
        return ""
    return f"{plugin}\n{st.st_size}\n{st.st_mtime_ns}\n"
