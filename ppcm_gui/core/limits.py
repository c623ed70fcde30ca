"""The one curvature/bend limit of a section, shared by the controller, the modes and the views.

Only the arcs between the disks bend: a section of length ``s`` with ``n`` disks of height ``h``
turns by ``theta = kappa (s - n h)``. Its curvature is bounded twice, by the tendons and backbone
(``kappa_max``) and by the bend capability of Table II (``theta <= bend_max``), so the curvature a
section may reach depends on its length: ``|kappa| <= min(kappa_max, bend_max / (s - n h))``.
``bend_max`` is the radian form of the configuration's ``bend_capability_deg``; nothing else
converts it.
"""

from __future__ import annotations

import math
from typing import Protocol, TypeVar

import numpy as np
import numpy.typing as npt

#: below this bending length (mm) the bend limit no longer binds: kappa_max alone applies
_MIN_ARC_MM = 1e-9

FloatArray = npt.NDArray[np.float64]
_T = TypeVar("_T", float, FloatArray)


class _SectionSpec(Protocol):
    @property
    def bend_capability_deg(self) -> float: ...


def bend_max(section: _SectionSpec) -> float:
    """Bend capability of one configured section in radians."""
    return math.radians(section.bend_capability_deg)


def bend_angle(kappa: _T, s: _T, disk_length: _T | float) -> _T:
    """Bend angle ``kappa (s - n h)`` (rad): the disks do not bend, only the arcs between them."""
    return kappa * (s - disk_length)


def curvature_limit(s: _T, kappa_max: _T, bend: _T, disk_length: _T | float) -> _T:
    """Largest |kappa| at length ``s``: ``min(kappa_max, bend / (s - n h))``.

    Floats for the views, one value per section (arrays) for the controller and the modes.
    """
    arc = np.maximum(np.subtract(s, disk_length), _MIN_ARC_MM)
    out: _T = np.minimum(kappa_max, np.divide(bend, arc))
    return out


def curvature_limit_scalar(s: float, kappa_max: float, bend: float, disk_length: float) -> float:
    """:func:`curvature_limit` for one section on plain floats (the controller's per-tick clamp).

    The same formula without numpy's per-call overhead, which dominates for three sections.
    """
    return min(kappa_max, bend / max(s - disk_length, _MIN_ARC_MM))
