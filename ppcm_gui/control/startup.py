"""The one start-up path: a station spec in, a running station and control worker out.

The console (in-process mode), headless runs and the control child process all start here, so
they share one calibration rule (:func:`starts_calibrated`): **hardware starts uncalibrated**
(nobody knows the backbone is straight until the operator calibrates), the simulator starts as
its spec says (calibrated unless ``--uncalibrated``: its plant really powers up straight).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from ppcm_gui.control.worker import ControlWorker, TickRecord
from ppcm_gui.core.config import Config
from ppcm_gui.devices.factory import StationHandle, open_station


@dataclass(frozen=True, slots=True)
class StationSpec:
    """Which station to open and how the simulator powers up (``None``: from the config)."""

    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = None
    #: ``None``: the embedded simulator on the ``virtual`` interface only; False treats any bus
    #: as hardware (a station another program serves on the same bus)
    embedded_simulator: bool | None = None
    seed: int = 0
    sim_calibrated: bool = True
    sim_process: bool = False  # the simulator in a process of its own (ppcm-ipc)
    receive_in_loop: bool = False  # the loop drains the bus itself, no receive thread

    def open_args(self) -> dict[str, Any]:
        """Keyword arguments of :func:`ppcm_gui.devices.factory.open_station`."""
        return {
            "interface": self.interface,
            "channel": self.channel,
            "bitrate": self.bitrate,
            "embedded_simulator": self.embedded_simulator,
            "seed": self.seed,
            "sim_calibrated": self.sim_calibrated,
            "sim_process": self.sim_process,
            "receive_in_loop": self.receive_in_loop,
        }


def starts_calibrated(spec: StationSpec, on_simulator: bool) -> bool:
    """The calibration rule of every start-up path: hardware never starts calibrated."""
    return on_simulator and spec.sim_calibrated


class _Worker(Protocol):
    def start(self) -> None: ...
    def stop(self, timeout: float = ...) -> None: ...


OnTick = Callable[[TickRecord], None]


@dataclass
class RunningStation:
    """An open station and its started worker; ``stop()`` holds the robot, then frees the bus."""

    handle: StationHandle
    worker: Any  # a ControlWorker, or what the injected ``make_worker`` built

    @property
    def on_simulator(self) -> bool:
        return self.handle.simulator is not None

    def stop(self, timeout: float = 2.0) -> None:
        try:
            self.worker.stop(timeout)  # holds the grippers, stops the motors
        finally:
            self.handle.close()


def start_station(
    config: Config,
    spec: StationSpec,
    *,
    on_tick_for: Callable[[StationHandle], OnTick | None] | None = None,
    realtime: bool = False,
    opener: Callable[..., StationHandle] = open_station,
    make_worker: Callable[..., _Worker] = ControlWorker,
) -> RunningStation:
    """Open the station, build the worker by the calibration rule, start its loop.

    ``on_tick_for`` builds the per-tick callback once the station is known (a recorder that
    samples the simulator's ground truth needs the simulator). ``opener`` and ``make_worker``
    are injectable for the console's tests. Whatever fails after the station opened closes it.
    """
    handle = opener(config, **spec.open_args())
    try:
        kwargs: dict[str, Any] = {}
        on_tick = on_tick_for(handle) if on_tick_for is not None else None
        if on_tick is not None:
            kwargs["on_tick"] = on_tick
        if realtime:
            kwargs["realtime"] = True
        worker = make_worker(
            config,
            handle.station,
            backend=handle.description,
            calibrated=starts_calibrated(spec, handle.simulator is not None),
            **kwargs,
        )
        worker.start()
    except BaseException:
        handle.close()
        raise
    return RunningStation(handle, worker)
