"""``teleop rig CONFIG``: the simulated side of a configuration in a process of its own, on the wall clock.

The host (``teleop run CONFIG``) drives the rig exactly as it would hardware: its buses are
``interface: remote`` (python-can-remote, ``drivers.can.remote``), and only that ``buses:`` block
tells a rig from real devices. The rig reads the same file and, for each remote bus,

- puts the simulated side of the configuration on a python-can virtual bus of its own: the world,
  and each bus device's ``simulated:`` device behind its firmware node, built by the service as
  for a run over the virtual bus (``Service.build_simulated_side``);
- serves that virtual bus at the channel's address in python-can-remote's wire protocol
  (``teleop.rig_link.HostLink``: one host at a time, on loopback unless the configuration says
  otherwise with mutual TLS).

Then it runs on the wall clock, in one thread. The world is stepped one control period at a time,
as each cycle's commands come, and on by itself if they do not (``Rig.run``); in between, the loop
waits on the hosts' sockets, and the nodes answer each frame as it arrives (a SYNC with their
state, wrench or position; a command applied to the robot), whatever the host's loop is doing.
The configuration's ``realtime:`` section applies to the rig's loop as to the host's (give each its
own CPU with ``--set realtime.cpu_affinity=[N]``). The rig ends on SIGINT or SIGTERM, when the
host has gone (its connection closed, or no SYNC for ``host_timeout_s``), or when no host came
within ``wait_for_host_s``, and says how many frames it exchanged.
"""

from __future__ import annotations

import gc
import os
import select
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import can

from drivers import DeviceState
from drivers.can import catalog
from drivers.can.bus import VirtualPath
from drivers.can.protocol import default_protocol
from drivers.can.remote import (
    REMOTE_INTERFACE,
    RemoteChannel,
    parse_remote_channel,
    server_ssl_context,
)
from teleop import realtime
from teleop.config import ConfigError, ConfigIssue, LoadedConfig, load_config
from teleop.rig_link import HostLink
from teleop.service import Service

#: how long the rig waits for a frame before it looks at its stop flag again, before the first frame
_IDLE_WAIT_S = 0.1


@dataclass
class RigResult:
    stopped_by: str
    world_time_s: float
    #: frames on each served bus: from the host (heard by the rig), and from the rig's nodes (their ``tx``)
    frames_from_host: dict[str, int]
    frames_from_nodes: dict[str, int]
    #: world steps taken a period or more after they were due (the rig's own overruns)
    late_steps: int
    #: world steps taken as a SYNC arrived, because the cycle before it had not sent all its commands
    steps_on_sync: int = 0

    def summary(self) -> str:
        buses = ", ".join(f"{name}: {self.frames_from_host[name] + self.frames_from_nodes[name]} frames "
                          f"({self.frames_from_host[name]} from the host, {self.frames_from_nodes[name]} from the nodes)"
                          for name in self.frames_from_host)
        return (f"teleop rig: stopped ({self.stopped_by}) after {self.world_time_s:.3f} s of world time; {buses}; "
                f"{self.late_steps} step(s) late, {self.steps_on_sync} taken as a SYNC arrived")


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
        self._links: dict[str, HostLink] = {}
        #: the rig's own endpoint on each served bus's virtual bus: the host's side of the nodes
        self._bridges: dict[str, can.BusABC] = {}
        self._bridge_paths: dict[str, VirtualPath] = {}
        #: each served bus's SYNC id: the host is there while its SYNCs come (the nodes' heartbeats do not count)
        protocol = default_protocol()
        self._sync_ids = {protocol.spec(catalog.sync_frame(self.loaded.run.buses[name].frame_layout)).frame_id(0)
                          for name in self.buses}
        #: the frames the host sends every cycle but the SYNC, per served bus: the robots' commands
        self._command_ids = self._cyclic_commands()
        self._stop_reason: str | None = None

    def _cyclic_commands(self) -> dict[str, frozenset[int]]:
        """The ids of the frames the host sends each cycle besides the SYNC (the robots' commands),
        from the network's own DBC: the cyclic frames whose sender is the controller."""
        from drivers.can.network_dbc import CONTROLLER, devices_by_bus, network_database

        rate_hz = self.loaded.run.controller.rate_hz
        commands = {}
        for name, (bus, devices) in devices_by_bus(self.loaded.devices, self.loaded.run.buses).items():
            if name in self.buses:
                database = network_database(devices, bus, rate_hz, bus_name=name)
                commands[name] = frozenset(m.frame_id for m in database.messages
                                           if CONTROLLER in m.senders and m.cycle_time and m.frame_id not in self._sync_ids)
        return commands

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
        for name, remote in self.buses.items():
            bridge = self._bridges[name] = can.Bus(interface="virtual", channel=virtual_channel(name))
            path = VirtualPath.of(bridge)
            assert path is not None  # an unfiltered, unbounded python-can virtual bus
            self._bridge_paths[name] = path
            self._links[name] = self._serve(name, remote)

    def _serve(self, name: str, remote: RemoteChannel) -> HostLink:
        tls = self.tls[name]
        try:
            link = HostLink(remote.host, remote.port, server_ssl_context(tls) if tls else None,
                            channel_info=f"teleop rig {name}, the simulated side of {self.source}")
        except OSError as exc:
            raise ConfigError([ConfigIssue(f"buses.{name}.channel", f"{remote.url}: cannot serve there: {exc}")],
                              self.source) from None
        self.say(f"teleop rig: {name} at {remote.scheme}://{remote.host}:{link.port}/ "
                 f"({'mutual TLS' if tls else 'loopback, no TLS'}), the simulated side of {self.source}; "
                 "waiting for the host")
        return link

    def close(self) -> None:
        for link in self._links.values():
            link.close()
        self._links.clear()
        for bridge in self._bridges.values():
            bridge.shutdown()
        self._bridges.clear()
        self._bridge_paths.clear()
        self.service.shutdown()

    def stop(self, reason: str) -> None:
        self._stop_reason = reason

    # -- the loop -------------------------------------------------------------------------------
    def run(self) -> RigResult:
        """Run until stopped, the host gone, or no host came (see the module docstring).

        The world is stepped a period at a time, as the lockstep loop steps it: once the cycle's
        commands have come (every robot's, after the SYNC), with them applied. Each SYNC's answers
        are then one step on from the last one's, and a command acts from the step after it comes,
        as on the lockstep clock (and as a real robot applies it when it comes). Stepped on a grid
        of its own instead, half-way between SYNCs, a command that came after the half-way step
        waited a whole period, and the grid drifted in phase against a host that restarts its
        period after a late cycle (as ros2_control's loop does): a repeated sample then a double
        one, which a PID's derivative takes for a jolt. Where a cycle's commands do not all come,
        the world does not wait: it steps as the next SYNC arrives, before the nodes answer it, and
        if the SYNCs stop, on its own a period at a time (as a heart and a robot would).
        """
        world = self.service.world
        assert world is not None  # start() refused anything else
        links = list(self._links.items())
        frames = dict.fromkeys(self._links, 0)
        sync_ids = self._sync_ids
        command_ids = self._command_ids
        period_s = self.period_s
        waited_since = time.perf_counter()
        #: when the world steps on its own if the host's frames do not step it first (None: no SYNC yet)
        next_step_s: float | None = None
        stepped_since_sync = True
        commands_due: dict[str, set[int]] = {name: set() for name in self._links}  # this cycle's, not yet come
        last_sync_s = waited_since
        late_steps = steps_on_sync = 0
        while self._stop_reason is None:
            now = time.perf_counter()
            if next_step_s is None:
                timeout_s = _IDLE_WAIT_S
                if self.wait_for_host_s is not None and now - waited_since > self.wait_for_host_s:
                    self.stop(f"no host came within {self.wait_for_host_s:g} s")
                    break
            else:
                if now >= next_step_s:
                    while now >= next_step_s:  # the host's cycle did not step it: on its own
                        late_steps += now - next_step_s >= period_s
                        world.step(period_s)
                        next_step_s += period_s
                    stepped_since_sync = True
                    self._poll_and_answer()
                if now - last_sync_s > self.host_timeout_s:
                    self.stop(f"the host has gone: no SYNC for {self.host_timeout_s:g} s")
                    break
                timeout_s = max(0.0, next_step_s - time.perf_counter())
            waiting = [sock for _, link in links for sock in link.sockets()]
            buffered = any(link.pending() for _, link in links)
            ready = select.select(waiting, [], [], 0.0 if buffered else timeout_s)[0]
            heard = 0
            for name, link in links:
                received = link.serve(ready)
                bridge = self._bridge_paths[name]
                for message in received:
                    frame_id = message.arbitration_id
                    if frame_id in sync_ids:
                        last_sync_s = time.perf_counter()
                        if next_step_s is None:
                            self.say("teleop rig: the host's first SYNC: the world runs")
                        elif not stepped_since_sync:
                            world.step(period_s)  # the step its commands would have made, before the answers
                            steps_on_sync += 1
                        # if this cycle's commands do not all come, on its own 1.5 periods after the SYNC
                        next_step_s = last_sync_s + 1.5 * period_s
                        stepped_since_sync = False
                        for due_name, due in commands_due.items():
                            due.update(command_ids[due_name])
                    bridge.send(message)
                    due = commands_due[name]
                    if frame_id in due:
                        due.discard(frame_id)
                        if not stepped_since_sync and not any(commands_due.values()):
                            # the cycle's commands have all come: applied, then the step, as the
                            # lockstep loop makes it (before any later frame, a next SYNC, is answered)
                            self._poll_and_answer()
                            world.step(period_s)
                            stepped_since_sync = True
                            next_step_s = time.perf_counter() + 1.5 * period_s
                frames[name] += len(received)
                heard += len(received)
                self._say_refusals(name, link)
                if link.gone is not None and link.served:
                    self.stop(f"the host has gone: {link.gone}")
            if heard:
                self._poll_and_answer()
        from_nodes = self._frames_from_nodes()
        return RigResult(self._stop_reason or "stopped", world.time_s, frames,
                         {name: from_nodes.get(name, 0) for name in frames}, late_steps, steps_on_sync)

    def _poll_and_answer(self) -> None:
        """The nodes answer what reached them (and send what is due), and the answers go to the hosts."""
        firmware = self.service.firmware
        assert firmware is not None
        firmware.poll()
        for name, link in self._links.items():
            answers = self._bridge_paths[name].take()
            if answers:
                link.send(answers)

    def _say_refusals(self, name: str, link: HostLink) -> None:
        for reason in link.refused:
            self.say(f"teleop rig: {name}: refused a host: {reason}")
        link.refused.clear()

    def _frames_from_nodes(self) -> dict[str, int]:
        """Frames the rig's nodes sent, per served bus (their ``tx`` counters, by the bus their device is on)."""
        firmware = self.service.firmware
        assert firmware is not None
        counters = firmware.health().counters
        sent: dict[str, int] = {}
        for device, config in self.loaded.devices.items():
            bus = getattr(config, "bus", None)
            if isinstance(bus, str) and bus in self._links:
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
        # the config's realtime: section, on the rig's loop as on the host's (teleop.realtime; a
        # refusal is the same exit 2 naming the option): a host at SCHED_FIFO otherwise waits on
        # answers from a rig that any time-sharing thread of the machine can hold up
        undo_realtime = realtime.apply(rig.loaded.run.realtime, rig.source)
        # what the rig built is not scanned by the cyclic collector while it runs: a full collection
        # then walks only what the loop made since, not the world, the nodes and python-can; unlike
        # the host's loop, the rig's (sockets, JSON) is not kept free of reference cycles, so the
        # collector stays on for what it makes
        gc.freeze()
        try:
            result = rig.run()
        finally:
            gc.unfreeze()
            undo_realtime()
    finally:
        rig.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    say(result.summary())
    return result

