"""The counting service: blade counting and the survey on their own thread (no Qt).

The console's window owns one :class:`CountingService`. It takes the newest camera frame (it
never queues: a frame it had no time for is skipped, the phase step just gets larger), the
newest robot snapshot (is the probe still?) and the turning tool's state (cross-check of the
count against the tool's position), runs the :class:`~ppcm_gui.survey.counter.BladeCounter` and,
during a survey, the :class:`~ppcm_gui.survey.survey.BladeSurvey`. Widgets read
:meth:`CountingService.view`, an immutable snapshot; inspector actions (move the region,
sensitivity, zero blade, start a survey) are queued to the thread so the counter is only ever
touched there.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from ppcm_gui.devices.turning_tool import Direction, ToolState, TurningTool, TurningToolError
from ppcm_gui.survey.counter import BladeCounter, CountState, TrackingRegion
from ppcm_gui.survey.still import probe_still
from ppcm_gui.survey.survey import BladeSurvey, SurveyEvent

if TYPE_CHECKING:
    from ppcm_gui.core.snapshot import Snapshot
    from ppcm_gui.devices.camera import Frame

DISAGREE_BLADES = 0.5  # count and tool position further apart than this: shown as a disagreement


@dataclass(frozen=True, slots=True)
class CountView:
    """What the console shows: the count, why it is not counting, the cross-check."""

    count: CountState | None
    region: TrackingRegion
    sensitivity: float
    still: bool
    still_reason: str
    tool: ToolState | None
    tool_turns: float | None  # blades turned since the zero blade by the tool's position
    disagreement: float | None  # count - tool_turns, blades; None without a position
    surveying: bool
    captured: int  # blades captured by the survey (or already in the session)
    missing: tuple[int, ...]
    last_event: str
    frame_ms: float  # median counting cost per frame over the last 64 frames

    @property
    def disagrees(self) -> bool:
        return self.disagreement is not None and abs(self.disagreement) > DISAGREE_BLADES


class CountingService:
    """Runs counting (and a survey) on a daemon thread; all inputs are providers."""

    def __init__(
        self,
        frames: Callable[[], Frame | None],  # CameraThread.latest
        *,
        snapshot: Callable[[], Snapshot | None] = lambda: None,
        tool: TurningTool | None = None,
        counter: BladeCounter | None = None,
        require_still: bool = True,
        poll_s: float = 0.005,
    ) -> None:
        self._frames = frames
        self._snapshot = snapshot
        self.tool = tool
        self.counter = counter or BladeCounter()
        self.require_still = require_still
        self._poll = poll_s
        self._cmds: queue.SimpleQueue[Callable[[], None]] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._seq = -1
        self._zero_pos: float | None = None
        self._oriented = False
        self._survey: BladeSurvey | None = None
        self._last_event = ""
        self._costs: list[float] = []
        self.events: list[SurveyEvent] = []  # every survey event, oldest first (for tests/logs)
        self.error = ""
        self._view = self._make_view(None, (False, "not started"), None)

    # ----- life cycle
    def start(self) -> None:
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="blade-counter", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    def view(self) -> CountView:
        return self._view

    # ----- inspector actions (run on the counting thread)
    def set_region(self, region: TrackingRegion) -> None:
        self._cmds.put(lambda: self.counter.set_region(region))

    def set_sensitivity(self, value: float) -> None:
        self.counter.sensitivity = value  # validated here, in the caller's thread
        self._cmds.put(lambda: setattr(self.counter, "sensitivity", value))

    def set_blade_count(self, n: int | None) -> None:
        self._cmds.put(lambda: setattr(self.counter, "blade_count", n))

    def set_zero(self, blade: int = 0) -> None:
        """The blade now in the region is blade ``blade`` (0 = the marked zero blade)."""
        self._cmds.put(lambda: self._do_zero(blade))

    def start_survey(self, survey: BladeSurvey, rpm: float) -> None:
        """Zero blade = the blade in view now; turn forward at ``rpm``; capture every blade."""

        def go() -> None:
            self.counter.blade_count = survey.plan.blade_count
            self._survey = survey
            self._do_zero(0)
            if self.tool is not None:
                self.tool.set_speed(rpm)
                self.tool.set_direction(Direction.FORWARD)
                self.tool.start()
            self._last_event = "survey started"

        self._cmds.put(go)

    def cancel_survey(self) -> None:
        self._cmds.put(self._end_survey)

    def stop_tool(self) -> None:
        """Safe stop / e-stop: stop the spool now, from any thread, and end a survey."""
        if self.tool is not None:
            try:
                self.tool.stop()
            except TurningToolError as exc:
                self.error = str(exc)
        self._cmds.put(self._end_survey)

    # ----- the thread
    def _do_zero(self, blade: int) -> None:
        frame = self._frames()
        if frame is None:
            self._last_event = "zero blade: no video"
            return
        self.counter.set_zero(frame.image, frame.seq, blade=blade)
        self._oriented = False
        st = self._tool_state()
        self._zero_pos = None if st is None else st.position_deg
        self._last_event = f"blade {blade} set in the region"

    def _end_survey(self) -> None:
        if self._survey is not None and self.tool is not None:
            try:
                self.tool.stop()
            except TurningToolError as exc:
                self.error = str(exc)
        self._survey = None

    def _tool_state(self) -> ToolState | None:
        if self.tool is None:
            return None
        try:
            return self.tool.state()
        except TurningToolError as exc:
            self.error = str(exc)
            return None

    def _run(self) -> None:
        while not self._stop.is_set():
            while True:
                try:
                    self._cmds.get_nowait()()
                except queue.Empty:
                    break
                except Exception as exc:  # an inspector action must not kill counting
                    self.error = f"{type(exc).__name__}: {exc}"
            frame = self._frames()
            if frame is None or frame.seq == self._seq:
                self._stop.wait(self._poll)
                continue
            self._seq = frame.seq
            try:
                self._process(frame)
            except Exception as exc:  # keep counting; show the error
                self.error = f"{type(exc).__name__}: {exc}"

    def _process(self, frame: Frame) -> None:
        t0 = time.perf_counter()
        snap = self._snapshot()
        still = probe_still(snap) if self.require_still else (True, "")
        state = self.counter.update(frame.image, frame.seq, still=still[0])
        self._costs = [*self._costs[-63:], time.perf_counter() - t0]
        tool = self._tool_state()
        if state.locked and not self._oriented and tool is not None and tool.running:
            # Forward is the tool's forward, whichever way the spool turned while learning.
            self.counter.orient(tool.direction.sign)
            self._oriented = True
            state = self.counter.state if self.counter.state is not None else state
        if self._survey is not None:
            for ev in self._survey.feed(frame.image, state, snap):
                self.events.append(ev)
                if ev.kind == "captured":
                    self._last_event = f"blade {ev.blade} captured"
                else:
                    self._last_event = f"survey done, {len(ev.missing)} missing"
                    self._end_survey()
        self._view = self._make_view(state, still, tool)

    def _make_view(
        self, state: CountState | None, still: tuple[bool, str], tool: ToolState | None
    ) -> CountView:
        tool_turns = disagreement = None
        n = self.counter.blade_count
        if tool is not None and tool.position_deg is not None and self._zero_pos is not None and n:
            tool_turns = (tool.position_deg - self._zero_pos) * n / 360.0
            if state is not None and state.locked:
                disagreement = state.turns - self.counter.reference_blade - tool_turns
        sv = self._survey
        costs = sorted(self._costs)
        return CountView(
            count=state,
            region=self.counter.region,
            sensitivity=self.counter.sensitivity,
            still=still[0],
            still_reason=still[1],
            tool=tool,
            tool_turns=tool_turns,
            disagreement=disagreement,
            surveying=sv is not None,
            captured=0 if sv is None else len(sv.captured),
            missing=() if sv is None else sv.missing(),
            last_event=self._last_event,
            frame_ms=1e3 * costs[len(costs) // 2] if costs else math.nan,
        )
