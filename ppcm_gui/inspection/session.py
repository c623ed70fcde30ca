"""Guided inspection sessions: one engine, one module, a plan of points to visit (no Qt).

A session lives in its own folder: ``session.json`` (rewritten atomically on every change) plus
one untouched PNG and one JSON sidecar per capture, named from the session fields, e.g.
``ESN123_HPC_stg3_B017_LE_0001.png``. Observations and drawn marks go into the sidecar only, so
the original image is never modified. After a console crash the newest open session is reopened
and captures the crash kept out of ``session.json`` are recovered from their sidecars.
"""

from __future__ import annotations

import datetime as _dt
import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ppcm_gui.core.atomic import write_atomic
from ppcm_gui.inspection import storage
from ppcm_gui.inspection.capture import (
    CaptureError,
    CaptureWriter,
    sidecar_from_snapshot,
)
from ppcm_gui.inspection.fields import InspectionError, check_blade, now_iso
from ppcm_gui.inspection.model import CaptureRecord, Observation, PlanPoint, SessionInfo
from ppcm_gui.inspection.naming import (
    AutoLocation,
    Naming,
    capture_naming,
    capture_stem,
    locate_in_scene,
    sanitise,
)

if TYPE_CHECKING:
    from ppcm_gui.core.snapshot import Snapshot
    from ppcm_gui.devices.sim.scene import Scene

log = logging.getLogger(__name__)


@dataclass
class Session:
    """One open session; every mutating call rewrites ``session.json`` atomically."""

    folder: Path
    info: SessionInfo
    created_utc: str
    captures: list[CaptureRecord] = field(default_factory=list)
    current_point: int | None = None
    closed: bool = False
    videos: list[str] = field(default_factory=list)  # recordings' file names, oldest first
    recovered: int = 0  # captures found on disk but missing from session.json (crash)
    skipped: list[str] = field(default_factory=list)  # why stray *.json files were not recovered

    # ----- persistence
    def to_dict(self) -> dict[str, Any]:
        i = self.info
        return {
            "version": storage.SESSION_VERSION,
            "esn": i.esn,
            "module": i.module,
            "stage": i.stage,
            "blade": i.blade,
            "location": i.location,
            "operator": i.operator,
            "engine_model": i.engine_model,
            "work_order": i.work_order,
            "scope": i.scope,
            "percent_inspected": i.percent_inspected,
            "plan": [p.to_dict() for p in i.plan],
            "created_utc": self.created_utc,
            "updated_unix": time.time(),
            "current_point": self.current_point,
            "closed": self.closed,
            "captures": [c.to_dict() for c in self.captures],
            "videos": list(self.videos),
        }

    def save(self) -> None:
        write_atomic(self.folder / storage.SESSION_FILE, storage.dump(self.to_dict()))

    @classmethod
    def load(cls, folder: Path | str) -> Session:
        """Read and validate ``session.json``; recover captures a crash left out of it."""
        folder = Path(folder)
        path = folder / storage.SESSION_FILE
        f = storage.parse_session(storage.read_session_file(path), f"session file {path}")
        session = cls(
            folder, f.info, f.created_utc, f.captures, f.current_point, f.closed, f.videos
        )
        session._recover()
        return session

    def _recover(self) -> None:
        """Add sidecars of this session that session.json does not list (crash after capture).

        Why stray or hostile ``*.json`` files were refused is kept in ``skipped``. Recovery
        never grows the session beyond MAX_CAPTURES.
        """
        found, skipped = storage.recover_captures(
            self.folder,
            self.created_utc,
            {c.sidecar for c in self.captures},
            len(self.plan),
            storage.MAX_CAPTURES - len(self.captures),
        )
        self.skipped.extend(skipped)
        if found:
            self.captures.extend(found)
            self.recovered = len(found)
            self.save()

    # ----- queries
    @property
    def plan(self) -> tuple[PlanPoint, ...]:
        return self.info.plan

    def point_captures(self, index: int) -> list[CaptureRecord]:
        return [c for c in self.captures if c.point == index]

    def visited(self) -> list[bool]:
        return [bool(self.point_captures(k)) for k in range(len(self.plan))]

    def target(self) -> Naming:
        """(stage, blade, location) the next capture is named after: current point or session."""
        if self.current_point is not None:
            p = self.plan[self.current_point]
            return p.stage, p.blade, p.location
        return self.info.stage, self.info.blade, self.info.location

    def naming(self, auto: AutoLocation | None = None) -> Naming:
        """(stage, blade, location) of the next capture; the scene's blade wins in simulation."""
        return capture_naming(self.target(), auto, self.current_point is not None)

    def stem(self, auto: AutoLocation | None = None) -> str:
        return capture_stem(self.info.esn, self.info.module, *self.naming(auto))

    # ----- changes
    def set_current_point(self, index: int | None) -> None:
        if index is not None and (
            isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < len(self.plan)
        ):
            raise InspectionError(
                f"plan point = {index!r}: allowed None or [0, {len(self.plan) - 1}]"
            )
        self.current_point = index
        self.save()

    def capture(
        self,
        image: np.ndarray,
        snapshot: Snapshot | None = None,
        *,
        scene: Scene | None = None,
        camera: dict[str, Any] | None = None,
        extra: dict[str, Any] | None = None,
        naming: Naming | None = None,
    ) -> CaptureRecord:
        """Save a frame with its sidecar under the session's naming; never overwrites.

        With ``scene`` (simulation) the stage and blade under the image centre are taken from
        the scene and the snapshot's tip pose; the plan point, if any, still sets the location.
        ``naming`` (stage, blade, location) overrides both: a blade survey knows the blade
        number from its count.
        """
        if self.closed:
            raise InspectionError(f"session {self.folder.name} is closed: reopen it to capture")
        if len(self.captures) >= storage.MAX_CAPTURES:
            raise InspectionError(
                f"session {self.folder.name} holds {len(self.captures)} captures, allowed at "
                f"most {storage.MAX_CAPTURES}: start a new session"
            )
        auto = None
        if naming is None and scene is not None and snapshot is not None:
            auto = locate_in_scene(scene, snapshot.tip_pose)
        stage, blade, location = naming if naming is not None else self.naming(auto)
        stem = capture_stem(self.info.esn, self.info.module, stage, blade, location)
        meta = {} if snapshot is None else sidecar_from_snapshot(snapshot)
        if snapshot is None:
            meta["time_utc"] = now_iso()
            meta["warning"] = "no robot state"
        meta.update(extra or {})
        if camera is not None or "camera" not in meta:
            meta["camera"] = camera or {}
        meta["inspection"] = {
            "esn": self.info.esn,
            "module": self.info.module,
            "operator": self.info.operator,
            "session_folder": self.folder.name,
            "session_created_utc": self.created_utc,
            "stage": stage,
            "blade": blade,
            "location": location,
            "point": self.current_point,
            "plan_point": None
            if self.current_point is None
            else self.plan[self.current_point].to_dict(),
            "auto_location": None if auto is None else auto.to_dict(),
        }
        meta["observation"] = Observation().to_dict()
        try:
            cap = CaptureWriter(self.folder, prefix=stem).save(image, meta)
        except CaptureError as exc:
            raise InspectionError(str(exc)) from exc
        rec = CaptureRecord(
            image=cap.image_path.name,
            sidecar=cap.sidecar_path.name,
            time_utc=str(meta["time_utc"]),
            stage=stage,
            blade=blade,
            location=location,
            point=self.current_point,
        )
        self.captures.append(rec)
        self.save()
        return rec

    def set_observation(self, sidecar: str, observation: Observation) -> CaptureRecord:
        """Record the inspector's observation on one capture (sidecar and session index)."""
        for k, rec in enumerate(self.captures):
            if rec.sidecar == sidecar or rec.image == sidecar:
                storage.write_observation(self.folder / rec.sidecar, observation)
                self.captures[k] = replace(rec, classification=observation.classification)
                self.save()
                return self.captures[k]
        raise InspectionError(f"capture {sidecar!r}: not in session {self.folder.name}")

    def set_blade(self, sidecar: str, blade: int | None) -> CaptureRecord:
        """Correct the blade of a capture (sidecar and index); file names stay as taken."""
        if blade is not None:
            check_blade(blade)
        for k, rec in enumerate(self.captures):
            if rec.sidecar == sidecar or rec.image == sidecar:
                path = self.folder / rec.sidecar
                data = storage.read_sidecar(path)
                ins = data.setdefault("inspection", {})
                if not isinstance(ins, dict):
                    raise InspectionError(f"sidecar {path}: 'inspection' is not an object")
                ins["blade"] = blade
                ins["blade_set_by_inspector"] = True
                write_atomic(path, storage.dump(data))
                self.captures[k] = replace(rec, blade=blade)
                self.save()
                return self.captures[k]
        raise InspectionError(f"capture {sidecar!r}: not in session {self.folder.name}")

    def refresh_observation(self, sidecar: str) -> None:
        """Re-read one sidecar's classification into the index (after an external edit)."""
        for k, rec in enumerate(self.captures):
            if rec.sidecar == sidecar or rec.image == sidecar:
                obs = storage.read_observation(self.folder / rec.sidecar)
                self.captures[k] = replace(rec, classification=obs.classification)
                self.save()
                return
        raise InspectionError(f"capture {sidecar!r}: not in session {self.folder.name}")

    def add_video(self, path: Path | str) -> None:
        """List a finished recording (a file in the session folder) in the session."""
        path = Path(path)
        if path.parent.resolve() != self.folder.resolve() or not path.is_file():
            raise InspectionError(f"video {path}: not a file in session folder {self.folder}")
        self.videos.append(path.name)
        self.save()

    def close(self) -> None:
        self.closed = True
        self.save()

    def reopen(self) -> None:
        self.closed = False
        self.save()


@dataclass(frozen=True, slots=True)
class SessionSummary:
    folder: Path
    esn: str
    module: str
    created_utc: str
    updated_unix: float
    captures: int
    closed: bool


class SessionStore:
    """All sessions under one root folder (one sub-folder each)."""

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root)
        self.skipped: list[str] = []  # why folders were left out of the last list_sessions()

    def create(self, info: SessionInfo) -> Session:
        """A new session folder ``ESN_MODULE_<UTC stamp>`` with its session.json."""
        self.root.mkdir(parents=True, exist_ok=True)
        now = _dt.datetime.now(_dt.UTC)
        base = f"{sanitise(info.esn)}_{sanitise(info.module, 12)}_{now:%Y%m%dT%H%M%SZ}"
        for n in range(1000):
            folder = self.root / (base if n == 0 else f"{base}-{n}")
            try:
                folder.mkdir()
            except FileExistsError:
                continue
            session = Session(folder, info, now.isoformat(timespec="milliseconds"))
            session.save()
            return session
        raise InspectionError(f"no free session folder for {base} in {self.root}")

    def list_sessions(self) -> list[SessionSummary]:
        """Readable sessions, newest change first; unreadable folders are skipped, not touched."""
        out: list[SessionSummary] = []
        self.skipped = []
        if not self.root.is_dir():
            return out
        for sub in self.root.iterdir():
            path = sub / storage.SESSION_FILE
            if not path.is_file():
                continue
            try:
                d = storage.read_session_file(path)
                updated = d.get("updated_unix")
                if not isinstance(updated, int | float):
                    updated = path.stat().st_mtime
                out.append(
                    SessionSummary(
                        sub,
                        str(d.get("esn", "")),
                        str(d.get("module", "")),
                        str(d.get("created_utc", "")),
                        float(updated),
                        len(d.get("captures", [])),
                        bool(d.get("closed", False)),
                    )
                )
            except (InspectionError, OSError, TypeError) as exc:
                self.skipped.append(str(exc))
                log.warning("session skipped: %s", exc)
                continue
        out.sort(key=lambda s: s.updated_unix, reverse=True)
        return out

    def open(self, folder: Path | str) -> Session:
        folder = Path(folder)
        if not folder.is_absolute() and not folder.exists():
            folder = self.root / folder
        return Session.load(folder)

    def reopen_last(self) -> Session | None:
        """The most recently changed session that was not closed (the one a crash left open)."""
        for s in self.list_sessions():
            if not s.closed:
                try:
                    return Session.load(s.folder)
                except InspectionError:
                    continue
        return None
