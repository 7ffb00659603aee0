"""The CAN side of one proxy device: its port, its node's frames, the receive pipeline, staleness.

Receive pipeline, per frame: ``Protocol.decode`` (structure; ``rx_rejected`` if it fails) ->
``E2EChecker.check`` (CRC, age, counter) -> the proxy's handler if the value is usable. Every
frame bumps exactly one of the device counters ``rx_ok``, ``rx_lost``, ``rx_repeated``,
``rx_stale``, ``rx_corrupted``, ``rx_rejected``; ``rx_missing`` adds the frames a counter jump
says never came; ``rx_timeout`` counts reads that waited ``receive_timeout_s`` in vain. Sending
bumps ``tx`` (and ``tx_saturated`` per signal clamped to its range, ``tx_error`` per frame the
interface refused).

``rx_no_reply`` is the prompt count of lost frames: in this cyclic protocol every node answers
every SYNC, so a part of a value (one frame: a robot axis's state, one wrench frame, a tracker
axis) that has not answered the latest SYNC when a read is done waiting
(``CanLink.wait_for_cycle``) is a frame lost right then: one count per read and per such part.
Lockstep runs answer each SYNC before the reads, and before the first SYNC there is nothing to
answer, so a healthy run never counts it. A dropped frame is counted twice over time, as
``rx_no_reply`` at the read and as ``rx_missing`` when the next frame's counter jumps: the two
overlap, so add ``rx_no_reply`` (not ``rx_missing``) to ``rx_repeated`` for lost-or-repeated
frames. A node that sends nothing (silent, or a value it cannot encode) counts ``rx_no_reply``
at every read.

Time: a proxy's clock is ``resources["clock"]`` if given, else the simulated world's time if a
``drivers.Simulator`` is in ``resources["world"]`` (lockstep: a frame counts as received when it is
drained), else the wall clock ``time.time``, in which case a frame's receive time is the
interface's timestamp (python-can stamps frames with ``time.time`` on socketcan and virtual buses),
so a frame that waited in the queue longer than the staleness limit is classified stale.

Data staleness: ``check_fresh`` reports a (non-fatal) ``stale`` fault when the oldest part of a
value is older than ``staleness_limit_s``, once per episode, and counts ``stale_reads`` every read
that returns such data. Before the first frame, a value counts as received at activation.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import can

from drivers.can.bus import BusConfig, CanPort
from drivers.can.catalog import Layout
from drivers.can.config import CanDeviceConfig  # noqa: F401 - re-exported: the keys every CAN proxy takes
from drivers.can.e2e import CounterSource, E2EChecker, RxStatus
from drivers.can.protocol import DecodedFrame, FrameSpec, Protocol, default_protocol
from drivers.device import Device
from drivers.errors import MissingResourceError
from drivers.interfaces import Simulator

FrameHandler = Callable[[DecodedFrame, float], None]

#: Heartbeat NodeState codes (the DBC's value table): the lifecycle state of the device behind a node
NODE_STATES = ("unconfigured", "inactive", "active", "finalized", "error")
NODE_STATE_ERROR = NODE_STATES.index("error")


def device_clock(resources: Mapping[str, Any]) -> tuple[Callable[[], float], bool]:
    """(clock, is_wall_clock) for a proxy, from its resources (see the module docstring)."""
    clock = resources.get("clock")
    if clock is not None:
        if not callable(clock):
            raise TypeError(f"resources['clock'] must be a callable returning seconds, got {clock!r}")
        return clock, False
    world = resources.get("world")
    if isinstance(world, Simulator):
        return (lambda: world.time_s), False
    return time.time, True


class CanLink:
    """Port handling, receive pipeline and send path for ``device``."""

    def __init__(
        self,
        device: Device,
        config: CanDeviceConfig,
        resources: Mapping[str, Any],
        protocol: Protocol | None = None,
    ) -> None:
        self.device = device
        self.config = config
        self.node_id = config.node_id
        self.protocol = protocol or default_protocol()
        self.clock, self._wall = device_clock(resources)
        self._buses = resources.get("can_buses")
        self.port: CanPort | None = None
        self.checker = E2EChecker(config.staleness_limit_s)
        self._counters = CounterSource()
        self._stale = False
        self._tx_failing = False
        self.activated_s = 0.0
        #: last Heartbeat of the node: NodeState code (see NODE_STATES), its counts, when it came
        self.node_state: int | None = None
        self.node_fault_count = 0
        self.node_rx_error_count = 0
        self.heartbeat_rx_s: float | None = None

    # -- lifecycle --------------------------------------------------------------------------------
    def open(self) -> CanPort:
        bus = self.config.bus
        if isinstance(bus, str):
            ports = self._buses or {}
            port = ports.get(bus)
            if isinstance(port, BusConfig):
                raise MissingResourceError(
                    f"{self.device.name}: resources['can_buses'][{bus!r}] is a BusConfig; shared buses are open "
                    "ports: CanPort.open(config, name)"
                )
            if not isinstance(port, CanPort):
                known = ", ".join(ports) or "none"
                raise MissingResourceError(
                    f"{self.device.name}: no shared CAN bus named {bus!r} in resources['can_buses'] (buses: {known})"
                )
            if port.closed:
                raise MissingResourceError(f"{self.device.name}: shared CAN bus {bus!r} is closed")
        else:
            port = CanPort.open(bus, name=self.device.name)
        self.port = port
        return port

    @property
    def layout(self) -> Layout:
        return self._port().layout

    def subscribe(self, handlers: Mapping[str, FrameHandler]) -> None:
        """Receive this node's frames named in ``handlers`` (frame name -> handler(decoded, rx_time_s))."""
        port = self._port()
        by_id = {self.protocol.spec(name).frame_id(self.node_id): handler for name, handler in handlers.items()}

        def on_frame(message: can.Message) -> None:
            self.receive(message, by_id)

        port.subscribe(by_id, on_frame, owner=self.device.name)

    def activate(self) -> None:
        self.checker.reset()
        self._stale = False
        self.activated_s = self.clock()

    def close(self) -> None:
        port, self.port = self.port, None
        if port is None:
            return
        port.unsubscribe(self.device.name)
        if not isinstance(self.config.bus, str):
            port.close()

    def _port(self) -> CanPort:
        if self.port is None:
            raise RuntimeError(f"{self.device.name}: the CAN link is not open (configure the device first)")
        return self.port

    # -- receiving --------------------------------------------------------------------------------
    def receive(self, message: can.Message, handlers: Mapping[int, FrameHandler]) -> RxStatus:
        """Run one frame through the pipeline; usable values go to ``handlers[arbitration_id]``."""
        device = self.device
        decoded = self.protocol.decode(message)
        handler = handlers.get(message.arbitration_id) if decoded is not None else None
        if decoded is None or handler is None:
            self.checker.count_rejected()
            device.count("rx_rejected")
            return RxStatus.REJECTED
        if self._wall:
            rx_time_s = message.timestamp or time.time()
            age_s = time.time() - rx_time_s
        else:
            rx_time_s = self.clock()
            age_s = 0.0
        missing_before = self.checker.missing
        status = self.checker.check(message.arbitration_id, message.data, decoded.counter, age_s)
        device.count(status.counter_name)
        if self.checker.missing != missing_before:
            device.count("rx_missing", self.checker.missing - missing_before)
        if status.usable:
            handler(decoded, rx_time_s)
        return status

    def drain(self) -> None:
        self._port().drain()

    def wait_for_cycle(self, sync_seen: list[int]) -> None:
        """After a SYNC on this port, wait up to ``receive_timeout_s`` until every part answered it.

        ``sync_seen`` holds, per part of the device's value (one frame each), the port's
        ``sync_count`` when that part last came. Without a timeout (lockstep) this only drains
        what is there. A part still behind the latest SYNC after that is a frame lost now:
        counted as ``rx_no_reply`` (once per read and part; module docstring).

        A device whose every part already answers the latest SYNC skips the drain: another
        device's read on the shared port dispatched its frames, and all a further drain could
        find is frames for other devices (dispatched when those read) or extra frames for this
        one beyond its answer (dispatched at the next cycle's first read). Per cycle, that
        leaves one drain per port, not one per device, each ending in an empty ``recv``.
        Before the first SYNC there is nothing to compare with, so every read drains, and
        nothing counts as unanswered. A device that has its answer tells the port (the frame round
        trip, ``CanPort.answered``).
        """
        port = self._port()
        target = port.sync_count
        if target and min(sync_seen) >= target:
            return
        port.drain()
        if not target:
            return
        timeout = port.receive_timeout_s
        if timeout > 0.0 and min(sync_seen) < target:
            if not port.wait(timeout, lambda: min(sync_seen) >= target):
                self.device.count("rx_timeout")
        behind = 0
        for seen in sync_seen:
            if seen < target:
                behind += 1
        if behind:
            self.device.count("rx_no_reply", behind)
        else:
            port.answered()

    @property
    def sync_count(self) -> int:
        return self._port().sync_count

    def check_fresh(self, oldest_rx_s: float, what: str) -> None:
        age_s = self.clock() - oldest_rx_s
        if age_s > self.config.staleness_limit_s:
            self.device.count("stale_reads")
            if not self._stale:
                self._stale = True
                self.device.report_fault(
                    "stale",
                    f"{self.device.name}: {what} from node {self.node_id} is {age_s:.6g} s old "
                    f"(staleness limit {self.config.staleness_limit_s} s)",
                    self.clock(),
                )
        else:
            self._stale = False

    @property
    def stale(self) -> bool:
        return self._stale

    def on_heartbeat(self, frame: DecodedFrame, rx_time_s: float) -> None:
        """Handler for the node's Heartbeat: remember its state; a node in ERROR is a fault (once)."""
        state = int(frame.values["NodeState"])
        if state == NODE_STATE_ERROR and self.node_state != NODE_STATE_ERROR:
            self.device.report_fault("node_error", f"{self.device.name}: node {self.node_id} reports ERROR", rx_time_s)
        self.node_state = state
        self.node_fault_count = int(frame.values["FaultCount"])
        self.node_rx_error_count = int(frame.values["RxErrorCount"])
        self.heartbeat_rx_s = rx_time_s

    # -- sending ----------------------------------------------------------------------------------
    def spec(self, name: str) -> FrameSpec:
        return self.protocol.spec(name)

    def send(self, spec: FrameSpec, values: Mapping[str, float]) -> bool:
        """Encode and send one frame to this node. False (counted as ``tx_error``) if the interface refused it."""
        frame_id = spec.frame_id(self.node_id)
        message, saturated = self.protocol.encode(spec, self.node_id, values, self._counters.next(frame_id))
        if saturated:
            self.device.count("tx_saturated", saturated)
        try:
            self._port().send(message)
        except can.CanError as exc:
            self.device.count("tx_error")
            if not self._tx_failing:  # one fault per episode, not one per frame
                self._tx_failing = True
                self.device.report_fault("tx_error", f"{self.device.name}: sending {spec.name} failed: {exc}", self.clock())
            return False
        self._tx_failing = False
        self.device.count("tx")
        return True

    def frame_ids(self, names: Iterable[str]) -> list[int]:
        return [self.protocol.spec(n).frame_id(self.node_id) for n in names]
