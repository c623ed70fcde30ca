"""docs/operator.md: its pictures exist, stay modest in size, and its tables match the code."""

from __future__ import annotations

import re
from pathlib import Path

from ppcm_gui.core.snapshot import SafeStopCause
from ppcm_gui.core.station import StationFault

DOCS = Path(__file__).resolve().parent.parent / "docs"
TEXT = (DOCS / "operator.md").read_text(encoding="utf-8")


def test_every_picture_exists_and_is_under_300_kb():
    pictures = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", TEXT)
    assert len(pictures) >= 6
    for name in pictures:
        path = DOCS / name
        assert path.is_file(), name
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert path.stat().st_size < 300_000, (name, path.stat().st_size)


def test_every_safe_stop_cause_and_station_fault_is_explained():
    for cause in SafeStopCause:
        assert f"**{cause.value}**" in TEXT, cause
    for fault in StationFault:
        if fault is not StationFault.NONE:
            assert f"`{fault.name}`" in TEXT, fault
