"""Emulated drive station: the CAN node (firmware behaviour) and the plant (physics).

Control code never imports this package; it reaches the simulator only over CAN through
``ppcm_gui.devices.factory.open_station``.
"""

from ppcm_gui.devices.sim.plant import Plant, PlantFault
from ppcm_gui.devices.sim.station_node import StationNode, table_i_allows

__all__ = ["Plant", "PlantFault", "StationNode", "table_i_allows"]
