"""Guided borescope inspection, Qt-free: one job a module.

- :mod:`.model`: what is recorded (plan points, marks, observations, capture records);
- :mod:`.fields`: the field checks and :class:`InspectionError` they raise;
- :mod:`.naming`: capture file stems and, in simulation, the blade under the image centre;
- :mod:`.storage`: hardened, atomic session files and sidecars, crash recovery;
- :mod:`.session`: an open session and the store of all sessions;
- :mod:`.navigation`: driving back to the view a capture was taken from;
- :mod:`.capture`, :mod:`.video`, :mod:`.report`, :mod:`.report_job`: frames, recordings and
  reports (import them by module: they are heavier and not re-exported here).

The names below are the package's public API, re-exported so callers need not know which
module holds them.
"""

from ppcm_gui.inspection.fields import InspectionError
from ppcm_gui.inspection.model import (
    CLASSIFICATIONS,
    DISPOSITIONS,
    LOCATIONS,
    MARK_KINDS,
    MODULES,
    CaptureRecord,
    Mark,
    Observation,
    PlanPoint,
    SessionInfo,
)
from ppcm_gui.inspection.naming import (
    AutoLocation,
    blade_label,
    capture_stem,
    classification_label,
    locate_in_scene,
    sanitise,
)
from ppcm_gui.inspection.navigation import goto_saved_view, saved_configuration
from ppcm_gui.inspection.session import Session, SessionStore, SessionSummary
from ppcm_gui.inspection.storage import (
    SESSION_FILE,
    read_observation,
    read_sidecar,
    write_observation,
)

__all__ = [
    "CLASSIFICATIONS",
    "DISPOSITIONS",
    "LOCATIONS",
    "MARK_KINDS",
    "MODULES",
    "SESSION_FILE",
    "AutoLocation",
    "CaptureRecord",
    "InspectionError",
    "Mark",
    "Observation",
    "PlanPoint",
    "Session",
    "SessionInfo",
    "SessionStore",
    "SessionSummary",
    "blade_label",
    "capture_stem",
    "classification_label",
    "goto_saved_view",
    "locate_in_scene",
    "read_observation",
    "read_sidecar",
    "sanitise",
    "saved_configuration",
    "write_observation",
]
