"""What an inspection records: plan points, marks, observations, capture records (no Qt).

Every record validates itself on construction and on ``from_dict``, so whatever reaches the
console from a file or a form is either valid or refused with its key, value and allowed range.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass, replace
from typing import Any

from ppcm_gui.inspection.fields import (
    InspectionError,
    check_blade,
    check_percent,
    choice,
    now_iso,
    plain_name,
    text,
)

MODULES = ("fan", "LPC", "IPC", "HPC", "combustor", "HPT", "IPT", "LPT", "other")
LOCATIONS = ("LE", "TE", "PS", "SS", "tip", "platform", "other")
CLASSIFICATIONS = (
    "no_finding",
    "nick",
    "dent",
    "crack",
    "burn",
    "coating_loss",
    "erosion",
    "other",
)
MARK_KINDS = ("line", "rect", "arrow")
# The MRO disposition of a finding, judged against a limit (AMM/EM inspection limits).
DISPOSITIONS = ("serviceable", "monitor", "unserviceable")


# ----------------------------------------------------------------- plan and observations


@dataclass(frozen=True, slots=True)
class PlanPoint:
    """One point of the inspection plan: where to look and why."""

    stage: str
    blade: int | None = None
    location: str = "LE"
    note: str = ""

    def __post_init__(self) -> None:
        text({"stage": self.stage}, "stage", "plan point", 40, required=True)
        if self.blade is not None:
            check_blade(self.blade)
        choice(self.location, "plan point location", LOCATIONS)
        text({"note": self.note}, "note", "plan point", 2000)

    def label(self) -> str:
        blade = "any blade" if self.blade is None else f"blade {self.blade}"
        return f"stage {self.stage}, {blade}, {self.location}" + (
            f" ({self.note})" if self.note else ""
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "stage": self.stage,
            "blade": self.blade,
            "location": self.location,
            "note": self.note,
        }

    @classmethod
    def from_dict(cls, d: Any, where: str = "plan point") -> PlanPoint:
        if not isinstance(d, dict):
            raise InspectionError(f"{where} = {d!r}: expected an object")
        blade = d.get("blade")
        try:
            return cls(
                stage=text(d, "stage", where, 40, required=True),
                blade=None if blade is None else check_blade(blade),
                location=choice(d.get("location", "LE"), f"{where}.location", LOCATIONS),
                note=text(d, "note", where),
            )
        except InspectionError as exc:
            raise InspectionError(f"{where}: {exc}") from None


@dataclass(frozen=True, slots=True)
class Mark:
    """A mark drawn on a capture, in image pixels: two points (line, rectangle corners, arrow)."""

    kind: str
    x0: float
    y0: float
    x1: float
    y1: float

    def __post_init__(self) -> None:
        choice(self.kind, "mark kind", MARK_KINDS)
        for name in ("x0", "y0", "x1", "y1"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise InspectionError(f"mark {name} = {v!r}: expected a finite number of pixels")

    @property
    def length_px(self) -> float:
        """Line/arrow length (rectangle: its diagonal), the inspector's size estimate in pixels."""
        return math.hypot(self.x1 - self.x0, self.y1 - self.y0)

    def check_inside(self, width: int, height: int) -> None:
        for name, lim in (("x0", width), ("x1", width), ("y0", height), ("y1", height)):
            v = getattr(self, name)
            if not 0 <= v <= lim:
                raise InspectionError(f"mark {name} = {v}: out of range, allowed [0, {lim}]")

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "x0": float(self.x0),
            "y0": float(self.y0),
            "x1": float(self.x1),
            "y1": float(self.y1),
            "length_px": round(self.length_px, 2),
        }

    @classmethod
    def from_dict(cls, d: Any, where: str = "mark") -> Mark:
        if not isinstance(d, dict):
            raise InspectionError(f"{where} = {d!r}: expected an object")
        try:
            # unchecked on purpose (Any): __post_init__ validates each value with its reason
            values: list[Any] = [d.get(k) for k in ("kind", "x0", "y0", "x1", "y1")]
            return cls(*values)
        except InspectionError as exc:
            raise InspectionError(f"{where}: {exc}") from None


@dataclass(frozen=True, slots=True)
class Observation:
    """The inspector's verdict on one capture."""

    classification: str = "no_finding"
    comment: str = ""
    marks: tuple[Mark, ...] = ()
    disposition: str = ""  # one of DISPOSITIONS, "" = not yet dispositioned
    limit: str = ""  # the limit the disposition was judged against, e.g. "EM 72-31 fig 601"
    inspector: str = ""  # name of the inspector who signed off
    licence: str = ""  # the inspector's licence / authorisation number
    signed_off_utc: str = ""  # ISO date-time of the sign-off, "" = not signed off

    def __post_init__(self) -> None:
        choice(self.classification, "classification", CLASSIFICATIONS)
        text({"comment": self.comment}, "comment", "observation", 10000)
        if not all(isinstance(m, Mark) for m in self.marks):
            raise InspectionError(f"marks = {self.marks!r}: expected Mark objects")
        if self.disposition:
            choice(self.disposition, "disposition", DISPOSITIONS)
        for key, n in (("limit", 500), ("inspector", 120), ("licence", 64)):
            text({key: getattr(self, key)}, key, "observation", n)
        if self.disposition and not self.limit.strip():
            raise InspectionError(
                f"disposition = {self.disposition!r}: name the limit it was judged against"
            )
        if self.signed_off_utc:
            text({"signed_off_utc": self.signed_off_utc}, "signed_off_utc", "observation", 64)
            try:
                _dt.datetime.fromisoformat(self.signed_off_utc)
            except ValueError:
                raise InspectionError(
                    f"signed_off_utc = {self.signed_off_utc!r}: expected an ISO date-time"
                ) from None
            missing = [k for k in ("inspector", "licence") if not getattr(self, k).strip()]
            if self.is_finding and not self.disposition:
                missing.append("disposition")
            if missing:
                raise InspectionError(f"sign-off needs {', '.join(missing)}")

    @property
    def is_finding(self) -> bool:
        return self.classification != "no_finding"

    @property
    def signed_off(self) -> bool:
        return bool(self.signed_off_utc)

    def sign_off(self, inspector: str, licence: str, when: str | None = None) -> Observation:
        """This observation signed by ``inspector`` (licence number) now, or at ``when``."""
        return replace(
            self,
            inspector=inspector.strip(),
            licence=licence.strip(),
            signed_off_utc=when or now_iso(),
        )

    def signed_like(self, previous: Observation, sign: bool) -> Observation:
        """This verdict, signed when ``sign``: if ``previous`` was signed with the same verdict
        and signatory its date is kept (re-saving a comment is no new sign-off), else now."""
        if not sign:
            return replace(self, signed_off_utc="")
        key = ("classification", "disposition", "limit", "inspector", "licence")
        same = previous.signed_off and all(getattr(self, k) == getattr(previous, k) for k in key)
        return self.sign_off(
            self.inspector, self.licence, previous.signed_off_utc if same else None
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "classification": self.classification,
            "comment": self.comment,
            "marks": [m.to_dict() for m in self.marks],
            "disposition": self.disposition,
            "limit": self.limit,
            "inspector": self.inspector,
            "licence": self.licence,
            "signed_off_utc": self.signed_off_utc,
        }

    @classmethod
    def from_dict(cls, d: Any, where: str = "observation") -> Observation:
        if not isinstance(d, dict):
            raise InspectionError(f"{where} = {d!r}: expected an object")
        marks = d.get("marks", [])
        if not isinstance(marks, list):
            raise InspectionError(f"{where}.marks = {marks!r}: expected a list")
        try:  # sidecars written before dispositions existed lack these keys: defaults
            return cls(
                classification=choice(
                    d.get("classification", "no_finding"),
                    f"{where}.classification",
                    CLASSIFICATIONS,
                ),
                comment=text(d, "comment", where, 10000),
                marks=tuple(Mark.from_dict(m, f"{where}.marks[{i}]") for i, m in enumerate(marks)),
                disposition=text(d, "disposition", where, 32),
                limit=text(d, "limit", where, 500),
                inspector=text(d, "inspector", where, 120),
                licence=text(d, "licence", where, 64),
                signed_off_utc=text(d, "signed_off_utc", where, 64),
            )
        except InspectionError as exc:
            if str(exc).startswith(where):
                raise
            raise InspectionError(f"{where}: {exc}") from None


# ----------------------------------------------------------------- sidecars


@dataclass(frozen=True, slots=True)
class CaptureRecord:
    """What the session index keeps about one capture (the sidecar holds the rest)."""

    image: str  # file name inside the session folder
    sidecar: str
    time_utc: str
    stage: str
    blade: int | None
    location: str
    point: int | None  # index into the plan, None for an unplanned capture
    classification: str = "no_finding"

    def to_dict(self) -> dict[str, Any]:
        return {
            "image": self.image,
            "sidecar": self.sidecar,
            "time_utc": self.time_utc,
            "stage": self.stage,
            "blade": self.blade,
            "location": self.location,
            "point": self.point,
            "classification": self.classification,
        }

    @classmethod
    def from_dict(cls, d: Any, where: str, n_points: int) -> CaptureRecord:
        if not isinstance(d, dict):
            raise InspectionError(f"{where} = {d!r}: expected an object")
        for key in ("image", "sidecar"):
            name = text(d, key, where, 255, required=True)
            if not plain_name(name) or name.startswith("."):
                raise InspectionError(f"{where}.{key} = {name!r}: must be a plain file name")
        point = d.get("point")
        if point is not None and (
            isinstance(point, bool) or not isinstance(point, int) or not 0 <= point < n_points
        ):
            raise InspectionError(
                f"{where}.point = {point!r}: allowed None or integer [0, {n_points - 1}]"
            )
        blade = d.get("blade")
        return cls(
            image=d["image"],
            sidecar=d["sidecar"],
            time_utc=text(d, "time_utc", where, 64),
            stage=text(d, "stage", where, 40),
            blade=None if blade is None else check_blade(blade),
            location=choice(d.get("location"), f"{where}.location", LOCATIONS),
            point=point,
            classification=choice(
                d.get("classification", "no_finding"), f"{where}.classification", CLASSIFICATIONS
            ),
        )


@dataclass(frozen=True, slots=True)
class SessionInfo:
    """The fields an inspector enters when opening a session."""

    esn: str
    module: str
    stage: str = ""
    blade: int | None = None
    location: str = "LE"
    operator: str = ""
    plan: tuple[PlanPoint, ...] = ()
    engine_model: str = ""  # e.g. "V2500-A5"
    work_order: str = ""
    scope: str = ""  # what the task card asks to inspect
    percent_inspected: float | None = None  # of the component, as the inspector states it

    def __post_init__(self) -> None:
        text({"esn": self.esn}, "esn", "session", 64, required=True)
        text({"module": self.module}, "module", "session", 32, required=True)
        text({"stage": self.stage}, "stage", "session", 40)
        text({"operator": self.operator}, "operator", "session", 120)
        text({"engine_model": self.engine_model}, "engine_model", "session", 64)
        text({"work_order": self.work_order}, "work_order", "session", 64)
        text({"scope": self.scope}, "scope", "session", 2000)
        check_percent(self.percent_inspected)
        if self.blade is not None:
            check_blade(self.blade)
        choice(self.location, "session location", LOCATIONS)
        if not all(isinstance(p, PlanPoint) for p in self.plan):
            raise InspectionError(f"plan = {self.plan!r}: expected PlanPoint objects")
