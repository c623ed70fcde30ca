"""Session start-up: ``Session.load`` and ``SessionStore.list_sessions`` of large sessions.

A session of N captures is built as the console leaves it on disk (session.json listing N
captures, one PNG and one sidecar per capture, copies of one real capture). Timed: loading it
(parse + validation + the crash-recovery scan of the folder) and listing the store. Baseline,
in the same process: ``json.loads`` of the same session.json bytes, the floor any loader pays.
Also a hostile session.json of 200k records (issue 13: 38 s at start-up), which the bounds
(``MAX_SESSION_BYTES``, ``MAX_CAPTURES``) now refuse before parsing.
Run: ``.venv/bin/python benchmarks/bench_session.py [N ...]`` (default 1000 5000 20000).
"""

from __future__ import annotations

import json
import shutil
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ppcm_gui.inspection import SESSION_FILE, InspectionError, Session, SessionInfo, SessionStore

REPEATS = 5


def median_s(fn: Callable[[], object], repeats: int = REPEATS) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def build(root: Path, n: int, *, files: bool = True) -> Path:
    """A session folder with ``n`` listed captures (and their files when ``files``)."""
    session = SessionStore(root).create(SessionInfo("ESN123", "HPC", "3", 17, "LE", "bench"))
    image = np.random.default_rng(1).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    first = session.capture(image)
    data = json.loads((session.folder / SESSION_FILE).read_text())
    template = dict(data["captures"][0])
    sidecar = (session.folder / first.sidecar).read_text()
    records = []
    for k in range(n):
        stem = f"ESN123_HPC_stg3_B{k % 100:03d}_LE_{k + 1:04d}"
        records.append({**template, "image": f"{stem}.png", "sidecar": f"{stem}.json"})
        if files and k:
            shutil.copyfile(session.folder / first.image, session.folder / f"{stem}.png")
            (session.folder / f"{stem}.json").write_text(sidecar.replace(first.image, stem))
    if files:
        (session.folder / first.image).rename(session.folder / records[0]["image"])
        (session.folder / first.sidecar).rename(session.folder / records[0]["sidecar"])
    data["captures"] = records
    (session.folder / SESSION_FILE).write_text(json.dumps(data, indent=2, sort_keys=True))
    return session.folder


def main(sizes: list[int]) -> None:
    print(f"{'captures':>9} {'json.loads ms':>14} {'load ms':>9} {'ratio':>6} {'list ms':>8}")
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            root = Path(tmp) / f"n{n}"
            folder = build(root, n)
            raw = (folder / SESSION_FILE).read_bytes()
            base = median_s(lambda raw=raw: json.loads(raw))
            load = median_s(lambda folder=folder: Session.load(folder))
            listing = median_s(lambda root=root: SessionStore(root).list_sessions())
            assert len(Session.load(folder).captures) == n
            print(
                f"{n:>9} {base * 1e3:>14.1f} {load * 1e3:>9.1f} {load / base:>6.1f} "
                f"{listing * 1e3:>8.1f}"
            )
        hostile = build(Path(tmp) / "hostile", 200_000, files=False)

        def refuse() -> str:
            try:
                Session.load(hostile)
            except InspectionError as exc:
                return f"refused: {str(exc)[-70:]}"
            return "loaded (no bound)"

        t = median_s(refuse, 3)
        print(f"200k records: {t * 1e3:.1f} ms, {refuse()}")


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [1000, 5000, 20000])
