"""``teleop rig CONFIG``: the simulated side of a configuration in a process of its own, on the wall clock.

The host (``teleop run CONFIG``) drives the rig exactly as it would hardware: its buses are
``interface: remote`` (python-can-remote, ``drivers.can.remote``), and only that ``buses:`` block
tells a rig from real devices. The rig reads the same file and, for each remote bus,

- puts the simulated side of the configuration on a python-can virtual bus of its own: the world,
  and each bus device's ``simulated:`` device behind its firmware node, built by the service as
  for a run over the virtual bus (``Service.build_simulated_side``);
- bridges that virtual bus to the channel's address with python-can-remote's server, which listens
  on loopback unless the configuration says otherwise with mutual TLS.

Then it runs on its own clock. The world starts half a period after the host's first SYNC and is
stepped one control period at a time whenever the wall clock has passed it; the nodes answer each frame as
it arrives (a SYNC with their state, wrench or position; a command applied to the robot), whatever
the host's loop is doing. The rig ends on SIGINT or SIGTERM, when the host has gone (no frame for
``host_timeout_s``), or when no host came within ``wait_for_host_s``, and says how many frames it
exchanged.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from drivers import DeviceState
from drivers.can import catalog
from drivers.can.protocol import default_protocol
from drivers.can.remote import (
    REMOTE_INTERFACE,
    RemoteChannel,
    parse_remote_channel,
    server_ssl_context,
)
from teleop.config import ConfigError, ConfigIssue, LoadedConfig, load_config
from teleop.service import WALL_SWITCH_INTERVAL_S, Service

#: how long the rig waits for a frame before it looks at its stop flag again, before the first frame
_IDLE_WAIT_S = 0.1


@dataclass
class RigResult:
    stopped_by: str
    world_time_s: float
    #: frames on each served bus: from the host (heard by the rig), and from the rig's nodes (their ``tx``)
    frames_from_host: dict[str, int]
    frames_from_nodes: dict[str, int]
    #: control periods the world was stepped more than one at a time (the rig's own overruns)
    catch_up_steps: int

    def summary(self) -> str:
        buses = ", ".join(f"{name}: {self.frames_from_host[name] + self.frames_from_nodes[name]} frames "
                          f"({self.frames_from_host[name]} from the host, {self.frames_from_nodes[name]} from the nodes)"
                          for name in self.frames_from_host)
        return (f"teleop rig: stopped ({self.stopped_by}) after {self.world_time_s:.3f} s of world time; {buses}; "
                f"{self.catch_up_steps} period(s) stepped late")


def remote_buses(loaded: LoadedConfig) -> dict[str, RemoteChannel]:
    """The configuration's remote buses that some device uses, by name."""
    used = {getattr(config, "bus", None) for config in loaded.devices.values()}
    return {name: parse_remote_channel(bus.channel) for name, bus in loaded.run.buses.items()
            if bus.interface == REMOTE_INTERFACE and name in used}


def virtual_channel(bus_name: str) -> str:
    """The rig's own virtual bus behind remote bus ``bus_name`` (per process: two rigs never share one)."""
    return f"teleop-rig-{os.getpid()}-{bus_name}"


def rig_side_overrides(buses: dict[str, RemoteChannel]) -> list[str]:
    """``--set`` overrides that put each remote bus on the rig's virtual bus instead."""
    overrides = []
    for name in buses:
        overrides += [f"buses.{name}.interface=virtual", f"buses.{name}.channel={virtual_channel(name)}",
                      f"buses.{name}.tls=null", f"buses.{name}.receive_timeout_s=0.0"]
    return overrides


class Rig:
    """The served buses, the simulated side behind them, and the loop that runs it on the wall clock."""

    def __init__(self, config: str | Path, overrides: list[str] | None = None, *,
                 host_timeout_s: float = 2.0, wait_for_host_s: float | None = None,
                 say: Callable[[str], None] = print) -> None:
        host_view = load_config(config, overrides)
        self.buses = remote_buses(host_view)
        if not self.buses:
            raise ConfigError([ConfigIssue("buses", f"teleop rig serves buses with interface: {REMOTE_INTERFACE}; "
                                                    "no device here is on one")], str(config))
        elsewhere = [name for name, config in host_view.devices.items() if getattr(config, "bus", None) not in self.buses]
        if elsewhere:
            # the host would simulate these in a world of its own, beside the rig's
            raise ConfigError([ConfigIssue(f"devices.{elsewhere[0]}", "is not on a bus with interface: "
                                           f"{REMOTE_INTERFACE}: with a rig, every device is on one, so that there is "
                                           "one world, the rig's")], str(config))
        self.tls = {name: host_view.run.buses[name].tls for name in self.buses}
        self.loaded = load_config(config, [*(overrides or []), *rig_side_overrides(self.buses)])
        self.source = str(config)
        self.period_s = self.loaded.run.controller.period_s
        self.host_timeout_s = host_timeout_s
        self.wait_for_host_s = wait_for_host_s
        self.say = say
        self.service = Service(self.loaded, source=self.source)
        self._servers: list[Any] = []
        self._wake: dict[str, can.BusABC] = {}
        #: each served bus's SYNC id: the host is there while its SYNCs come (the nodes' heartbeats do not count)
        protocol = default_protocol()
        self._sync_ids = {protocol.spec(catalog.sync_frame(self.loaded.run.buses[name].frame_layout)).frame_id(0)
                          for name in self.buses}
        self._stop_reason: str | None = None

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self) -> None:
        """Build the simulated side, bring its firmware up, and listen on every remote bus's address."""
        self.service.build_simulated_side()
        firmware = self.service.firmware
        if firmware is None or self.service.world is None:
            raise ConfigError([ConfigIssue("devices", "teleop rig runs simulated devices behind their firmware: the "
                                                      "devices on the remote buses need simulated: sections and the "
                                                      "configuration a world:")], self.source)
        world = self.service.world
        if world.state is not DeviceState.ACTIVE:
            world.activate()  # build_simulated_side configured it
        firmware.configure()
        firmware.activate()
        host_frames = self._host_frame_ids()
        for name, remote in self.buses.items():
            # the rig's own endpoint on its virtual bus, only to wake the loop when a frame from the
            # host arrives (the nodes' own frames are filtered out: they need no answer)
            filters = [{"can_id": frame_id, "can_mask": 0x1FFFFFFF, "extended": False} for frame_id in host_frames[name]]
            self._wake[name] = can.Bus(interface="virtual", channel=virtual_channel(name), can_filters=filters)
            self._servers.append(self._serve(name, remote))

    def _host_frame_ids(self) -> dict[str, set[int]]:
        """The ids of the frames the host sends on each served bus (SYNC, commands, tare requests), from
        the network's own DBC: the frames whose sender is the controller."""
        from drivers.can.network_dbc import CONTROLLER, devices_by_bus, network_database

        rate_hz = self.loaded.run.controller.rate_hz
        ids = {}
        for name, (bus, devices) in devices_by_bus(self.loaded.devices, self.loaded.run.buses).items():
            if name in self.buses:
                database = network_database(devices, bus, rate_hz, bus_name=name)
                ids[name] = {message.frame_id for message in database.messages if CONTROLLER in message.senders}
        return ids

    def _serve(self, name: str, remote: RemoteChannel) -> Any:
        from can_remote import RemoteServer

        tls = self.tls[name]
        try:
            server = RemoteServer(remote.host, remote.port, ssl_context=server_ssl_context(tls) if tls else None,
                                  interface="virtual", channel=virtual_channel(name))
        except OSError as exc:
            raise ConfigError([ConfigIssue(f"buses.{name}.channel", f"{remote.url}: cannot serve there: {exc}")],
                              self.source) from None
        thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.1},
                                  name=f"rig server {name}", daemon=True)
        thread.start()
        bound = server.server_address[1]
        self.say(f"teleop rig: {name} at {remote.scheme}://{remote.host}:{bound}/ "
                 f"({'mutual TLS' if tls else 'loopback, no TLS'}), the simulated side of {self.source}; "
                 "waiting for the host")
        return server

    def close(self) -> None:
        for server in self._servers:
            server.shutdown()
            server.server_close()
        self._servers.clear()
        for wake in self._wake.values():
            wake.shutdown()
        self._wake.clear()
        self.service.shutdown()

    def stop(self, reason: str) -> None:
        self._stop_reason = reason

    # -- the loop -------------------------------------------------------------------------------
    def run(self) -> RigResult:
        """Run until stopped, the host gone, or no host came (see the module docstring)."""
        # a frame from the host wakes three threads in turn (the server's receiver, this loop, the
        # server's sender): each may wait for the GIL up to a switch interval (5 ms by default)
        previous_switch_interval_s = sys.getswitchinterval()
        sys.setswitchinterval(WALL_SWITCH_INTERVAL_S)
        try:
            return self._run()
        finally:
            sys.setswitchinterval(previous_switch_interval_s)

    def _run(self) -> RigResult:
        world, firmware = self.service.world, self.service.firmware
        assert world is not None and firmware is not None  # start() refused anything else
        wakes = list(self._wake.items())
        frames = dict.fromkeys(self._wake, 0)
        sync_ids = self._sync_ids
        period_s = self.period_s
        waited_since = time.perf_counter()
        start_s: float | None = None
        last_frame_s = waited_since
        catch_up = 0
        while self._stop_reason is None:
            now = time.perf_counter()
            if start_s is None:
                timeout_s = _IDLE_WAIT_S
                if self.wait_for_host_s is not None and now - waited_since > self.wait_for_host_s:
                    self.stop(f"no host came within {self.wait_for_host_s:g} s")
                    break
            else:
                due = int((now - start_s) / period_s) - round(world.time_s / period_s)
                catch_up += max(0, due - 1)
                for _ in range(due):
                    world.step(period_s)
                firmware.poll()
                if now - last_frame_s > self.host_timeout_s:
                    self.stop(f"the host has gone: no SYNC for {self.host_timeout_s:g} s")
                    break
                timeout_s = max(0.0, start_s + world.time_s + period_s - time.perf_counter())
            heard = synced = 0
            for index, (name, wake) in enumerate(wakes):
                # the first bus is waited on; a second one's frames wait at most until the next period
                message = wake.recv(timeout_s if index == 0 else 0.0)
                while message is not None:
                    frames[name] += 1
                    heard += 1
                    synced += message.arbitration_id in sync_ids
                    message = wake.recv(0.0)
            if synced:
                last_frame_s = time.perf_counter()
                if start_s is None:
                    # The world's time 0 is half a period after the host's first SYNC, and it steps
                    # at that phase: between the host's SYNCs, not as one arrives (a step holds the
                    # GIL that the server's thread needs to hand the SYNC on)
                    start_s = last_frame_s + 0.5 * period_s
                    self.say("teleop rig: the host's first SYNC: the world runs")
            if heard:
                firmware.poll()
        from_nodes = self._frames_from_nodes()
        return RigResult(self._stop_reason or "stopped", world.time_s, frames,
                         {name: from_nodes.get(name, 0) for name in frames}, catch_up)

    def _frames_from_nodes(self) -> dict[str, int]:
        """Frames the rig's nodes sent, per served bus (their ``tx`` counters, by the bus their device is on)."""
        firmware = self.service.firmware
        assert firmware is not None
        counters = firmware.health().counters
        sent: dict[str, int] = {}
        for device, config in self.loaded.devices.items():
            bus = getattr(config, "bus", None)
            if isinstance(bus, str) and bus in self._wake:
                sent[bus] = sent.get(bus, 0) + int(counters.get(f"{device}.tx", 0))
        return sent


def run_rig(config: str | Path, overrides: list[str] | None = None, *, host_timeout_s: float = 2.0,
            wait_for_host_s: float | None = None, say: Callable[[str], None] = print) -> RigResult:
    """Start a rig, run it until it ends (SIGINT and SIGTERM stop it), close it; its result."""
    rig = Rig(config, overrides, host_timeout_s=host_timeout_s, wait_for_host_s=wait_for_host_s, say=say)
    previous = {sig: signal.signal(sig, lambda signum, frame: rig.stop(signal.Signals(signum).name))
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        rig.start()
        result = rig.run()
    finally:
        rig.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    say(result.summary())
    return result

