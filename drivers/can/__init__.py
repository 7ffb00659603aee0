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

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from drivers.can.bus import BusConfig, BusOpenError, CanPort, open_bus, open_recorder
    from drivers.can.busload import BusLoad, FrameLoad, FrameRate, bus_load, bus_loads, teleop_frames
    from drivers.can.e2e import E2EChecker, RxStatus
    from drivers.can.master import CanMaster
    from drivers.can.protocol import DBC_PATH, DecodedFrame, FrameSpec, Protocol, default_protocol
    from drivers.can.proxies import CanForceSensor, CanHeartTracker, CanRobot

#: where each name of this package is defined: imported when first used, so that a run without a
#: bus (its configuration names ``BusConfig``, ``BusLoad``) does not import python-can and cantools
_SOURCES = {
    "BusConfig": "drivers.can.config",
    "BusOpenError": "drivers.can.bus",
    "CanPort": "drivers.can.bus",
    "open_bus": "drivers.can.bus",
    "open_recorder": "drivers.can.bus",
    "BusLoad": "drivers.can.busload",
    "FrameLoad": "drivers.can.busload",
    "FrameRate": "drivers.can.busload",
    "bus_load": "drivers.can.busload",
    "bus_loads": "drivers.can.busload",
    "teleop_frames": "drivers.can.busload",
    "E2EChecker": "drivers.can.e2e",
    "RxStatus": "drivers.can.e2e",
    "CanMaster": "drivers.can.master",
    "DBC_PATH": "drivers.can.protocol",
    "DecodedFrame": "drivers.can.protocol",
    "FrameSpec": "drivers.can.protocol",
    "Protocol": "drivers.can.protocol",
    "default_protocol": "drivers.can.protocol",
    "CanForceSensor": "drivers.can.proxies",
    "CanHeartTracker": "drivers.can.proxies",
    "CanRobot": "drivers.can.proxies",
}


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


def __getattr__(name: str) -> Any:
    source = _SOURCES.get(name)
    if source is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(source), name)
    globals()[name] = value
    return value
