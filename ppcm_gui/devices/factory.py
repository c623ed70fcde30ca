"""``open_station``: the one place that turns configuration into a running drive station.

With the ``virtual`` interface it starts the embedded simulator (a ``StationNode`` driving a
``Plant``) on a private virtual channel, so parallel consoles and tests never cross-talk; with
any other python-can interface it opens the adapter and talks to real hardware. Either way the
caller gets a ``CanDriveStation`` and never needs to know which.
"""

from __future__ import annotations

import errno
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import can

from ppcm_gui.core.config import Config
from ppcm_gui.core.registry import LazyRegistry
from ppcm_gui.devices import secoc
from ppcm_gui.devices.can_station import CanDriveStation

#: The embedded simulator's parts, imported only when a station spec asks for the simulator.
SIMULATOR = LazyRegistry(
    "simulator part",
    {
        "plant": "ppcm_gui.devices.sim.plant:Plant",
        "node": "ppcm_gui.devices.sim.station_node:StationNode",
        "process": "ppcm_gui.devices.sim.station_process:open_station_process",
    },
)


class StationOpenError(RuntimeError):
    """The bus or adapter cannot be opened; the message is one line: what failed, what to try."""


class BitrateError(StationOpenError, ValueError):
    """The bitrate is out of range (also a ValueError: it is a bad argument)."""


_TRY_SIM = "or try --interface virtual for the embedded simulator"


def explain_bus_error(exc: BaseException, interface: str, channel: str, bitrate: int) -> str:
    """One line naming the adapter that failed, python-can's reason and what to try."""
    what = f"cannot open CAN interface {interface!r} channel {channel!r}"
    reason = " ".join(str(exc).split()).rstrip(".") or type(exc).__name__
    if isinstance(exc, can.CanInterfaceNotImplementedError) and "Unknown interface" in reason:
        known = ", ".join(sorted(can.VALID_INTERFACES))
        return f"unknown python-can interface {interface!r}; try one of: {known}"
    if "library" in reason.lower() or isinstance(
        exc, can.CanInterfaceNotImplementedError | ImportError
    ):
        return (
            f"{what}: {reason}; install the adapter vendor's driver library "
            f"(for pcan: PCAN-Basic), {_TRY_SIM}"
        )
    code = getattr(exc, "errno", None)
    if code == errno.EAFNOSUPPORT:
        return (
            f"{what}: SocketCAN is not available in this kernel ({reason}); load it with "
            f"'sudo modprobe can_raw', {_TRY_SIM}"
        )
    if code in (errno.ENODEV, errno.ENXIO) or "no such device" in reason.lower():
        return (
            f"{what}: no such device ({reason}); check 'ip link show {channel}' and bring it up "
            f"with 'sudo ip link set {channel} up type can bitrate {bitrate}', {_TRY_SIM}"
        )
    return (
        f"{what} at {bitrate} bit/s: {reason}; check the adapter, channel and bitrate, {_TRY_SIM}"
    )


def _bus(interface: str, channel: str, bitrate: int) -> can.BusABC:
    try:
        return can.Bus(interface=interface, channel=channel, bitrate=bitrate)
    except (can.CanError, OSError, ImportError, ValueError, TypeError) as exc:
        raise StationOpenError(explain_bus_error(exc, interface, channel, bitrate)) from exc


class RunningSimulator(Protocol):
    """What the handle needs of the simulator it started: the node or the station process."""

    def stop(self) -> None: ...


@dataclass
class StationHandle:
    """What ``open_station`` returns; ``close()`` releases everything in the right order."""

    station: CanDriveStation
    simulator: RunningSimulator | None  # StationNode / station process, None on hardware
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
                    self.simulator.stop()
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
    sim_process: bool = False,
    receive_in_loop: bool = False,
) -> StationHandle:
    """Open the drive station described by ``config.can`` (arguments override it).

    ``embedded_simulator=None`` means "only for the virtual interface". With the simulator on a
    non-virtual interface (e.g. ``socketcan`` on a ``vcan`` channel) the node gets its own bus
    object on the same channel, like a second device on the wire. ``sim_process`` runs the
    simulator in a process of its own on the ``ppcm-ipc`` transport (``sim/station_process``),
    so its plant solve never shares the control loop's interpreter. ``receive_in_loop``: the
    driver has no receive thread; the control loop drains the bus at the start of each tick
    (``CanDriveStation.poll``), so no thread competes with the loop for the interpreter. An
    adapter that cannot be opened raises :class:`StationOpenError` with a one-line reason and
    what to try.
    """
    iface = interface or config.can.interface
    chan = channel or config.can.channel
    rate = bitrate or config.can.bitrate
    if not isinstance(rate, int) or not 10_000 <= rate <= 8_000_000:
        raise BitrateError(
            f"bitrate = {rate!r}: out of range, allowed [10000, 8000000] bit/s; "
            "try --bitrate 1000000 (or the adapter's configured rate)"
        )
    simulate = iface == "virtual" if embedded_simulator is None else embedded_simulator
    if simulate and sim_process and iface == "virtual":
        open_process: Callable[..., StationHandle] = SIMULATOR.load("process")
        return open_process(
            config,
            seed=seed,
            sim_calibrated=sim_calibrated,
            sim_rate_hz=sim_rate_hz,
            bitrate=rate,
            notifier=not receive_in_loop,
        )
    if iface == "virtual" and simulate:
        chan = f"{chan}-{uuid.uuid4().hex[:8]}"
    buses: list[can.BusABC] = []
    node = None
    key = secoc.load_or_create_key()  # the robot's pairing key; the simulator gets the same
    try:
        if simulate:
            Plant, StationNode = SIMULATOR.load("plant"), SIMULATOR.load("node")
            node_bus = _bus(iface, chan, rate)
            buses.append(node_bus)
            plant = Plant(config, seed=seed, calibrated=sim_calibrated)
            node = StationNode(node_bus, plant, config, rate_hz=sim_rate_hz, seed=seed, key=key)
        bus = _bus(iface, chan, rate)
        buses.append(bus)
        description = f"{iface}:{chan}" + (" (simulator)" if simulate else "")
        station = CanDriveStation(
            bus, config, description=description, notifier=not receive_in_loop, key=key
        )
    except BaseException:
        for b in buses:
            b.shutdown()
        raise
    if node is not None:
        node.start()
    return StationHandle(station, node, description, buses)
