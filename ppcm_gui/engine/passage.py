"""Can the manipulator pass a blade row? The gap between neighbouring blades, and its margin.

Between two flat staggered blades the free gap normal to them at radius ``r`` is
``2 pi r / N x cos(stagger) - thickness``; it grows toward the tip. A tube of diameter ``D``
crossing the row along the chord, tucked just under the blade tips (its top at the tip radius),
sees at least the gap at ``r = tip - D`` over its whole cross-section: that is the row's
passage gap for ``D``, and ``margin = gap - D``. The row is passable when the margin is at least
the required one. The chord must also be crossed along its direction (the distal section bent
to the stagger): planning that path is the planner's job (``ppcm_gui.planning``).
"""

from __future__ import annotations

from dataclasses import dataclass

from ppcm_gui.engine.model import EngineModel, Stage

REFERENCE_DIAMETER_MM = 8.0  # [paper] Table II guide-disk outer diameter
DEFAULT_MIN_MARGIN_MM = 0.5  # [assumption] at least 0.25 mm each side of the tube


@dataclass(frozen=True, slots=True)
class RowPassage:
    """Whether a tube passes one blade row, and why (or why not)."""

    stage: int
    name: str
    passable: bool
    gap_mm: float  # passage gap normal to the blades at radius_mm
    margin_mm: float  # gap - tube diameter
    radius_mm: float  # radius the gap is evaluated at (tip - D)
    reason: str


def passage_gap(stage: Stage, tube_diameter_mm: float) -> float:
    """Passage gap of one row for a tube of this diameter [mm] (module docstring)."""
    return stage.gap_at(max(stage.tip_radius_mm - tube_diameter_mm, stage.hub_radius_mm))


def row_passage(
    model: EngineModel,
    stage: int,
    tube_diameter_mm: float = REFERENCE_DIAMETER_MM,
    min_margin_mm: float = DEFAULT_MIN_MARGIN_MM,
) -> RowPassage:
    """Whether the row ``stage`` lets a tube of ``tube_diameter_mm`` through with
    ``min_margin_mm`` to spare, with the numbers and a sentence saying why."""
    if not 0 <= stage < len(model.stages):
        raise ValueError(f"stage = {stage}: out of range, allowed [0, {len(model.stages) - 1}]")
    if not 0.0 < tube_diameter_mm <= 100.0:
        raise ValueError(f"tube_diameter_mm = {tube_diameter_mm!r}: out of range, allowed (0, 100]")
    if not 0.0 <= min_margin_mm <= 50.0:
        raise ValueError(f"min_margin_mm = {min_margin_mm!r}: out of range, allowed [0, 50]")
    st = model.stages[stage]
    if tube_diameter_mm > st.span_mm:
        return RowPassage(
            stage,
            st.name,
            False,
            0.0,
            -tube_diameter_mm,
            st.hub_radius_mm,
            f"{st.name}: span {st.span_mm:.1f} mm is shorter than the {tube_diameter_mm:g} mm tube",
        )
    r = st.tip_radius_mm - tube_diameter_mm
    gap = st.gap_at(r)
    margin = gap - tube_diameter_mm
    ok = margin >= min_margin_mm
    verdict = "passable" if ok else "too tight"
    reason = (
        f"{st.name}: {verdict}: gap normal to the blades {gap:.2f} mm at r = {r:.1f} mm "
        f"({st.blade_count} blades, stagger {st.stagger_deg:g} deg, {st.thickness_mm:g} mm thick) "
        f"for a {tube_diameter_mm:g} mm tube: margin {margin:+.2f} mm, "
        f"{'at least' if ok else 'below the required'} {min_margin_mm:g} mm"
    )
    return RowPassage(stage, st.name, ok, gap, margin, r, reason)


def passages(
    model: EngineModel,
    tube_diameter_mm: float = REFERENCE_DIAMETER_MM,
    min_margin_mm: float = DEFAULT_MIN_MARGIN_MM,
) -> list[RowPassage]:
    """:func:`row_passage` of every row, in stage order."""
    return [
        row_passage(model, i, tube_diameter_mm, min_margin_mm) for i in range(len(model.stages))
    ]
