"""How captures are named: file-safe stems and, in simulation, the blade the camera sees (no Qt).

A capture is named ``ESN_MODULE_stgS_BNNN_LOC_0001``. The stage/blade/location come from the
current plan point or the session; in simulation the scene's blade under the image centre wins,
found by casting the camera's centre ray into the scene *as the turning tool has turned it*.
"""

from __future__ import annotations

import re
import unicodedata
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ppcm_gui.inspection.fields import InspectionError, check_blade

if TYPE_CHECKING:
    from ppcm_gui.devices.sim.scene import Scene

# Field widths keep every stem within CaptureWriter's 64-character prefix limit.
_WIDTH = {"esn": 20, "module": 12, "stage": 8, "location": 8}
_WINDOWS_RESERVED = {"CON", "PRN", "AUX", "NUL"} | {
    f"{p}{i}" for p in ("COM", "LPT") for i in "123456789"
}

Naming = tuple[str, int | None, str]  # (stage, blade, location) of a capture


def classification_label(slug: str) -> str:
    """Human text of a classification slug (``coating_loss`` -> ``coating loss``)."""
    return slug.replace("_", " ")


def blade_label(blade: int | None) -> str:
    """A blade number for people: ``unknown`` rather than None, ``?`` or ``-``."""
    return "unknown" if blade is None else str(blade)


def sanitise(value: str, max_len: int = 20) -> str:
    """A file-name-safe token: ASCII letters, digits and ``-`` only; ``NA`` when nothing is left.

    Underscore is the field separator of capture names, so it is mapped to ``-`` like every
    other character outside the safe set; reserved Windows device names get an ``x`` suffix.
    """
    if not isinstance(value, str):
        raise InspectionError(f"field value {value!r}: expected a string")
    if not 2 <= max_len <= 255:
        raise InspectionError(f"max_len = {max_len!r}: out of range, allowed [2, 255]")
    ascii_ = unicodedata.normalize("NFKD", value).encode("ascii", "ignore").decode()
    token = re.sub(r"[^A-Za-z0-9-]+", "-", ascii_).strip("-")
    token = re.sub(r"-{2,}", "-", token)[:max_len].strip("-")
    if not token:
        return "NA"
    if token.upper() in _WINDOWS_RESERVED:
        token = token[: max_len - 1] + "x"
    return token


def capture_stem(esn: str, module: str, stage: str, blade: int | None, location: str) -> str:
    """``ESN_MODULE_stgS_BNNN_LOC``: the common stem of a point's captures and recordings."""
    blade_token = "BNA" if blade is None else f"B{check_blade(blade):03d}"
    return "_".join(
        (
            sanitise(esn, _WIDTH["esn"]),
            sanitise(module, _WIDTH["module"]),
            "stg" + sanitise(stage, _WIDTH["stage"]),
            blade_token,
            sanitise(location, _WIDTH["location"]),
        )
    )


@dataclass(frozen=True, slots=True)
class AutoLocation:
    """Stage/blade under the image centre, from the simulator scene."""

    stage_index: int
    stage: str  # the scene's stage name, e.g. "R1"
    blade: int
    location: str  # one of LOCATIONS, from where on the blade the centre ray lands
    span: float  # 0 hub .. 1 tip
    chord: float  # 0 LE .. 1 TE
    distance_mm: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "stage_index": self.stage_index,
            "stage": self.stage,
            "blade": self.blade,
            "location": self.location,
            "span": self.span,
            "chord": self.chord,
            "distance_mm": self.distance_mm,
        }


EDGE_BAND = 0.12  # fraction of chord/span counted as the edge / tip / platform


def locate_in_scene(scene: Scene, tip_pose: np.ndarray) -> AutoLocation | None:
    """Which blade the camera (looking along +z of ``tip_pose``) has in the image centre.

    None when the centre ray meets the hub or casing first, or nothing. The face is PS when the
    camera is on the +normal side of the plate ([assumption]: the scene defines no rotation
    sense, so PS/SS is by convention).
    """
    pose = np.asarray(tip_pose, dtype=float)
    if pose.shape != (4, 4) or not np.isfinite(pose).all():
        raise InspectionError(f"tip_pose shape {pose.shape}: expected a finite 4x4 pose")
    origin, direction = pose[:3, 3], pose[:3, 2]
    hit = scene.blade_at_ray(origin, direction)
    if hit is None:
        return None
    span, chord = scene.blade_coords(hit.stage, hit.blade, hit.point)
    if chord <= EDGE_BAND:
        loc = "LE"
    elif chord >= 1 - EDGE_BAND:
        loc = "TE"
    elif span >= 1 - EDGE_BAND:
        loc = "tip"
    elif span <= EDGE_BAND:
        loc = "platform"
    else:
        k = scene.blade_id(hit.stage, hit.blade)
        side = (scene.to_engine(origin) - scene.blades.center[k]) @ scene.blades.normal[k]
        loc = "PS" if side >= 0 else "SS"
    return AutoLocation(
        hit.stage, scene.stages[hit.stage].name, hit.blade, loc, span, chord, hit.distance
    )


def capture_naming(target: Naming, auto: AutoLocation | None, planned: bool) -> Naming:
    """(stage, blade, location) of the next capture: the scene's blade wins in simulation.

    ``target`` is what the plan point (``planned``) or the session asks for; a plan point keeps
    its location, an unplanned capture takes the location the centre ray lands on.
    """
    stage, blade, location = target
    if auto is not None:
        stage, blade = auto.stage, auto.blade
        if not planned:
            location = auto.location
    return stage, blade, location
