"""CAN transport: the frame database, E2E protection, buses, device proxies, SYNC, bus load.

One module per job:

- ``teleop.dbc``: every frame, its signals, scaling and units (the source of truth);
- ``catalog``: which frame carries what, per layout (classic CAN or CAN FD);
- ``protocol``: encoding and decoding through cantools; the never-raising decoder;
- ``e2e``: rolling counter and CRC, and the receiver-side checker;
- ``bus``: ``BusConfig`` (python-can's own arguments), ``CanPort`` (a shared endpoint), recording;
- ``link``: the receive pipeline, counters, clock and staleness of one proxy;
- ``proxies``: ``CanRobot``, ``CanForceSensor``, ``CanHeartTracker`` (backends ``can.*``);
- ``master``: ``CanMaster``, the per-cycle SYNC;
- ``busload``: utilization per bus and frame with worst-case bit stuffing.

The simulated firmware nodes that answer these proxies live in ``sim_backends.can_nodes``.
"""

from drivers.can.bus import BusConfig, BusOpenError, CanPort, open_bus, open_recorder
from drivers.can.busload import BusLoad, FrameLoad, FrameRate, bus_load, bus_loads, teleop_frames
from drivers.can.e2e import E2EChecker, RxStatus
from drivers.can.master import CanMaster
from drivers.can.protocol import DBC_PATH, DecodedFrame, FrameSpec, Protocol, default_protocol
from drivers.can.proxies import CanForceSensor, CanHeartTracker, CanRobot

__all__ = [
    "DBC_PATH",
    "BusConfig",
    "BusOpenError",
    "BusLoad",
    "CanForceSensor",
    "CanHeartTracker",
    "CanMaster",
    "CanPort",
    "CanRobot",
    "DecodedFrame",
    "E2EChecker",
    "FrameLoad",
    "FrameRate",
    "FrameSpec",
    "Protocol",
    "RxStatus",
    "bus_load",
    "bus_loads",
    "default_protocol",
    "open_bus",
    "open_recorder",
    "teleop_frames",
]
