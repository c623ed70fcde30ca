"""Survey captures into an inspection session, named by the survey's blade number.

``Session.capture`` names a capture from the plan point or the scene; a survey knows the blade
number itself (from the count), so it writes through the same pieces (``capture_stem``,
``CaptureWriter``'s reservation + atomic publication, the same sidecar keys) with its own
naming. The sidecar's ``inspection`` block is the one ``Session`` recovers after a crash, so a
kill between the image and ``session.json`` loses nothing; ``survey`` adds the count.
"""

from __future__ import annotations

import datetime as _dt
from typing import Any

import numpy as np

from ppcm_gui.capture import CaptureError, CaptureWriter, sidecar_from_snapshot
from ppcm_gui.inspection import (
    CaptureRecord,
    InspectionError,
    Observation,
    Session,
    capture_stem,
)


def survey_capture(
    session: Session,
    image: np.ndarray,
    snapshot: Any,
    *,
    stage: str,
    blade: int,
    location: str,
    survey: dict[str, Any],
    camera: dict[str, Any] | None = None,
) -> CaptureRecord:
    """Save one blade's frame (never overwrites) and list it in the session."""
    if session.closed:
        raise InspectionError(f"session {session.folder.name} is closed: reopen it to capture")
    stem = capture_stem(session.info.esn, session.info.module, stage, blade, location)
    meta: dict[str, Any] = {} if snapshot is None else sidecar_from_snapshot(snapshot)
    if snapshot is None:
        meta["time_utc"] = _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds")
        meta["warning"] = "no robot state"
    meta["camera"] = camera or {}
    point = session.current_point
    meta["inspection"] = {
        "esn": session.info.esn,
        "module": session.info.module,
        "operator": session.info.operator,
        "session_folder": session.folder.name,
        "session_created_utc": session.created_utc,
        "stage": stage,
        "blade": blade,
        "location": location,
        "point": point,
        "plan_point": None if point is None else session.plan[point].to_dict(),
        "auto_location": None,
    }
    meta["survey"] = dict(survey)
    meta["observation"] = Observation().to_dict()
    try:
        cap = CaptureWriter(session.folder, prefix=stem).save(image, meta)
    except CaptureError as exc:
        raise InspectionError(str(exc)) from exc
    rec = CaptureRecord(
        image=cap.image_path.name,
        sidecar=cap.sidecar_path.name,
        time_utc=str(meta["time_utc"]),
        stage=stage,
        blade=blade,
        location=location,
        point=point,
    )
    session.captures.append(rec)
    session.save()
    return rec
