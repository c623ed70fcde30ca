"""Coverage of a stage: which blades are captured, flagged (a finding) or missing (no Qt).

Built from the session's capture index, so manual captures of a numbered blade count as well as
survey captures. The blade count of a stage comes from the survey that captured it (its
sidecars carry ``survey.blade_count``) or from the caller (scene, plan). The ring geometry is
here too, shared by the console's ring widget and the report's SVG.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

from ppcm_gui.inspection import CaptureRecord, Session

CAPTURED, FLAGGED, MISSING = "captured", "flagged", "missing"
COLOURS = {CAPTURED: "#2e9e4f", FLAGGED: "#d23c2c", MISSING: "#8a8a8a"}


@dataclass(frozen=True, slots=True)
class BladeSlot:
    blade: int
    status: str  # CAPTURED, FLAGGED or MISSING
    records: tuple[CaptureRecord, ...]  # every capture of this blade, oldest first

    @property
    def image(self) -> str | None:
        """The image to open for this slot: the first flagged capture, else the first one."""
        for r in self.records:
            if r.classification != "no_finding":
                return r.image
        return self.records[0].image if self.records else None


@dataclass(frozen=True, slots=True)
class StageCoverage:
    stage: str
    blade_count: int
    location: str | None  # None = any location
    slots: tuple[BladeSlot, ...]

    def blades(self, status: str) -> tuple[int, ...]:
        return tuple(s.blade for s in self.slots if s.status == status)

    @property
    def seen(self) -> int:
        return sum(1 for s in self.slots if s.status != MISSING)


def stage_coverage(
    session: Session, stage: str, blade_count: int, location: str | None = None
) -> StageCoverage:
    """Slots 0..blade_count-1 of one stage from the session's captures."""
    if not 1 <= blade_count <= 500:
        raise ValueError(f"blade_count = {blade_count}: allowed [1, 500]")
    by_blade: dict[int, list[CaptureRecord]] = {}
    for r in session.captures:
        if r.stage != stage or r.blade is None or (location is not None and r.location != location):
            continue
        by_blade.setdefault(r.blade, []).append(r)
    slots = []
    for b in range(blade_count):
        recs = tuple(by_blade.get(b, ()))
        if not recs:
            status = MISSING
        elif any(r.classification != "no_finding" for r in recs):
            status = FLAGGED
        else:
            status = CAPTURED
        slots.append(BladeSlot(b, status, recs))
    return StageCoverage(stage, blade_count, location, tuple(slots))


def surveyed_blade_counts(session: Session) -> dict[str, int]:
    """Stage -> blade count, from the sidecars of survey captures (first one per stage wins)."""
    out: dict[str, int] = {}
    for r in session.captures:
        if r.blade is None or r.stage in out:
            continue
        try:
            data = json.loads((session.folder / r.sidecar).read_text(encoding="utf-8"))
            n = data["survey"]["blade_count"]
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if isinstance(n, int) and 1 <= n <= 500:
            out[r.stage] = n
    return out


def slot_wedge(blade: int, blade_count: int, gap: float = 0.12) -> tuple[float, float]:
    """(start, span) angles in degrees of a blade's slot: blade 0 at the top (12 o'clock),
    numbers increasing clockwise, a small gap between neighbours."""
    pitch = 360.0 / blade_count
    span = pitch * (1.0 - gap) if blade_count > 1 else 360.0
    start = 90.0 - blade * pitch - 0.5 * span  # counter-clockwise from 3 o'clock (Qt, SVG)
    return start, span


def ring_svg(cov: StageCoverage, size: int = 200) -> str:
    """The coverage ring as an inline SVG (each slot a wedge of an annulus, with a title)."""
    c, r1, r0 = size / 2, size / 2 - 4, size * 0.30
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="coverage" width="{size}" '
        f'height="{size}" viewBox="0 0 {size} {size}">'
    ]
    for s in cov.slots:
        start, span = slot_wedge(s.blade, cov.blade_count)
        a0, a1 = math.radians(start), math.radians(start + span)

        def pt(r: float, a: float) -> str:
            return f"{c + r * math.cos(a):.2f},{c - r * math.sin(a):.2f}"

        large = 1 if span > 180 else 0
        d = (
            f"M{pt(r0, a0)} L{pt(r1, a0)} A{r1:.2f},{r1:.2f} 0 {large} 0 {pt(r1, a1)} "
            f"L{pt(r0, a1)} A{r0:.2f},{r0:.2f} 0 {large} 1 {pt(r0, a0)} Z"
        )
        parts.append(
            f'<path d="{d}" fill="{COLOURS[s.status]}" data-blade="{s.blade}" '
            f'data-status="{s.status}"><title>blade {s.blade}: {s.status}</title></path>'
        )
    parts.append(
        f'<text x="{c}" y="{c + 5}" text-anchor="middle" font-size="{size // 10}">'
        f"{cov.seen}/{cov.blade_count}</text></svg>"
    )
    return "".join(parts)
