"""The ATI Net F/T's RDT stream as a transport (``drivers.transport``): sockets, and simulated boxes.

Each ``ati.netft`` device opens its own UDP socket (``drivers.netft``); there is no bus and no SYNC.
What the transport adds is the simulated box: a device whose ``host`` is a loopback address and
which has a ``simulated:`` section is answered by a simulated Net F/T box in this process
(``sim.netft_boxes``, ``sim_backends.netft_box``) reporting that simulated sensor's readings, one
record per control cycle, so that a lockstep run stays deterministic. The box binds a free port on
loopback and the device is pointed at it: parallel runs (a study's, a sweep's) never collide, and
the configured port is the one a box started by hand (``python -m sim_backends.netft_box``) uses. A
loopback device without ``simulated:`` talks to whatever listens there, such as that box.

A datagram sent on loopback is not always in the receiver's queue when ``sendto`` returns (the
kernel may deliver it a little later, more so on a loaded machine), so a read right after the box's
record could find only the last cycle's. With a simulated box, each read therefore waits for this
cycle's record (``receive_timeout_s`` at least ``SIMULATED_RECEIVE_TIMEOUT_S`` of wall time; the box
sends exactly one per cycle, so "a new record" is this cycle's): the sensor is read in the cycle it
is sampled, as over the CAN bus, and a lockstep run stays deterministic on a busy machine.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

from pydantic import BaseModel

from drivers.device import Device
from drivers.interfaces import Firmware
from drivers.netft import NetFTConfig
from drivers.registry import create_device
from drivers.transport import Issue, Network, Transport, is_loopback

#: the backend that runs simulated boxes (sim_backends.netft_box)
BOX_BACKEND = "sim.netft_boxes"
#: how long a read waits, at least, for a simulated box's record of this cycle (wall time, s)
SIMULATED_RECEIVE_TIMEOUT_S = 0.05



class NetFTTransport(Transport):
    """``ati.netft`` devices, each on its own UDP socket."""

    name: ClassVar[str] = "netft"

    @classmethod
    def carries(cls, config: BaseModel) -> bool:
        return isinstance(config, NetFTConfig)

    @classmethod
    def runs_simulated(cls, network: Network, device: str) -> bool:
        config = network.devices[device]
        return isinstance(config, NetFTConfig) and is_loopback(config.host) and device in network.simulated_backends

    @classmethod
    def check(cls, network: Network) -> list[Issue]:
        """Two devices at one box would each steal the other's records."""
        issues = []
        seen: dict[tuple[str, int], str] = {}
        for name, config in cls.devices(network).items():
            assert isinstance(config, NetFTConfig)
            if cls.runs_simulated(network, name):
                continue  # its simulated box gets a port of its own
            first = seen.setdefault((config.host, config.port), name)
            if first != name:
                issues.append((f"devices.{name}.port", f"{config.host}:{config.port} is device {first!r}'s box too: "
                                                       "one Net F/T box streams to one device"))
        return issues

    def __init__(self, network: Network, output_dir: Any = None) -> None:
        super().__init__(network, output_dir)
        self._ports: dict[str, int] = {}

    def build(self, simulated: Mapping[str, Device], open_endpoints: bool, resources: dict[str, Any]) -> None:
        if not simulated:
            return
        boxes = []
        for name in simulated:
            config = self.network.devices[name]
            assert isinstance(config, NetFTConfig)
            boxes.append({"device": name, "host": config.host, "counts_per_force": config.counts_per_force,
                          "counts_per_torque": config.counts_per_torque})
        firmware = create_device(BOX_BACKEND, "netft_boxes", {"boxes": boxes},
                                 {"simulated_devices": dict(simulated), **resources})
        if not isinstance(firmware, Firmware):
            raise TypeError(f"backend {BOX_BACKEND!r} is a {type(firmware).__name__}, not a Firmware")
        self.firmware = firmware
        self._ports = dict(getattr(firmware, "ports"))  # noqa: B009 - device name -> the port its box bound
        resources["netft_pump"] = getattr(firmware, "pump")  # noqa: B009 - a tare's wait makes the box answer

    def device_config(self, name: str, config: BaseModel) -> BaseModel:
        port = self._ports.get(name)
        if port is None or not isinstance(config, NetFTConfig):
            return config
        timeout_s = max(config.receive_timeout_s, SIMULATED_RECEIVE_TIMEOUT_S)
        return config.model_copy(update={"port": port, "receive_timeout_s": timeout_s})
