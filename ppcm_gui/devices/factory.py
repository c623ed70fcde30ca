"""``open_station``: the one place that turns configuration into a running drive station.

With the ``virtual`` interface it starts the embedded simulator (a ``StationNode`` driving a
``Plant``) on a private virtual channel, so parallel consoles and tests never cross-talk; with
any other python-can interface it opens the adapter and talks to real hardware. Either way the
caller gets a ``CanDriveStation`` and never needs to know which.
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass, field

import can

from ppcm_gui.config import Config
from ppcm_gui.devices import secoc
from ppcm_gui.devices.can_station import CanDriveStation


@dataclass
class StationHandle:
    """What ``open_station`` returns; ``close()`` releases everything in the right order."""

    station: CanDriveStation
    simulator: object | None  # the StationNode, or None on hardware
    description: str
    _buses: list[can.BusABC] = field(default_factory=list, repr=False)
    _closed: bool = field(default=False, repr=False)

    def close(self) -> None:
        """Driver first (stops its notifier), then the node's thread, then the buses."""
        if self._closed:
            return
        self._closed = True
        try:
            self.station.close()
        finally:
            try:
                if self.simulator is not None:
                    self.simulator.stop()  # type: ignore[attr-defined]
            finally:
                for bus in self._buses:
                    bus.shutdown()

    def __enter__(self) -> StationHandle:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_station(
    config: Config,
    *,
    interface: str | None = None,
    channel: str | None = None,
    bitrate: int | None = None,
    embedded_simulator: bool | None = None,
    seed: int = 0,
    sim_calibrated: bool = True,
    sim_rate_hz: float = 500.0,
) -> StationHandle:
    """Open the drive station described by ``config.can`` (arguments override it).

    ``embedded_simulator=None`` means "only for the virtual interface". With the simulator on a
    non-virtual interface (e.g. ``socketcan`` on a ``vcan`` channel) the node gets its own bus
    object on the same channel, like a second device on the wire.
    """
    iface = interface or config.can.interface
    chan = channel or config.can.channel
    rate = bitrate or config.can.bitrate
    if not isinstance(rate, int) or not 10_000 <= rate <= 8_000_000:
        raise ValueError(f"bitrate = {rate!r}: out of range, allowed [10000, 8000000]")
    simulate = iface == "virtual" if embedded_simulator is None else embedded_simulator
    if iface == "virtual" and simulate:
        chan = f"{chan}-{uuid.uuid4().hex[:8]}"
    buses: list[can.BusABC] = []
    node = None
    key = secoc.load_or_create_key()  # the robot's pairing key; the simulator gets the same
    try:
        if simulate:
            from ppcm_gui.devices.sim.plant import Plant
            from ppcm_gui.devices.sim.station_node import StationNode

            node_bus = can.Bus(interface=iface, channel=chan, bitrate=rate)
            buses.append(node_bus)
            plant = Plant(config, seed=seed, calibrated=sim_calibrated)
            node = StationNode(node_bus, plant, config, rate_hz=sim_rate_hz, seed=seed, key=key)
        bus = can.Bus(interface=iface, channel=chan, bitrate=rate)
        buses.append(bus)
        description = f"{iface}:{chan}" + (" (simulator)" if simulate else "")
        station = CanDriveStation(bus, config, description=description, key=key)
    except BaseException:
        for b in buses:
            b.shutdown()
        raise
    if node is not None:
        node.start()
    return StationHandle(station, node, description, buses)
