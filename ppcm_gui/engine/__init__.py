"""The engine model: a Qt-free, simulator-free parametric aeroengine (casing, hub, blade rows,
port) with a validated file loader, exact clearance/contact queries and row passability.

The console and the control process use it on hardware (a user-loaded engine-model file);
the simulator's scene (``devices/sim/scene.py``) builds on it.
"""

from ppcm_gui.engine.clearance import Contact, Nearest, clearance, contacts, nearest
from ppcm_gui.engine.loader import engine_from_dict, load_engine
from ppcm_gui.engine.model import BladeArrays, EngineError, EngineModel, Port, Stage
from ppcm_gui.engine.passage import REFERENCE_DIAMETER_MM, RowPassage, passages, row_passage

__all__ = [
    "REFERENCE_DIAMETER_MM",
    "BladeArrays",
    "Contact",
    "EngineError",
    "EngineModel",
    "Nearest",
    "Port",
    "RowPassage",
    "Stage",
    "clearance",
    "contacts",
    "engine_from_dict",
    "load_engine",
    "nearest",
    "passages",
    "row_passage",
]
