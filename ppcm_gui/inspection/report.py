"""Inspection report: one self-contained HTML file (no Qt; the PDF is printed by ``widgets``).

The HTML embeds every capture as base64 PNG with its marks as an SVG layer over the image, so
the file can be mailed or archived alone and the original pixels stay untouched. Qt's rich text
cannot draw SVG, so the PDF gets copies of the images with the marks burnt in instead.
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ppcm_gui.core.atomic import write_atomic
from ppcm_gui.inspection.fields import InspectionError
from ppcm_gui.inspection.model import CaptureRecord, Mark, Observation
from ppcm_gui.inspection.naming import blade_label, classification_label
from ppcm_gui.inspection.session import Session
from ppcm_gui.inspection.storage import read_sidecar
from ppcm_gui.measurement.record import result_lines
from ppcm_gui.survey.report_section import survey_sections

Progress = Callable[[int, int], None]  # (captures done, captures in all)
SATISFACTORY = "Found satisfactory"
NOT_INSPECTED = "Not inspected"

MARK_COLOUR = "#ffd400"
MARK_BGR = (0, 212, 255)
_CSS = """
body{font-family:sans-serif;margin:2em;color:#222}
table{border-collapse:collapse;margin:0.5em 0}
td,th{border:1px solid #999;padding:3px 8px;text-align:left}
.finding{color:#b00;font-weight:bold}.ok{color:#070}.monitor{color:#a60;font-weight:bold}
.capture{page-break-inside:avoid;margin:1.5em 0;border-top:1px solid #ccc;padding-top:0.5em}
.frame{position:relative;display:inline-block;max-width:100%}
.frame img{display:block;max-width:100%}
.frame svg{position:absolute;left:0;top:0;width:100%;height:100%}
"""


@dataclass(frozen=True, slots=True)
class ReportItem:
    record: CaptureRecord
    image_path: Path
    observation: Observation
    sidecar: dict[str, Any] | None  # None when the sidecar is unreadable
    error: str = ""


def html_text(value: object) -> str:
    """HTML-escaped text; lone surrogates (unencodable) are shown as their ``\\udxxx`` escape."""
    text = str(value).encode("utf-8", "backslashreplace").decode("utf-8")
    return html.escape(text, quote=True)


_e = html_text  # short: the report templates use it on every field


def _items(session: Session) -> list[ReportItem]:
    out = []
    for rec in session.captures:
        img = session.folder / rec.image
        try:
            data = read_sidecar(session.folder / rec.sidecar)
            obs = Observation.from_dict(data.get("observation", {}))
            out.append(ReportItem(rec, img, obs, data))
        except InspectionError as exc:
            out.append(ReportItem(rec, img, Observation(rec.classification), None, str(exc)))
    return out


def stage_findings(session: Session) -> dict[str, list[CaptureRecord]]:
    """Stage -> its captures with a finding, for every stage planned or captured (in order)."""
    stages: dict[str, list[CaptureRecord]] = {}
    for p in session.plan:
        stages.setdefault(p.stage, [])
    for c in session.captures:
        stages.setdefault(c.stage, [])
        if c.classification != "no_finding":
            stages[c.stage].append(c)
    return stages


def marks_svg(marks: tuple[Mark, ...], width: int, height: int) -> str:
    """An SVG layer in image pixel coordinates that scales with the image it covers."""
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {width} {height}" '
        f'preserveAspectRatio="none">',
        '<defs><marker id="ah" markerWidth="8" markerHeight="8" refX="7" refY="4" '
        f'orient="auto"><path d="M0,0 L8,4 L0,8 z" fill="{MARK_COLOUR}"/></marker></defs>',
    ]
    stroke = max(2.0, 0.003 * max(width, height))
    style = f'stroke="{MARK_COLOUR}" stroke-width="{stroke:.1f}" fill="none"'
    for k, m in enumerate(marks, 1):
        if m.kind == "rect":
            x, y = min(m.x0, m.x1), min(m.y0, m.y1)
            w, h = abs(m.x1 - m.x0), abs(m.y1 - m.y0)
            parts.append(
                f'<rect class="mark rect" x="{x:.1f}" y="{y:.1f}" width="{w:.1f}" '
                f'height="{h:.1f}" {style}/>'
            )
        else:
            head = ' marker-end="url(#ah)"' if m.kind == "arrow" else ""
            parts.append(
                f'<line class="mark {m.kind}" x1="{m.x0:.1f}" y1="{m.y0:.1f}" x2="{m.x1:.1f}" '
                f'y2="{m.y1:.1f}" {style}{head}/>'
            )
        label = f"{k}" + (f": {m.length_px:.0f} px" if m.kind == "line" else "")
        parts.append(
            f'<text x="{m.x1 + 4:.1f}" y="{m.y1 - 4:.1f}" fill="{MARK_COLOUR}" '
            f'font-size="{6 * stroke:.0f}">{_e(label)}</text>'
        )
    parts.append("</svg>")
    return "".join(parts)


def burn_marks(image_bgr: np.ndarray, marks: tuple[Mark, ...]) -> np.ndarray:
    """A copy of the image with the marks drawn in (for renderers without SVG)."""
    out = image_bgr.copy()
    t = max(2, round(0.003 * max(out.shape[:2])))
    for k, m in enumerate(marks, 1):
        p0, p1 = (round(m.x0), round(m.y0)), (round(m.x1), round(m.y1))
        if m.kind == "rect":
            cv2.rectangle(out, p0, p1, MARK_BGR, t)
        elif m.kind == "arrow":
            cv2.arrowedLine(out, p0, p1, MARK_BGR, t, tipLength=0.15)
        else:
            cv2.line(out, p0, p1, MARK_BGR, t)
        label = f"{k}" + (f": {m.length_px:.0f} px" if m.kind == "line" else "")
        cv2.putText(out, label, (p1[0] + 4, p1[1] - 4), 0, 0.4 * t, MARK_BGR, max(1, t // 2))
    return out


def _pose_text(data: dict[str, Any] | None) -> str:
    pose = None if data is None else data.get("tip_pose")
    try:
        p = np.asarray(pose, dtype=float)
        x, y, z = p[:3, 3]
        view = p[:3, 2]
    except (TypeError, ValueError, IndexError):
        return "tip pose not recorded"
    if not np.isfinite(p).all():
        return "tip pose not recorded"
    vx, vy, vz = view
    return f"tip at ({x:.1f}, {y:.1f}, {z:.1f}) mm, looking ({vx:.2f}, {vy:.2f}, {vz:.2f})"


def _header(session: Session, title: str) -> list[str]:
    i = session.info
    today = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    percent = "not stated" if i.percent_inspected is None else f"{i.percent_inspected:g} %"
    return [
        "<!DOCTYPE html>",
        f'<html><head><meta charset="utf-8"><title>{_e(title)}</title>',
        f"<style>{_CSS}</style></head><body>",
        f"<h1>{_e(title)}</h1>",
        '<table id="header">',
        f"<tr><th>Engine model</th><td>{_e(i.engine_model or 'not stated')}</td></tr>",
        f"<tr><th>Engine serial (ESN)</th><td>{_e(i.esn)}</td></tr>",
        f"<tr><th>Module</th><td>{_e(i.module)}</td></tr>",
        f"<tr><th>Work order</th><td>{_e(i.work_order or 'not stated')}</td></tr>",
        f"<tr><th>Inspection scope</th><td>{_e(i.scope or 'not stated')}</td></tr>",
        f'<tr><th>Percent of component inspected</th><td id="percent">{_e(percent)}</td></tr>',
        f"<tr><th>Operator</th><td>{_e(i.operator or '-')}</td></tr>",
        f"<tr><th>Session started</th><td>{_e(session.created_utc)}</td></tr>",
        f"<tr><th>Report date</th><td>{_e(today)}</td></tr>",
        f"<tr><th>Captures</th><td>{len(session.captures)}</td></tr>",
        "</table>",
    ]


def _plan(session: Session) -> list[str]:
    visited = session.visited()
    out = [
        "<h2>Plan</h2>",
        f'<p id="plan-summary">{sum(visited)} of {len(visited)} planned points visited; '
        f"{sum(c.point is None for c in session.captures)} unplanned captures.</p>",
    ]
    if not session.plan:
        return [*out, "<p>No plan: free inspection.</p>"]
    out.append(
        "<table><tr><th>#</th><th>Stage</th><th>Blade</th><th>Location</th><th>Note</th>"
        "<th>Captures</th><th>Visited</th></tr>"
    )
    for k, (p, v) in enumerate(zip(session.plan, visited, strict=True)):
        out.append(
            f'<tr class="plan-point"><td>{k + 1}</td><td>{_e(p.stage)}</td>'
            f"<td>{'any' if p.blade is None else p.blade}</td><td>{_e(p.location)}</td>"
            f"<td>{_e(p.note)}</td><td>{len(session.point_captures(k))}</td>"
            f'<td class="{"ok" if v else "finding"}">{"yes" if v else "NOT VISITED"}</td></tr>'
        )
    out.append("</table>")
    return out


def _disposition_text(obs: Observation) -> str:
    if not obs.disposition:
        return "not dispositioned"
    return f"{obs.disposition} (limit: {obs.limit})"


def _stages(session: Session, items: list[ReportItem]) -> list[str]:
    out = ["<h2>Findings per stage</h2>", "<table><tr><th>Stage</th><th>Findings</th></tr>"]
    observed = {it.record.image: it.observation for it in items}
    inspected = {c.stage for c in session.captures}
    for stage, finds in stage_findings(session).items():
        if finds:
            parts = []
            for c in finds:
                obs = observed.get(c.image, Observation(c.classification))
                parts.append(
                    f"{classification_label(c.classification)} (blade {blade_label(c.blade)} "
                    f"{c.location}, {c.image}): {_disposition_text(obs)}"
                )
            cell = f'<td class="finding">{_e("; ".join(parts))}</td>'
        elif stage in inspected:
            cell = f'<td class="ok">{SATISFACTORY}</td>'
        else:
            cell = f'<td class="finding">{NOT_INSPECTED}</td>'
        name = _e(stage or "unspecified")
        out.append(f'<tr class="stage" data-stage="{_e(stage)}"><td>{name}</td>{cell}</tr>')
    out.append("</table>")
    return out


def _capture(item: ReportItem, image_html: Callable[[ReportItem], str]) -> list[str]:
    r, obs = item.record, item.observation
    cls = "finding" if obs.is_finding else "ok"
    marks = "".join(
        f"<li>{k}: {_e(m.kind)} ({m.x0:.0f}, {m.y0:.0f}) - ({m.x1:.0f}, {m.y1:.0f}), "
        f"{m.length_px:.0f} px</li>"
        for k, m in enumerate(obs.marks, 1)
    )
    disp_cls = {"serviceable": "ok", "monitor": "monitor"}.get(obs.disposition, "finding")
    signed = (
        f'<td class="ok">{_e(obs.signed_off_utc[:10])} ({_e(obs.signed_off_utc)})</td>'
        if obs.signed_off
        else '<td class="finding">NOT SIGNED OFF</td>'
    )
    mro = [
        f'<tr><th>Disposition</th><td class="{disp_cls}">{_e(_disposition_text(obs))}</td></tr>',
        f"<tr><th>Inspector</th><td>{_e(obs.inspector or '-')}, licence "
        f"{_e(obs.licence or '-')}</td></tr>",
        f'<tr class="sign-off"><th>Signed off</th>{signed}</tr>',
    ]
    if not obs.is_finding and not obs.disposition and not obs.signed_off:
        mro = []  # nothing to disposition
    return [
        f'<div class="capture" data-image="{_e(r.image)}">',
        f"<h3>{_e(r.image)}</h3>",
        image_html(item),
        "<table>",
        f"<tr><th>Location</th><td>stage {_e(r.stage)}, blade "
        f"{blade_label(r.blade)}, {_e(r.location)}"
        f"{'' if r.point is None else f' (plan point {r.point + 1})'}</td></tr>",
        f"<tr><th>Time</th><td>{_e(r.time_utc)}</td></tr>",
        f"<tr><th>Robot</th><td>{_e(_pose_text(item.sidecar))}</td></tr>",
        f'<tr><th>Observation</th><td class="{cls}">'
        f"{_e(classification_label(obs.classification))}</td></tr>",
        f"<tr><th>Comment</th><td>{_e(obs.comment or '-')}</td></tr>",
        *mro,
        f"<tr><th>Marks</th><td><ul>{marks}</ul></td></tr>" if obs.marks else "",
        # meas16 hook: stereo measurements (mm, +/-) from the sidecar (issue 16).
        *(f"<tr><th>Measurement</th><td>{_e(t)}</td></tr>" for t in result_lines(item.sidecar)),
        f'<tr><th>Warning</th><td class="finding">{_e(item.error)}</td></tr>' if item.error else "",
        "</table></div>",
    ]


def _html_image(item: ReportItem) -> str:
    try:
        data = item.image_path.read_bytes()
    except OSError as exc:
        return f'<p class="finding">image missing: {_e(exc)}</p>'
    img = None if item.sidecar is None else item.sidecar.get("image", {})
    svg = ""
    if img and item.observation.marks:
        svg = marks_svg(item.observation.marks, img["width"], img["height"])
    b64 = base64.b64encode(data).decode("ascii")
    return (
        f'<div class="frame"><img alt="{_e(item.record.image)}" '
        f'src="data:image/png;base64,{b64}">{svg}</div>'
    )


def _sign_off_summary(items: list[ReportItem]) -> list[str]:
    findings = [it for it in items if it.observation.is_finding]
    open_ = [it for it in findings if not it.observation.signed_off]
    if not findings:
        return []
    cls = "finding" if open_ else "ok"
    return [
        f'<p id="sign-off-summary" class="{cls}">{len(findings) - len(open_)} of '
        f"{len(findings)} findings dispositioned and signed off.</p>"
    ]


def report_html(
    session: Session,
    image_html: Callable[[ReportItem], str] = _html_image,
    progress: Progress | None = None,
) -> str:
    """The report as one HTML string (images embedded); ``progress(done, total)`` per capture."""
    title = f"Borescope inspection report {session.info.esn} {session.info.module}"
    items = _items(session)
    parts = _header(session, title) + _plan(session) + _stages(session, items)
    parts += _sign_off_summary(items)
    parts += survey_sections(session)  # per-stage blade-by-blade coverage (ppcm_gui/survey)
    parts.append("<h2>Captures</h2>")
    if not items:
        parts.append("<p>No captures.</p>")
    for k, item in enumerate(items):
        if progress is not None:
            progress(k, len(items))
        parts += _capture(item, image_html)
    if progress is not None:
        progress(len(items), len(items))
    parts.append("</body></html>")
    return "\n".join(p for p in parts if p)


def default_path(session: Session, suffix: str) -> Path:
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    return session.folder / f"report_{stamp}{suffix}"


def write_report(
    session: Session, path: Path | str | None = None, progress: Progress | None = None
) -> Path:
    """Write the self-contained HTML report (atomically); default in the session folder."""
    path = Path(path) if path is not None else default_path(session, ".html")
    write_atomic(path, report_html(session, progress=progress).encode("utf-8"))
    return path
