"""Checks across the sections of a configuration, after each section validated on its own:
roles name devices of the right kind, buses exist and carry what they must, faults name devices
that can have them, the retreat clears the heart, the buses are not overloaded."""

from __future__ import annotations

from typing import TYPE_CHECKING

from pydantic import BaseModel

from drivers.transport import Network, Transport
from drivers.errors import BackendNotFoundError
from drivers.registry import get_backend
from teleop.config.issues import ConfigIssue
from teleop.config.schema import BackendSection, RunConfig

if TYPE_CHECKING:  # python-can and cantools, which a configuration without a bus does not import
    from drivers.can.busload import BusLoad

#: a bus above this worst-case utilization validates with a warning; above 1.0 it is refused
BUS_LOAD_WARNING = 0.70
#: the control rates a loop of this project can run at (the paper's simulation: 10 kHz)
CONTROL_RATE_RANGE_HZ = (10.0, 100_000.0)
#: the fastest simulated physics (the paper's simulation: 10 kHz)
MAX_PHYSICS_RATE_HZ = 1_000_000.0
#: the longest run (11.6 days: longer than any session at a robot)
MAX_DURATION_S = 1e6


def check_timing(run: RunConfig, world: BaseModel | None) -> list[ConfigIssue]:
    """Rates and durations a loop can run: a control rate within ``CONTROL_RATE_RANGE_HZ``, at least
    one control cycle, a physics rate no faster than ``MAX_PHYSICS_RATE_HZ``."""
    issues = []
    rate = run.controller.rate_hz
    low, high = CONTROL_RATE_RANGE_HZ
    if not low <= rate <= high:
        issues.append(ConfigIssue("controller.rate_hz", f"{rate:g} Hz is outside the control rates this loop runs at "
                                                        f"({low:g} Hz to {high:g} Hz)"))
    elif run.duration_s * rate < 1.0:
        issues.append(ConfigIssue("duration_s", f"{run.duration_s:g} s is shorter than one control cycle "
                                                f"({1 / rate:g} s at {rate:g} Hz)"))
    if run.duration_s > MAX_DURATION_S:
        issues.append(ConfigIssue("duration_s", f"{run.duration_s:g} s is longer than the longest run, "
                                                f"{MAX_DURATION_S:g} s"))
    physics = getattr(world, "physics_rate_hz", None)
    if isinstance(physics, float) and physics > MAX_PHYSICS_RATE_HZ:
        issues.append(ConfigIssue("world.physics_rate_hz", f"{physics:g} Hz is faster than the fastest simulated "
                                                           f"physics, {MAX_PHYSICS_RATE_HZ:g} Hz"))
    return issues


def check_simulated(dev_name: str, section: BackendSection) -> list[ConfigIssue]:
    path = f"devices.{dev_name}.simulated"
    assert section.simulated is not None
    if section.simulated.simulated is not None:
        return [ConfigIssue(f"{path}.simulated", "a simulated device stands for itself: no simulated: inside simulated:")]
    try:
        wanted, actual = get_backend(section.backend).interface, get_backend(section.simulated.backend).interface
    except BackendNotFoundError:
        return []  # already reported at .backend
    if wanted != actual:
        return [ConfigIssue(f"{path}.backend", f"is a {actual}; it stands for device {dev_name!r}, a {wanted}")]
    return []


def check_faults(run: RunConfig, network: Network, transports: list[type[Transport]]) -> list[ConfigIssue]:
    """A fault must name a device that can have it: frame and node faults a device behind a
    simulated node of a transport that injects them (a virtual CAN bus), sensor faults a simulated
    force sensor."""
    issues = []
    for i, fault in enumerate(run.faults):
        path = f"faults.{i}.device"
        section = run.devices.get(fault.device)
        if section is None:
            issues.append(ConfigIssue(path, f"names device {fault.device!r}, which is not under devices: ({', '.join(run.devices)})"))
            continue
        config = network.devices.get(fault.device)
        transport = next((t for t in transports if config is not None and t.carries(config)), None)
        acted_out = transport is not None and transport.runs_simulated(network, fault.device) and (
            fault.scope in transport.fault_scopes)
        if fault.scope in ("frame", "node") and not acted_out:
            issues.append(ConfigIssue(path, f"a {fault.kind!r} fault acts on a simulated CAN node: {fault.device!r} is not "
                                            "on a virtual bus"))
        if fault.scope == "sensor":
            simulated = section.simulated if transport is not None else section
            try:
                interface = get_backend(simulated.backend).interface if simulated is not None else None
            except BackendNotFoundError:
                continue
            if simulated is None or interface != "ForceSensor" or not simulated.backend.startswith("sim."):
                issues.append(ConfigIssue(path, f"a {fault.kind!r} fault acts on a simulated force sensor (sim.*): "
                                                f"{fault.device!r} is not one"))
    return issues


def check_transports(network: Network, transports: list[type[Transport]]) -> list[ConfigIssue]:
    """Each transport's own rules, and one transport per bus: two protocols on one bus would take
    each other's frames (the teleop protocol's SYNC and CANopen's are both 0x80)."""
    issues = [ConfigIssue(path, rule) for transport in transports for path, rule in transport.check(network)]
    on_bus: dict[str, tuple[str, str]] = {}
    for name, config in network.devices.items():
        bus = getattr(config, "bus", None)
        transport = next((t for t in transports if t.carries(config)), None)
        if not isinstance(bus, str) or transport is None:
            continue
        first = on_bus.setdefault(bus, (name, transport.name))
        if first[1] != transport.name:
            issues.append(ConfigIssue(f"devices.{name}.bus", f"bus {bus!r} carries {first[1]} (device {first[0]!r}); "
                                                              f"this device speaks {transport.name}: give each protocol "
                                                              "a bus of its own"))
    return issues


def check_clock(run: RunConfig, network: Network, transports: list[type[Transport]]) -> list[ConfigIssue]:
    """``clock: lockstep`` steps a simulated world as fast as the machine allows: a device that is
    answered by hardware or by another process (a rig) runs on its own clock and cannot follow it."""
    if run.clock != "lockstep":
        return []
    issues = []
    for name, config in network.devices.items():
        transport = next((t for t in transports if t.carries(config)), None)
        if transport is not None and not transport.runs_simulated(network, name):
            bus = getattr(config, "bus", None)
            where = f"bus {bus!r}" if isinstance(bus, str) else transport.name
            issues.append(ConfigIssue("clock", f"lockstep needs every device simulated in this process; {name} is "
                                               f"answered over {where} by hardware or another process on its own "
                                               "clock: use clock: wall"))
            break
    return issues


def transport_loads(network: Network, transports: list[type[Transport]]) -> dict[str, BusLoad]:
    loads: dict[str, BusLoad] = {}
    for transport in transports:
        loads.update(transport.loads(network))
    return loads


def check_retreat(run: RunConfig, world: BaseModel | None) -> list[ConfigIssue]:
    """A retreat must outrun the heart: back the slave away by more than the surface can travel
    (known when the world simulates the heart)."""
    travel = getattr(getattr(world, "heart", None), "peak_to_peak_bound_m", None)
    distance = run.safety.retreat_distance_m
    if not run.safety.enabled or travel is None or distance > travel:
        return []
    return [ConfigIssue("safety.retreat_distance_m", f"{distance:g} m does not clear the heart, whose surface travels up to "
                                                     f"{travel:g} m: a retreat must back away farther than that")]


def check_bus_loads(loads: dict[str, BusLoad], declared: set[str], warnings: list[str]) -> list[ConfigIssue]:
    issues = []
    for bus_name, load in loads.items():
        path = f"buses.{bus_name}" if bus_name in declared else f"devices.{bus_name}"  # else a device's own bus
        summary = (f"worst-case utilization {100 * load.utilization:.1f}% ({load.frames_per_s:g} frames/s, "
                   f"{load.bits_per_s / 1e6:.3g} Mbit/s); `teleop bus-load` prints it per frame")
        if load.utilization > 1.0:
            issues.append(ConfigIssue(path, f"is overloaded: {summary}. Lower controller.rate_hz, raise the "
                                                           "bit rates, use CAN FD or spread the devices over more buses"))
        elif load.utilization > BUS_LOAD_WARNING:
            warnings.append(f"{path}: {summary}, above {100 * BUS_LOAD_WARNING:.0f}%: little room for "
                            "retransmissions and other traffic")
    return issues


def check_roles(run: RunConfig) -> list[ConfigIssue]:
    issues = []
    wanted = {
        "master_robot": "Robot",
        "slave_robot": "Robot",
        "master_sensor": "ForceSensor",
        "slave_sensor": "ForceSensor",
        "heart_tracker": "MotionTracker",
    }
    for role, interface in wanted.items():
        device = getattr(run.controller.roles, role)
        if device is None:
            continue
        path = f"controller.roles.{role}"
        if device not in run.devices:
            issues.append(ConfigIssue(path, f"names device {device!r}, which is not under devices: ({', '.join(run.devices)})"))
            continue
        try:
            actual = get_backend(run.devices[device].backend).interface
        except BackendNotFoundError:
            continue  # already reported at devices.<name>.backend
        if actual != interface:
            issues.append(ConfigIssue(path, f"device {device!r} is a {actual}, this role needs a {interface}"))
    return issues
