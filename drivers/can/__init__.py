"""CAN driver: sensor and amplifier nodes on a CAN bus through python-can (any interface), the
message layout in config/avis.dbc encoded with cantools, a checksum and rolling counter in
every frame, and the bus budget of each layout (docs/can.md)."""
from avis.drivers.can.budget import BusBudget, budget, classic_frame_bits, fd_frame_time_s
from avis.drivers.can.driver import CanDriver, CanLinkStats, CanSettings
from avis.drivers.can.protocol import DBC_PATH, CanLayout, FrameError, FrameSpec, crc8_j1850, load_database, load_layout

__all__ = ["BusBudget", "budget", "classic_frame_bits", "fd_frame_time_s", "CanDriver", "CanLinkStats",
           "CanSettings", "DBC_PATH", "CanLayout", "FrameError", "FrameSpec", "crc8_j1850", "load_database",
           "load_layout"]
