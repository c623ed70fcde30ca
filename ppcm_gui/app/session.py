"""The console's station and control worker: (re)connect, simulator calls, the fault menu.

The app owns the station handle and the control worker and the order they start and stop in;
the window only sees the bridge. The simulator's fault-injection menu is built here from the
session, never by a widget.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import TYPE_CHECKING

from ppcm_gui.app.options import ConsoleOptions

if TYPE_CHECKING:
    from ppcm_gui.control.startup import StationSpec

log = logging.getLogger("ppcm_gui")


class Session:
    """Station handle + control worker, (re)connectable; attaches the worker to the bridge.

    In process mode (the default unless ``options.in_process`` or a factory is injected) the
    worker is a :class:`WorkerProcess` that owns the station, and ``handle`` stays None.
    """

    def __init__(
        self,
        config,
        options: ConsoleOptions,
        bridge,
        *,
        open_station: Callable | None = None,
        make_worker: Callable | None = None,
    ) -> None:
        self.config = config
        self.options = options
        self.bridge = bridge
        self._open_station = open_station
        self._make_worker = make_worker
        self.in_process = options.in_process or open_station is not None or make_worker is not None
        self.handle = None
        self.worker = None
        # the console's endoscope scene (set by the app; None: not a simulated endoscope)
        self.camera_scene: Callable[[], str | None] = lambda: None
        self.world = "none"  # the scene the connected simulator's plant is in

    @property
    def connected(self) -> bool:
        return self.worker is not None

    @property
    def simulator(self):
        """The in-process StationNode, or None (hardware, process mode, disconnected)."""
        return None if self.handle is None else getattr(self.handle, "simulator", None)

    @property
    def has_simulator(self) -> bool:
        if self.handle is not None:
            return self.simulator is not None
        return bool(getattr(self.worker, "has_simulator", False))

    @property
    def description(self) -> str:
        if self.handle is not None:
            return self.handle.description
        return getattr(self.worker, "description", "")

    def simulator_call(self, name: str, *args, **kwargs):
        """An allow-listed simulator method, in this process or in the control process."""
        from ppcm_gui.control.process import check_simulator_call

        check_simulator_call(name)
        if self.handle is None and self.worker is not None and self.has_simulator:
            return self.worker.simulator_call(name, *args, **kwargs)
        sim = self.simulator
        if sim is None:
            raise RuntimeError("not connected to the simulator")
        return getattr(sim, name)(*args, **kwargs)

    def simulator_query(self, name: str, timeout: float):
        """A ground-truth read for another thread (the camera's), bounded by ``timeout`` in
        process mode; raises when there is no simulator (the caller falls back)."""
        from ppcm_gui.control.process import check_simulator_call

        check_simulator_call(name)
        worker, handle = self.worker, self.handle  # disconnect() may clear them meanwhile
        if handle is None and worker is not None and self.has_simulator:
            return worker.simulator_call(name, timeout=timeout)
        sim = None if handle is None else getattr(handle, "simulator", None)
        if sim is None:
            raise RuntimeError("not connected to the simulator")
        return getattr(sim, name)()

    @property
    def on_simulator_interface(self) -> bool:
        """The station will be the embedded simulator (python-can's ``virtual`` interface)."""
        return (self.options.interface or self.config.can.interface) == "virtual"

    def world_scene(self) -> str:
        """The embedded simulator's world: ``--scene``, else the config's ``sim.scene``, else
        the scene the simulated endoscope shows ("none": free space)."""
        if self.options.scene is not None:
            return self.options.scene
        if self.config.sim.scene != "none":
            return str(self.config.sim.scene)
        return self.camera_scene() or "none"

    def station_config(self):
        """The config the station and the worker start with. On the embedded simulator the
        plant lives in :meth:`world_scene` and the clearance guard keeps clear of the same
        engine (unless the config names its own): a robot that passes through the blades the
        endoscope shows, with no clearance on screen, teaches an operator nothing."""
        from dataclasses import replace

        cfg = self.config
        if not self.on_simulator_interface:
            return cfg
        scene = self.world_scene()
        guard = cfg.guard
        if guard.engine_model == "none" and scene != "none":
            guard = replace(guard, engine_model=scene)
        return replace(cfg, sim=replace(cfg.sim, scene=scene), guard=guard)

    def connect(self) -> None:
        if self.worker is not None:
            return
        config = self.station_config()
        if not self.in_process:
            self._connect_process(config)
            self.world = config.sim.scene
            return
        from ppcm_gui.control.startup import start_station

        running = start_station(config, self._spec(), **self._injected)
        self.world = config.sim.scene
        self.handle, self.worker = running.handle, running.worker
        self.bridge.attach(running.worker)

    def _spec(self) -> StationSpec:
        """The station the options ask for (the one start-up path builds it)."""
        from ppcm_gui.control.startup import StationSpec

        o = self.options
        return StationSpec(
            interface=o.interface,
            channel=o.channel,
            bitrate=o.bitrate,
            seed=o.seed,
            sim_calibrated=o.sim_calibrated,
        )

    @property
    def _injected(self) -> dict[str, Callable]:
        """The tests' station opener / worker factory, when given."""
        out: dict[str, Callable] = {}
        if self._open_station is not None:
            out["opener"] = self._open_station
        if self._make_worker is not None:
            out["make_worker"] = self._make_worker
        return out

    def _connect_process(self, config) -> None:
        from ppcm_gui.control.process import WorkerProcess

        worker = WorkerProcess(config, self._spec(), nice=self.options.child_nice)
        worker.start()  # blocks until the child's loop runs (about a second), as opening does
        self.worker = worker
        self.bridge.attach(worker)

    def disconnect(self) -> None:
        """Stop the loop (it holds the robot), then release the bus; idempotent."""
        worker, handle = self.worker, self.handle
        self.worker = self.handle = None
        self.world = "none"
        self.bridge.detach()
        try:
            if worker is not None:
                worker.stop(2.0)
        finally:
            if handle is not None:
                handle.close()


def connect_failure_text(exc: BaseException) -> str:
    """One line for a failed connect: the adapter's own explanation, else type and message."""
    from ppcm_gui.devices.factory import StationOpenError

    text = " ".join(str(exc).split())
    if isinstance(exc, StationOpenError) or (text and type(exc).__name__ == "StationOpenError"):
        return text
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def fault_actions(session: Session, notify: Callable[[str], None]):
    """Simulator menu entries for the plant's faults (empty on hardware)."""
    if not session.has_simulator:
        return []
    try:
        from ppcm_gui.devices.sim.plant import PlantFault
    except ImportError:
        return []
    per_tendon = {"TENDON_BREAK", "SENSOR_STUCK", "SENSOR_DROPPED"}

    def inject(fault, tendon=None):
        def run() -> None:
            if not session.has_simulator:
                notify("not connected to the simulator")
                return
            try:
                session.simulator_call("inject_plant_fault", fault, tendon)
            except Exception as exc:
                notify(f"injection refused: {exc}")
                return
            where = f" on tendon {tendon + 1}" if tendon is not None else ""
            notify(f"simulator: injected {fault.value}{where}")

        return run

    def clear_all() -> None:
        if not session.has_simulator:
            return
        try:
            for fault in PlantFault:
                session.simulator_call("clear_plant_fault", fault)
        except Exception as exc:
            notify(f"clearing refused: {exc}")
            return
        notify("simulator: all injected faults cleared")

    actions: list[tuple[str, Callable]] = []
    for fault in PlantFault:
        if fault.name in per_tendon:
            for t in range(9):
                actions.append((f"{fault.value.capitalize()}: tendon {t + 1}", inject(fault, t)))
        elif fault.name == "MOTOR_STALL":
            actions.append(("Motor stall: ballscrew", inject(fault, None)))
            actions.append(("Motor stall: tendon 1", inject(fault, 0)))
        else:
            actions.append((fault.value.capitalize(), inject(fault, None)))
        actions.append(("-", lambda: None))
    actions.append(("Clear all injected faults", clear_all))
    return actions
