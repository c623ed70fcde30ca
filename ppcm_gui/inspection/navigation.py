"""Going back to a capture's view: the configuration stored with it, validated (no Qt).

A sidecar records the measured configuration the robot held when the frame was taken; the
console can drive the robot back there. The values are checked against the robot's limits
first, accepting the measurement noise a configuration on its limits carries.
"""

from __future__ import annotations

import math
from pathlib import Path

from ppcm_gui.core.commands import GoToConfiguration
from ppcm_gui.core.config import SECTION_NAMES, Config
from ppcm_gui.inspection.fields import InspectionError
from ppcm_gui.inspection.storage import MAX_SIDECAR_BYTES, read_json

MEASURED_S_TOLERANCE_MM = 0.5  # measured section length noise accepted beyond a bound
MEASURED_KAPPA_TOLERANCE = 0.05  # relative, beyond kappa_max


def saved_configuration(
    sidecar_path: Path | str, config: Config | None = None
) -> tuple[tuple[float, float, float], ...]:
    """The measured configuration stored with a capture (rows kappa 1/mm, phi rad, s mm).

    Validated: three sections in order, finite values, and with ``config`` each length within
    [s_min, s_max] and each curvature within kappa_max, so the console can send it as is.
    """
    path = Path(sidecar_path)
    data = read_json(path, "sidecar", MAX_SIDECAR_BYTES)
    secs = data.get("sections")
    if not isinstance(secs, list) or len(secs) != len(SECTION_NAMES):
        raise InspectionError(f"sidecar {path}: 'sections' = {secs!r}: expected 3 sections")
    rows = []
    for i, (sec, name) in enumerate(zip(secs, SECTION_NAMES, strict=True)):
        where = f"sidecar {path}: sections[{i}]"
        if not isinstance(sec, dict) or sec.get("name") != name:
            raise InspectionError(f"{where} = {sec!r}: expected the {name} section")
        vals = []
        for key in ("kappa_per_mm", "phi_deg", "s_mm"):
            v = sec.get(key)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise InspectionError(f"{where}.{key} = {v!r}: expected a finite number")
            vals.append(float(v))
        kappa, phi_deg, s = vals
        if config is not None:
            sc = config.sections[i]
            # A measured configuration sits on its limits up to the measurement noise: accept
            # that much beyond a bound and clamp it; refuse anything further out.
            lo, hi = sc.s_min_mm - MEASURED_S_TOLERANCE_MM, sc.s_max_mm + MEASURED_S_TOLERANCE_MM
            if not lo <= s <= hi:
                raise InspectionError(
                    f"{where}.s_mm = {s}: out of range, allowed [{sc.s_min_mm}, {sc.s_max_mm}]"
                )
            s = min(max(s, sc.s_min_mm), sc.s_max_mm)
            if abs(kappa) > sc.kappa_max_per_mm * (1.0 + MEASURED_KAPPA_TOLERANCE):
                raise InspectionError(
                    f"{where}.kappa_per_mm = {kappa}: out of range, allowed "
                    f"[-{sc.kappa_max_per_mm}, {sc.kappa_max_per_mm}]"
                )
            kappa = math.copysign(min(abs(kappa), sc.kappa_max_per_mm), kappa)
        rows.append((kappa, math.radians(phi_deg), s))
    return tuple(rows)


def goto_saved_view(sidecar_path: Path | str, config: Config | None = None) -> GoToConfiguration:
    """The command that drives the robot back to the view a capture was taken from."""
    return GoToConfiguration(saved_configuration(sidecar_path, config))
