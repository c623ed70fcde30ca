"""The simulator in lock-step: console driver, station firmware and plant on one virtual clock.

No thread runs: the caller advances time and, once per control period, lets the console driver
receive (``poll``), runs its own control tick, and lets the station firmware handle what was
sent and run its period (``service``). Every frame still crosses a python-can bus and the real
codec, counters and CRCs, so what a lock-step run shows is what the threaded simulator does,
minus the host's scheduling: a fault campaign or a regression test gives the same result on a
quiet and on a loaded machine, and faster than real time.
"""

from __future__ import annotations

import uuid

import can

from ppcm_gui.core.config import Config
from ppcm_gui.devices.can_station import CanDriveStation
from ppcm_gui.devices.sim.plant import Plant
from ppcm_gui.devices.sim.station_node import StationNode

START_S = 100.0  # virtual time starts here (not 0: "never happened" stamps are -inf)


class VirtualClock:
    """A clock that moves only when told to; pass it wherever a ``clock`` callable goes."""

    def __init__(self, start: float = START_S) -> None:
        self.t = float(start)

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        if not dt >= 0.0:
            raise ValueError(f"dt = {dt!r}: out of range, allowed >= 0")
        self.t += dt


class LockstepSimulator:
    """Driver + node + plant on a private virtual channel and one :class:`VirtualClock`.

    ``station`` is the ordinary :class:`CanDriveStation` (without its notifier thread) and
    ``node`` the ordinary :class:`StationNode` (never started), so a ``ControlWorker`` built on
    ``station`` with ``clock=sim.clock`` runs unchanged. Per period call :meth:`receive`
    before the worker's tick and :meth:`respond` after it.
    """

    def __init__(
        self,
        config: Config,
        *,
        seed: int = 0,
        calibrated: bool = True,
        rate_hz: float | None = None,
        clock: VirtualClock | None = None,
    ) -> None:
        self.config = config
        self.clock = clock or VirtualClock()
        channel = f"lockstep-{uuid.uuid4().hex[:12]}"
        self._buses = [can.Bus(interface="virtual", channel=channel) for _ in range(2)]
        self.plant = Plant(config, seed=seed, calibrated=calibrated)
        self.node = StationNode(
            self._buses[0],
            self.plant,
            config,
            rate_hz=rate_hz or config.control.rate_hz,
            seed=seed,
            clock=self.clock,
        )
        self.description = f"virtual:{channel} (lock-step simulator)"
        self.station = CanDriveStation(
            self._buses[1],
            config,
            description=self.description,
            owns_bus=False,
            clock=self.clock,
            notifier=False,
        )
        self._closed = False

    @property
    def now(self) -> float:
        return self.clock.t

    def receive(self) -> None:
        """The console driver takes every frame the station sent so far."""
        self.station.poll()

    def respond(self) -> None:
        """The station handles what the console sent, and runs its period if it is due."""
        self.node.service(self.clock.t)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.station.close()
        for bus in self._buses:
            bus.shutdown()

    def __enter__(self) -> LockstepSimulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
