"""What the console's survey dock drives: the turning tool and the counting service (no Qt).

The window owns one :class:`SurveyConsole`; the dock calls its methods and shows
:meth:`SurveyConsole.status`. Every safe stop and e-stop of the console calls
:meth:`SurveyConsole.safe_stop`, which stops the spool at once (from the GUI thread; the tool
drivers are thread-safe) and ends a survey.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from ppcm_gui.devices.turning_tool import (
    MAX_RPM,
    MIN_RPM,
    Direction,
    ToolState,
    TurningTool,
    TurningToolError,
)
from ppcm_gui.inspection import CaptureRecord, Session
from ppcm_gui.survey.capture import survey_capture
from ppcm_gui.survey.counter import BladeCounter, TrackingRegion
from ppcm_gui.survey.coverage import StageCoverage, stage_coverage
from ppcm_gui.survey.service import CountingService, CountView
from ppcm_gui.survey.survey import BladeSurvey, SurveyPlan

if TYPE_CHECKING:
    from ppcm_gui.core.snapshot import Snapshot
    from ppcm_gui.devices.camera import Frame
    from ppcm_gui.devices.sim.scene import Scene

# Re-exported for the survey dock: widgets reach the tool only through this console.
__all__ = ["MAX_RPM", "MIN_RPM", "Direction", "SurveyConsole", "SurveyStatus", "open_turning_tool"]


@dataclass(frozen=True, slots=True)
class SurveyStatus:
    tool: ToolState | None
    count: CountView

    def status_bar_text(self) -> str:
        """The one-line status-bar field: tool state, blade number, disagreement."""
        parts = ["turning tool: none" if self.tool is None else self.tool.label()]
        c = self.count.count
        if c is not None and c.locked:
            parts.append(f"blade {c.blade}")
        elif c is not None and c.fault:
            parts.append(f"counter: {c.fault}")
        if self.count.disagrees:
            parts.append(f"COUNT DISAGREES WITH TOOL by {self.count.disagreement:+.1f} blades")
        return "  |  ".join(parts)


class SurveyConsole:
    def __init__(
        self,
        frames: Callable[[], Frame | None],
        snapshot: Callable[[], Snapshot | None],
        *,
        scene: Callable[[], Scene | None] = lambda: None,
        tool_factory: Callable[[str, Scene | None], TurningTool] | None = None,
    ) -> None:
        self._scene = scene
        self._frames, self._snapshot = frames, snapshot
        self._factory = tool_factory or open_turning_tool
        self.tool: TurningTool | None = None
        self.service = CountingService(frames, snapshot=snapshot, counter=BladeCounter())
        self.service.start()

    # ----- tool
    def connect_tool(self, spec: str) -> str:
        """``sim`` (turns the simulated endoscope's rotors) or a serial port / pyserial URL."""
        self.disconnect_tool()
        tool = self._factory(spec, self._scene())
        tool.connect()
        self.tool = self.service.tool = tool
        return tool.description

    def disconnect_tool(self) -> None:
        tool, self.tool = self.tool, None
        self.service.tool = None
        if tool is not None:
            tool.close()

    def _need(self) -> TurningTool:
        if self.tool is None:
            raise TurningToolError("no turning tool connected")
        return self.tool

    def run(self, rpm: float, direction: Direction) -> None:
        tool = self._need()
        tool.set_speed(rpm)
        tool.set_direction(direction)
        tool.start()

    def jog(self, blades: int, blade_count: int, rpm: float) -> None:
        tool = self._need()
        tool.set_speed(rpm)
        tool.index(blades, blade_count)

    def stop(self) -> None:
        self.service.stop_tool()

    def safe_stop(self) -> None:
        """Every safe stop and e-stop: the spool stops now, a survey ends."""
        self.service.stop_tool()

    # ----- counter and survey
    def set_region(self, region: TrackingRegion) -> None:
        self.service.set_region(region)

    def set_sensitivity(self, value: float) -> None:
        self.service.set_sensitivity(value)

    def set_zero(self, blade_count: int | None, blade: int = 0) -> None:
        self.service.set_blade_count(blade_count)
        self.service.set_zero(blade)

    def start_survey(self, session: Session, plan: SurveyPlan, rpm: float) -> BladeSurvey:
        self._need()
        survey = BladeSurvey(session, plan)
        self.service.start_survey(survey, rpm)
        return survey

    def capture_blade_in_view(self, session: Session, plan: SurveyPlan) -> CaptureRecord:
        """Re-shoot: capture the newest frame as the counted blade in the region (after
        indexing to a missing blade), named and stored like a survey capture."""
        count = self.service.view().count
        if count is None or not count.locked or count.fault:
            raise TurningToolError("capture blade: the counter is not counting (zero blade?)")
        frame = self._frames()
        if frame is None:
            raise TurningToolError("capture blade: no camera frame")
        blade = count.passes % plan.blade_count
        return survey_capture(
            session,
            frame.image,
            self._snapshot(),
            stage=plan.stage,
            blade=blade,
            location=plan.location,
            survey={
                "blade_count": plan.blade_count,
                "turns": count.turns,
                "phase": count.phase,
                "frame": count.frame,
                "reshoot": True,
            },
        )

    def cancel_survey(self) -> None:
        self.service.cancel_survey()

    def coverage(self, session: Session | None, stage: str, blade_count: int) -> StageCoverage:
        if session is None:
            raise ValueError("no session")
        return stage_coverage(session, stage, blade_count)

    def status(self) -> SurveyStatus:
        view = self.service.view()
        return SurveyStatus(view.tool, view)

    def close(self) -> None:
        try:
            self.disconnect_tool()
        finally:
            self.service.stop()


def open_turning_tool(spec: str, scene: Scene | None = None) -> TurningTool:
    """A tool for a connect string: ``sim`` needs the simulated endoscope's scene."""
    spec = spec.strip()
    if spec == "sim":
        if scene is None:
            raise TurningToolError("sim turning tool: the camera is not the simulated endoscope")
        from ppcm_gui.devices.sim.turning import SimulatedTurningTool, SpoolRotation

        return SimulatedTurningTool(SpoolRotation(scene))
    if not spec:
        raise TurningToolError("turning tool: enter 'sim' or a serial port such as /dev/ttyUSB0")
    from ppcm_gui.devices.serial_turning_tool import SerialTurningTool

    return SerialTurningTool(spec)
