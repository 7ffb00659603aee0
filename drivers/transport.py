"""Transports: how the host reaches its devices, assembled behind one interface.

A transport is one kind of link between this host and devices: the project's own CAN protocol
(``drivers.can.transport``), CANopen drives (``drivers.canopen.transport``), the ATI Net F/T's UDP
stream (``drivers.netft_transport``). The service and the configuration checks know only this interface; a
transport knows its devices (by their config model), its buses or sockets, the per-cycle trigger
its devices answer (a CAN SYNC), the simulated counterparts it can run in this process (firmware
nodes on a virtual bus, a Net F/T box on loopback), and its own configuration rules.

Lifecycle, driven by ``teleop.service.Service``:

1. ``check(network)`` and ``loads(network)`` when the configuration is loaded (class methods: no
   bus is opened); each issue is a plain ``(field path, rule)`` pair;
2. ``Transport(network, output_dir)``, then ``build(simulated, open_endpoints, resources)``: the
   simulated devices behind the transport (already built), whether to open real endpoints (``teleop
   validate`` opens only simulated ones), and the resources the device constructors will get, to
   which the transport adds its own (its ports, its pump);
3. ``firmware``: the in-process simulated side, polled by the loop (None: nothing simulated here);
4. ``start(devices)`` after every device is configured (a SYNC master finds its ports);
5. ``cycle_start()`` at the start of every control cycle (the SYNC);
6. ``close()`` after the devices have shut down.
"""

from __future__ import annotations

import importlib
import ipaddress
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from pydantic import BaseModel

from drivers.device import Device
from drivers.faults import FaultSpec
from drivers.interfaces import Firmware

#: (field path, rule): a configuration problem, as ``teleop.config`` reports it
Issue = tuple[str, str]


@dataclass(frozen=True)
class Network:
    """What a transport sees of a run configuration: plain data, no controller types."""

    rate_hz: float
    #: every device's validated configuration (its backend's model), by device name
    devices: Mapping[str, BaseModel]
    #: the backend name of each device's ``simulated:`` section (devices without one are absent)
    simulated_backends: Mapping[str, str] = field(default_factory=dict)
    #: every device's ``simulated:`` section, validated by its backend's model
    simulated: Mapping[str, BaseModel] = field(default_factory=dict)
    #: the shared buses by name (``buses:``; ``drivers.can.bus.BusConfig``)
    buses: Mapping[str, Any] = field(default_factory=dict)
    faults: Sequence[FaultSpec] = ()
    seed: int = 0


class Transport:
    """One kind of link to devices. Subclasses implement the class methods and whichever hooks they need."""

    #: a short name for messages and listings ("can", "canopen", "netft")
    name: ClassVar[str] = "transport"
    #: the injected fault scopes (``drivers.faults``) its simulated side acts out ("frame", "node")
    fault_scopes: ClassVar[frozenset[str]] = frozenset()

    # -- what the configuration says (nothing is opened) --------------------------------------
    @classmethod
    def carries(cls, config: BaseModel) -> bool:
        """Whether a device with this configuration talks over this transport."""
        raise NotImplementedError(f"{cls.__name__} does not implement carries")

    @classmethod
    def devices(cls, network: Network) -> dict[str, BaseModel]:
        """The devices of ``network`` this transport carries."""
        return {name: config for name, config in network.devices.items() if cls.carries(config)}

    @classmethod
    def runs_simulated(cls, network: Network, device: str) -> bool:
        """Whether ``device``'s ``simulated:`` section runs behind this transport in this process
        (so a simulated counterpart must answer it: a virtual CAN bus, a Net F/T box on loopback)."""
        return False

    @classmethod
    def check(cls, network: Network) -> list[Issue]:
        """This transport's rules across sections (ids that collide, a bus nobody declared, ...)."""
        return []

    @classmethod
    def loads(cls, network: Network) -> dict[str, Any]:
        """Worst-case load per bus at the control rate (``drivers.can.busload.BusLoad``); {} if none."""
        return {}

    # -- a run ---------------------------------------------------------------------------------
    def __init__(self, network: Network, output_dir: Path | None = None) -> None:
        self.network = network
        self.output_dir = output_dir  # where relative record files go
        self.firmware: Firmware | None = None

    def device_config(self, name: str, config: BaseModel) -> BaseModel:
        """The configuration device ``name`` is built with (a relative record path moved under the run's output)."""
        return config

    def build(self, simulated: Mapping[str, Device], open_endpoints: bool, resources: dict[str, Any]) -> None:
        """Set up the simulated side for ``simulated`` (device name -> its simulated device) and
        the endpoints; add what the device constructors need to ``resources``."""

    def start(self, devices: Mapping[str, Device]) -> None:
        """After every device is configured."""

    def cycle_start(self) -> None:
        """At the start of every control cycle (the SYNC its devices answer)."""

    @property
    def has_cycle_start(self) -> bool:
        """Whether ``cycle_start`` does anything (the loop skips the call otherwise)."""
        return type(self).cycle_start is not Transport.cycle_start

    def errors(self) -> dict[str, int]:
        """Frames the interface refused, per bus or endpoint (the supervisor reports a change): the
        transport's own live counts (read every cycle), {} if it counts none."""
        return {}

    def close(self) -> None:
        """After the devices have shut down: close what ``build`` opened."""


def is_loopback(host: str) -> bool:
    """``localhost`` or an address in 127.0.0.0/8 or ::1 (a name other than localhost is not trusted to be one)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


#: every transport of this project, by name ("module:Class", imported when first asked for)
TRANSPORTS: dict[str, str] = {
    "can": "drivers.can.transport:CanTransport",
    "canopen": "drivers.canopen.transport:CanopenTransport",
    "netft": "drivers.netft_transport:NetFTTransport",
}

#: the configuration model of the devices each transport carries (its ``carries`` is an
#: ``isinstance`` of it). A device's configuration can be one only if that model's module has been
#: imported, so :func:`transports_for` finds the transports a configuration uses without importing
#: the others (python-can, cantools and canopen for a run without a bus).
CARRIED_CONFIGS: dict[str, str] = {
    "can": "drivers.can.link:CanDeviceConfig",
    "canopen": "drivers.canopen.robot:CiA402RobotConfig",
    "netft": "drivers.netft:NetFTConfig",
}


def _imported(target: str) -> Any:
    module_name, _, attr = target.partition(":")
    return getattr(importlib.import_module(module_name), attr)


def transport_classes() -> list[type[Transport]]:
    """The transport classes, in ``TRANSPORTS`` order."""
    return [_imported(target) for target in TRANSPORTS.values()]


def transports_for(configs: Sequence[BaseModel]) -> list[type[Transport]]:
    """The transports some of the devices configured ``configs`` talk over, in ``TRANSPORTS``
    order, importing only those (``CARRIED_CONFIGS``)."""
    used = []
    for name, target in TRANSPORTS.items():
        module_name, _, attr = CARRIED_CONFIGS[name].partition(":")
        model = getattr(sys.modules.get(module_name), attr, None)
        if model is not None and any(isinstance(config, model) for config in configs):
            transport: type[Transport] = _imported(target)
            if any(transport.carries(config) for config in configs):
                used.append(transport)
    return used


def transport_of(config: BaseModel) -> type[Transport] | None:
    """The transport a device with this configuration talks over, or None (a device in this process)."""
    return next(iter(transports_for([config])), None)


class FirmwareGroup(Firmware):
    """Several transports' simulated sides as one ``Firmware``: the loop polls one."""

    def __init__(self, members: Sequence[Firmware]) -> None:
        super().__init__("firmware")
        self.members = tuple(members)

    def _on_configure(self) -> None:
        for member in self.members:
            member.configure()

    def _on_activate(self) -> None:
        for member in self.members:
            member.activate()

    def _on_deactivate(self) -> None:
        for member in self.members:
            member.deactivate()

    def _on_shutdown(self) -> None:
        for member in self.members:
            member.shutdown()

    def _poll(self) -> None:
        for member in self.members:
            member.poll()
