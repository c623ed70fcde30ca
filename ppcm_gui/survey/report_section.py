"""The report's per-stage survey section: coverage ring, blades seen against the blade count,
flagged blades first, then the missing ones (HTML fragments, no Qt)."""

from __future__ import annotations

import html

from ppcm_gui.inspection import Session, classification_label
from ppcm_gui.survey.coverage import FLAGGED, MISSING, ring_svg, stage_coverage
from ppcm_gui.survey.coverage import surveyed_blade_counts as _counts


def _e(value: object) -> str:
    return html.escape(str(value), quote=True)


def _ranges(blades: tuple[int, ...]) -> str:
    """``0-3, 7, 9-10``: a readable list of blade numbers."""
    out, i = [], 0
    while i < len(blades):
        j = i
        while j + 1 < len(blades) and blades[j + 1] == blades[j] + 1:
            j += 1
        out.append(str(blades[i]) if i == j else f"{blades[i]}-{blades[j]}")
        i = j + 1
    return ", ".join(out)


def survey_sections(session: Session, blade_counts: dict[str, int] | None = None) -> list[str]:
    """One section per surveyed stage; empty when the session has no survey."""
    counts = _counts(session) if blade_counts is None else blade_counts
    if not counts:
        return []
    out = ["<h2>Blade-by-blade surveys</h2>"]
    for stage, n in sorted(counts.items()):
        cov = stage_coverage(session, stage, n)
        flagged, missing = cov.blades(FLAGGED), cov.blades(MISSING)
        state = "ok" if not missing else "finding"
        out += [
            f'<div class="survey" data-stage="{_e(stage)}">',
            f"<h3>Stage {_e(stage)}</h3>",
            ring_svg(cov),
            "<table>",
            f'<tr><th>Blades seen</th><td class="{state}" data-seen="{cov.seen}">'
            f"{cov.seen} of {n}</td></tr>",
        ]
        if flagged:
            rows = []
            for b in flagged:
                for r in cov.slots[b].records:
                    if r.classification != "no_finding":
                        rows.append(
                            f"blade {b} {_e(r.location)}: "
                            f"{_e(classification_label(r.classification))} ({_e(r.image)})"
                        )
            out.append(f'<tr><th>Flagged</th><td class="finding">{"<br>".join(rows)}</td></tr>')
        else:
            out.append('<tr><th>Flagged</th><td class="ok">none</td></tr>')
        out.append(
            f'<tr><th>Missing</th><td class="{state}">'
            f"{_e(_ranges(missing)) if missing else 'none'}</td></tr>"
        )
        out += ["</table></div>"]
    return out
