"""A report written in a background thread, so the console stays live meanwhile (no Qt).

A report embeds every capture (thousands of PNGs in a large session); written on the GUI
thread it froze the console for its duration. The job works on a copy of the session's
index, so captures taken meanwhile change neither the report nor the job. Callbacks run in the
job's thread: a GUI forwards them through queued signals.
"""

from __future__ import annotations

import contextlib
import dataclasses
import threading
from collections.abc import Callable
from pathlib import Path

from ppcm_gui.inspection.fields import InspectionError
from ppcm_gui.inspection.session import Session

KINDS = ("html", "pdf")
Writer = Callable[..., Path]  # (session, path, progress=...) -> the written file


class ReportJob:
    """Write one report (``kind`` html or pdf) off the caller's thread.

    ``on_progress(done, total)`` per capture; ``on_done(path, error)`` once, with the written
    path or the reason it failed (``error`` "" on success).
    """

    def __init__(
        self,
        session: Session,
        kind: str,
        path: Path | str | None = None,
        *,
        on_progress: Callable[[int, int], None] | None = None,
        on_done: Callable[[Path | None, str], None] | None = None,
        pdf_writer: Writer | None = None,
    ) -> None:
        """``pdf_writer`` prints the PDF (it needs Qt: the console passes
        :func:`ppcm_gui.widgets.report_pdf.write_report_pdf`)."""
        if kind not in KINDS:
            raise InspectionError(f"report kind = {kind!r}: allowed {', '.join(KINDS)}")
        if kind == "pdf" and pdf_writer is None:
            raise InspectionError("report kind = 'pdf': needs a PDF writer (printed with Qt)")
        self._pdf_writer = pdf_writer
        self.session = dataclasses.replace(session, captures=list(session.captures))
        self.kind = kind
        self.path = Path(path) if path is not None else None
        self._on_progress = on_progress
        self._on_done = on_done
        self.result: Path | None = None
        self.error = ""
        self._thread = threading.Thread(target=self._run, name=f"report-{kind}", daemon=True)

    def start(self) -> ReportJob:
        self._thread.start()
        return self

    def join(self, timeout: float | None = None) -> bool:
        """Wait for the job; True when it has finished."""
        self._thread.join(timeout)
        return not self._thread.is_alive()

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def _progress(self, done: int, total: int) -> None:
        if self._on_progress is not None:
            with contextlib.suppress(RuntimeError):  # the GUI that listened may be gone
                self._on_progress(done, total)

    def _run(self) -> None:
        from ppcm_gui.inspection import report  # looked up now: tests replace its writer

        write = report.write_report if self._pdf_writer is None else self._pdf_writer
        try:
            self.result = write(self.session, self.path, progress=self._progress)
        except Exception as exc:  # the thread's boundary: every failure is reported, none lost
            self.error = f"{self.kind.upper()} report failed: {exc}"
        if self._on_done is not None:
            with contextlib.suppress(RuntimeError):
                self._on_done(self.result, self.error)
