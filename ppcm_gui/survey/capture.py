"""Survey captures into an inspection session, named by the survey's blade number.

``Session.capture`` names a capture from the plan point or the scene; a survey knows the blade
number itself (from the count), so it passes its own naming to the same ``Session.capture``
(reservation + atomic publication, the same sidecar keys, the same bounds). The sidecar's
``inspection`` block is the one ``Session`` recovers after a crash, so a kill between the image
and ``session.json`` loses nothing; ``survey`` adds the count.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from ppcm_gui.inspection import (
    CaptureRecord,
    Session,
)

if TYPE_CHECKING:
    from ppcm_gui.core.snapshot import Snapshot


def survey_capture(
    session: Session,
    image: np.ndarray,
    snapshot: Snapshot | None,
    *,
    stage: str,
    blade: int,
    location: str,
    survey: dict[str, Any],
    camera: dict[str, Any] | None = None,
) -> CaptureRecord:
    """Save one blade's frame (never overwrites) and list it in the session."""
    return session.capture(
        image,
        snapshot,
        camera=camera,
        extra={"survey": dict(survey)},
        naming=(stage, blade, location),
    )
