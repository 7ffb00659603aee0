"""Simulated CAN firmware nodes: a simulated device put on a bus, speaking ``drivers/can/teleop.dbc``.

A node wraps an already-built device (a ``drivers.Robot``, ``ForceSensor`` or ``MotionTracker``,
normally a simulated one) and does what its firmware would: on each SYNC it samples the device and
publishes its state, wrench or position frames (with E2E counter and CRC); it applies received
command frames to the robot; it answers ``SensorTare`` with the bias it removed; and it sends a
``Heartbeat`` every ``heartbeat_period_s`` of its clock. Frames it receives go through the same
decoder and E2E checker as the host's (``counters`` holds what it saw; its heartbeat reports the
rejected and corrupted ones).

No threads, no timers: nothing happens until ``poll()``, which drains the node's bus endpoint,
answers what it found and runs what the node's own clock makes due (``tick()``: heartbeat, delayed
frames, a robot node's command watchdog). That makes a lockstep simulation deterministic. The API
for it:

    firmware = SimFirmware()                   # the simulated side of every bus
    # build the world and the simulated devices, then one node per device:
    firmware.add_robot(sim_master, bus, node_id=1)          # bus: a drivers.can.BusConfig
    firmware.add_force_sensor(sim_jr3, bus, node_id=2)
    firmware.add_tracker(sim_tracker, bus, node_id=3)
    firmware.start()                           # configure + activate the devices behind the nodes
    # the host side: one CanPort per bus, the proxies, and the master that sends the SYNC
    ports = {"can0": CanPort.open(bus, "can0")}
    resources = {"world": world, "can_buses": ports, "can_pump": firmware.poll}
    proxies = [create_device("can.robot", "master", {...,"bus": "can0"}, resources), ...]
    master = CanMaster.for_devices(proxies, ports.values())
    # per control cycle:
    master.sync()              # (a) SYNC on every bus
    firmware.poll()            # (b) every node answers it: state, wrench, position frames
    ...read the proxies...     # (c) they drain their receive queues
    ...write the commands...   # (d) command frames
    firmware.poll()            # (e) the nodes apply them to the robots
    world.step(period_s)       # (f)
    # at the end: proxies' shutdown(), firmware.close(), ports' close()

``firmware.poll()`` is the same as calling ``poll()`` on every node. ``resources["can_pump"]`` lets a
proxy that waits for a reply (``CanForceSensor.tare``) run the nodes meanwhile.

All simulated nodes on one bus share one bus endpoint (``SimFirmware.port``), for speed: python-can's
virtual bus copies every frame once per endpoint, and the nodes never listen to each other.
A node built directly on a ``BusConfig`` opens (and owns) an endpoint of its own instead, as a real
node is a separate controller.

The controller service does not use this API directly (``teleop`` never imports ``sim_backends``):
it builds ``SimFirmwareBackend``, backend ``sim.can_firmware``, through the registry, one node per
device on a virtual bus. A node also injects the frame and node faults it is given
(``drivers.faults``: drop, delay, corrupt, duplicate with a seeded probability, on its transmit
path, where a failing node or cable would act; silence, on both paths: a node without power or
cable neither sends nor hears anything, so its command watchdog sees no command). Each hit is
counted (``injected_<kind>``; a silent node's unheard frames as ``injected_silence_rx``), and the
node's clock time of the first one is kept (``first_injected_s``; ``first_injected_at_us`` in its
counters, so that a run's health report says when the fault first touched a frame). A node's
clock is its device's world time when it has a ``world`` (simulated devices), else ``time.time``.
"""

from __future__ import annotations

import copy
import random
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar, Literal

import can

from drivers import DeviceState, Firmware, ForceSensor, Health, MotionTracker, Robot, RobotCommand, RobotState
from drivers.can import catalog
from drivers.can.bus import BusConfig, CanPort
from drivers.can.e2e import CounterSource, E2EChecker, RxStatus
from drivers.can.link import NODE_STATES
from drivers.can.protocol import DecodedFrame, FrameSpec, Protocol, default_protocol
from drivers.device import Device
from drivers.errors import DeviceError, MissingResourceError
from drivers.faults import FaultSpec
from sim_backends.config import FirmwareNodeConfig, SimFirmwareConfig  # noqa: F401 - re-exported: the firmware's configuration
from sim_backends.robot import SimRobot

NodeHandler = Callable[[DecodedFrame], None]


class _LastDecoded:
    """The frame a node decoded last, for the next node handed the very same frame.

    A port hands a broadcast frame (the SYNC) to every node subscribed to it, one after the
    other. Each node still checks it with its own E2E checker (the counters are per node), but
    decoding it once is enough. Only frames that decoded are kept: a frame the protocol rejects
    is decoded, and counted as rejected, by every node, as before.
    """

    __slots__ = ("decoded", "message", "protocol")

    def __init__(self) -> None:
        self.message: can.Message | None = None
        self.protocol: Protocol | None = None
        self.decoded: DecodedFrame | None = None

    def decode(self, protocol: Protocol, message: can.Message) -> DecodedFrame | None:
        if message is self.message and protocol is self.protocol:
            return self.decoded
        decoded = protocol.decode(message)
        if decoded is not None:
            self.message, self.protocol, self.decoded = message, protocol, decoded
        return decoded


_last_decoded = _LastDecoded()


def _clock_of(device: Device) -> Callable[[], float]:
    world = getattr(device, "world", None)
    if world is not None and hasattr(world, "time_s"):
        return lambda: world.time_s
    return time.time


class SimNode:
    """Base of the simulated nodes: bus endpoint, receive pipeline, send path, heartbeat."""

    def __init__(
        self,
        device: Device,
        bus: CanPort | BusConfig,
        node_id: int,
        *,
        protocol: Protocol | None = None,
        clock: Callable[[], float] | None = None,
        heartbeat_period_s: float = 0.1,
        faults: Sequence[FaultSpec] = (),
        seed: int = 0,
    ) -> None:
        self.device = device
        self.protocol = protocol or default_protocol()
        self.owns_port = not isinstance(bus, CanPort)
        self.port = CanPort.open(bus, name=f"node {node_id}", record=False) if not isinstance(bus, CanPort) else bus
        self.layout = self.port.layout
        self.node_id = node_id
        self.name = f"{type(self).__name__}({device.name}, node {node_id})"
        self.clock = clock or _clock_of(device)
        self.heartbeat_period_s = heartbeat_period_s
        self.checker = E2EChecker()  # no staleness: a simulated node drains its queue at once
        #: what the node saw and did: rx_* per status, tx, tx_saturated, tx_error, tx_nonfinite, ...
        self.counters: Counter[str] = Counter()
        self._tx_counter = CounterSource()
        self._next_heartbeat_s: float | None = None
        # injected frame and node faults (drivers.faults), each frame drawn from a seeded generator
        self._injected_faults = tuple(f for f in faults if f.scope in ("frame", "node"))
        self._silences = tuple(f for f in self._injected_faults if f.kind == "silence")
        #: the node's clock time of the first frame an injected fault hit (None: none yet)
        self.first_injected_s: float | None = None
        self._rng = random.Random(f"{seed}:{node_id}")
        self._delayed: list[tuple[float, can.Message]] = []
        self._heartbeat = self.protocol.spec(catalog.heartbeat_frame(self.layout))
        sync = self.protocol.spec(catalog.sync_frame(self.layout))
        self.port.subscribe([sync.frame_id(0)], self._pipeline({sync.frame_id(0): self._on_sync_frame}), self.name, exclusive=False)
        self._wire()

    def _wire(self) -> None:
        """What a kind of node sets up beyond the base, at the end of ``__init__`` (its frames, the
        frames it listens to). A hook rather than an ``__init__`` of its own that forwards
        ``**kwargs``: mypyc's compiled ``super().__init__(..., **kwargs)`` passes the dict as the
        first keyword argument."""

    # -- wiring ---------------------------------------------------------------------------------
    def _listen(self, handlers: Mapping[str, NodeHandler]) -> None:
        """Receive this node's frames named in ``handlers`` (frame name -> handler(decoded))."""
        by_id = {self.protocol.spec(name).frame_id(self.node_id): h for name, h in handlers.items()}
        self.port.subscribe(by_id, self._pipeline(by_id), self.name)

    def _pipeline(self, by_id: Mapping[int, NodeHandler]) -> Callable[[can.Message], None]:
        def on_message(message: can.Message) -> None:
            if self._silences and self.silent():
                self._hit("silence_rx", self.clock())  # powerless or cut off: it hears nothing
                return
            decoded = _last_decoded.decode(self.protocol, message)
            handler = by_id.get(message.arbitration_id) if decoded is not None else None
            if decoded is None or handler is None:
                self.checker.count_rejected()
                self.counters[RxStatus.REJECTED.counter_name] += 1
                return
            status = self.checker.check(message.arbitration_id, message.data, decoded.counter, 0.0)
            self.counters[status.counter_name] += 1
            if status.usable:
                handler(decoded)

        return on_message

    def _on_sync_frame(self, frame: DecodedFrame) -> None:
        self.on_sync()
        self.heartbeat_if_due()

    def silent(self) -> bool:
        """Whether an injected ``silence`` is active now (the node neither sends nor receives)."""
        now = self.clock()
        return any(f.active(now) for f in self._silences)

    def _hit(self, kind: str, now: float) -> None:
        """Count a frame an injected fault hit; remember when the first one was."""
        self.counters[f"injected_{kind}"] += 1
        if self.first_injected_s is None:
            self.first_injected_s = now
            self.counters["first_injected_at_us"] = round(now * 1e6)

    # -- behaviour ------------------------------------------------------------------------------
    def _sample(self, read: Callable[[], Any], refused: str = "read_refused") -> Any:
        """``read()``, or None (counted as ``refused``) when the device refuses in its state."""
        try:
            return read()
        except DeviceError:
            self.counters[refused] += 1
            return None

    def on_sync(self) -> None:
        """Sample the device and publish its frames. Subclasses implement it."""

    def poll(self) -> int:
        """Drain the bus endpoint, answering every frame found, then ``tick()``. Returns frames drained."""
        count = self.port.drain()
        self.tick()
        return count

    def tick(self) -> None:
        """What the node's own clock makes due, heard or not: ``on_clock()``, the heartbeat, delayed frames."""
        self.on_clock()
        self.heartbeat_if_due()
        self.send_delayed()

    def on_clock(self) -> None:
        """Run what the node does on its own clock (a robot node's command watchdog). Subclasses may implement it."""

    def send(self, spec: FrameSpec, values: Mapping[str, float]) -> None:
        frame_id = spec.frame_id(self.node_id)
        try:
            message, saturated = self.protocol.encode(spec, self.node_id, values, self._tx_counter.next(frame_id))
        except ValueError:
            self.counters["tx_nonfinite"] += 1  # the host sees the data go stale
            return
        self.counters["tx_saturated"] += saturated
        if self._injected_faults and self._inject(message):
            return
        self._transmit(message)

    def _transmit(self, message: can.Message) -> None:
        try:
            self.port.send(message)
        except can.CanError:
            self.counters["tx_error"] += 1
            return
        self.counters["tx"] += 1

    def _inject(self, message: can.Message) -> bool:
        """Apply the active injected faults to an outgoing frame; True if they disposed of it."""
        now = self.clock()
        for fault in self._injected_faults:
            if not fault.active(now):
                continue
            kind = fault.kind
            if kind == "silence":
                self._hit("silence", now)
                return True
            if self._rng.random() >= fault.probability:
                continue
            self._hit(kind, now)
            if kind == "drop":
                return True
            if kind == "delay":
                self._delayed.append((now + fault.delay_s, message))
                return True
            if kind == "corrupt":  # after the CRC was computed: the receiver's check must fail
                data = bytearray(message.data)
                data[-1] ^= 0x01
                message.data = data
            elif kind == "duplicate":
                self._transmit(copy.copy(message))
        return False

    def send_delayed(self) -> None:
        """Send the delayed frames that are due (in the order they were delayed)."""
        if not self._delayed:
            return
        now = self.clock()
        due = [m for t, m in self._delayed if t <= now + 1e-12]
        self._delayed = [(t, m) for t, m in self._delayed if t > now + 1e-12]
        silent = bool(self._silences) and self.silent()
        for message in due:
            if silent:
                self._hit("silence", now)
            else:
                self._transmit(message)

    def heartbeat_if_due(self) -> None:
        now = self.clock()
        if self._next_heartbeat_s is None:
            self._next_heartbeat_s = now
        if now + 1e-12 < self._next_heartbeat_s:
            return
        self._next_heartbeat_s += self.heartbeat_period_s * max(1, int((now - self._next_heartbeat_s) / self.heartbeat_period_s) + 1)
        health = self.device.health()
        errors = self.checker.counts[RxStatus.REJECTED] + self.checker.counts[RxStatus.CORRUPTED]
        self.send(
            self._heartbeat,
            {
                "NodeState": NODE_STATES.index(health.state.value),
                "FaultCount": min(len(health.faults), 255),
                "RxErrorCount": min(errors, 255),
            },
        )

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self) -> None:
        """Bring the device behind the node to ACTIVE (configure and activate it as needed)."""
        if self.device.state is DeviceState.UNCONFIGURED:
            self.device.configure()
        if self.device.state is DeviceState.INACTIVE:
            self.device.activate()

    def close(self, *, shutdown_device: bool = True) -> None:
        """Leave the bus (closing the endpoint if the node owns it) and, by default, shut the device down."""
        self.port.unsubscribe(self.name)
        if self.owns_port:
            self.port.close()
        if shutdown_device:
            self.device.shutdown()

    def __repr__(self) -> str:
        return f"<{self.name} on {self.port.name!r} {self.layout}>"


class RobotNode(SimNode):
    """A robot's node: publishes ``RobotState_<axis>`` per axis on SYNC, applies ``<Profile>Command_<axis>``.

    The command watchdog, as real drives have one (CiA 402's reaction to a lost command stream):
    once ``command_timeout_s`` has passed without a command, checked on the node's own clock (``tick()``:
    every poll, heard SYNC or not, since a node cut off from the bus hears no SYNC either), the
    drive quick-stops (counted as ``command_timeout``). Its own loop, closed on the robot's true
    state (the drive's encoder, ``read_state`` of the device behind the node), brings each axis
    from the velocity it had down a ramp of ``quick_stop_deceleration_m_s2`` (CiA 402 0x6085) to
    standstill; at standstill (every axis below ``STANDSTILL_M_S`` once the ramp is over, or
    ``STANDSTILL_TIMEOUT_S`` after that at the latest) it engages the robot's holding brake and
    zeroes the efforts (counted as ``brake_engaged``). A command arriving ends the quick stop: the
    brake is released and the command applied. (A real CiA 402 drive would wait for the host to
    re-enable it; this protocol has no frame for that, and a host that commands again has its
    own supervisor to decide whether it should.)

    Why a drive loop and a brake, and why these gains. Zero effort alone does not stop the arm:
    eq. (5) has no friction, so a PHANToM with zero effort coasts at its last velocity, and the
    tissue's force is a signal in this simulation, not a force on the plant. The loop is what a
    drive does in quick stop: a velocity reference ramped down at the deceleration, the ramp's
    acceleration as feedforward and a proportional velocity term,

        u = [ (v_ref(t + T) - v_ref(t)) + VELOCITY_LOOP_FRACTION (v_ref(t) - v) ] / (g T),

    with ``g`` the axis's acceleration per effort (``SimRobot.acceleration_per_effort``) and ``T``
    the node's period (its last tick interval: 1 ms in the service's 1 kHz cycle, since the node
    acts at its polls and the effort holds until the next). The feedforward gives the documented
    deceleration; the feedback only corrects. Its gain is a tenth of the rigid-body deadbeat gain
    because the PHANToM's cable mode (zeros at 303 rad/s, poles at 679 rad/s) has five times the
    rigid gain above its resonance: sampled at 1 kHz, the loop on eq. (5) is stable up to about
    0.4 of deadbeat, and at 0.1 its poles are at 0.87 (real) and 0.59, so a velocity error halves
    in about 5 ms (for the Quanser model every fraction up to 1 is stable). A velocity loop does
    not hold a position, and a frictionless axis would drift on its residual velocity, so at
    standstill the brake holds (``SimRobot.engage_brake``: the world's physics steps leave a held
    axis at rest, ``LinearAxis.hold``), as a drive engages its holding brake after a quick stop.
    A robot that is not a ``SimRobot`` (no model gain, no brake) only gets zero efforts.

    ``command_timeout_s`` and ``quick_stop_deceleration_m_s2``: ``"robot"`` (the default) takes
    the simulated robot's own (its ``simulated:`` section, ``SimRobotConfig``: on, 10 ms, 20 m/s^2);
    ``command_timeout_s=None`` turns the watchdog off. The watchdog arms at the first command.
    """

    #: standstill: every axis slower than this (m/s) once the ramp is over (CiA 402's velocity window)
    STANDSTILL_M_S = 1e-3
    #: the brake engages this long after the ramp ended at the latest, whatever the velocity
    STANDSTILL_TIMEOUT_S = 0.1
    #: the quick stop's velocity feedback, as a fraction of the rigid-body deadbeat gain 1 / (g T)
    VELOCITY_LOOP_FRACTION = 0.1

    def __init__(
        self,
        robot: Robot,
        bus: CanPort | BusConfig,
        node_id: int,
        *,
        profile: str | None = None,
        command_timeout_s: float | Literal["robot"] | None = "robot",
        quick_stop_deceleration_m_s2: float | Literal["robot"] = "robot",
        protocol: Protocol | None = None,
        clock: Callable[[], float] | None = None,
        heartbeat_period_s: float = 0.1,
        faults: Sequence[FaultSpec] = (),
        seed: int = 0,
    ) -> None:
        # SimNode's keywords spelled out, not forwarded as **kwargs (see SimNode._wire)
        super().__init__(robot, bus, node_id, protocol=protocol, clock=clock, heartbeat_period_s=heartbeat_period_s, faults=faults, seed=seed)
        self.robot = robot
        self.profile = profile or robot_profile(robot)
        self._states = [self.protocol.spec(catalog.state_frame(a, self.layout)) for a in robot.axis_names]
        commands = [catalog.command_frame(self.profile, a, self.layout) for a in robot.axis_names]
        self._efforts = [0.0] * len(commands)
        self._sim = robot if isinstance(robot, SimRobot) else None
        if command_timeout_s == "robot":
            command_timeout_s = self._sim.command_timeout_s if self._sim is not None else None
        if quick_stop_deceleration_m_s2 == "robot":
            quick_stop_deceleration_m_s2 = self._sim.quick_stop_deceleration_m_s2 if self._sim is not None else 20.0
        self.command_timeout_s: float | None = command_timeout_s
        self.quick_stop_deceleration_m_s2: float = quick_stop_deceleration_m_s2
        self._last_command_s: float | None = None
        #: "enabled" (following commands), "quick_stop" (ramping down) or "braked" (at standstill, brake on)
        self.drive_state = "enabled"
        self._ramp_start_s = 0.0
        self._ramp_from_m_s: list[float] = []
        self._last_tick_s: float | None = None
        self._period_s = 1e-3  # the node's tick interval, until it has seen one
        self._listen({name: self._command_handler(i) for i, name in enumerate(commands)})

    def _command_handler(self, axis: int) -> NodeHandler:
        def on_command(frame: DecodedFrame) -> None:
            if self.drive_state != "enabled":
                self._resume()
            self._efforts[axis] = frame.values["Effort"]
            self._last_command_s = self.clock()
            self._apply()

        return on_command

    def _apply(self) -> None:
        try:
            self.robot.write_command(RobotCommand(self.clock(), tuple(self._efforts)))
        except DeviceError:
            self.counters["command_refused"] += 1

    def on_clock(self) -> None:
        """The command watchdog and the quick stop, on the node's clock (see the class docstring)."""
        now = self.clock()
        last_tick = self._last_tick_s
        if last_tick is not None and now <= last_tick:
            return  # a second poll at the same instant: nothing new
        if last_tick is not None:
            self._period_s = now - last_tick
        self._last_tick_s = now
        state = self.drive_state
        if state == "enabled":
            timeout, last = self.command_timeout_s, self._last_command_s
            if timeout is not None and last is not None and now - last >= timeout - 1e-9:  # 1e-9: float time
                self.counters["command_timeout"] += 1
                self._start_quick_stop(now)
        elif state == "quick_stop":
            self._quick_stop_step(now)

    def _start_quick_stop(self, now: float) -> None:
        self._efforts = [0.0] * len(self._efforts)
        sim = self._sim
        measured = self._sample(sim.read_state) if sim is not None else None
        if sim is None or measured is None:
            self._apply()  # no model, no brake (or no state): zero effort is all this drive can do
            return
        self.drive_state = "quick_stop"
        self._ramp_start_s = now
        self._ramp_from_m_s = list(measured.velocities_m_s)
        self._quick_stop_step(now, measured)

    def _ramp(self, axis: int, t_s: float) -> float:
        """The quick stop's velocity reference of ``axis`` at ``t_s``: down at the deceleration, then 0."""
        v0 = self._ramp_from_m_s[axis]
        speed = abs(v0) - self.quick_stop_deceleration_m_s2 * (t_s - self._ramp_start_s)
        return 0.0 if speed <= 0.0 else (speed if v0 > 0.0 else -speed)

    def _quick_stop_step(self, now: float, measured: RobotState | None = None) -> None:
        sim = self._sim
        assert sim is not None
        if measured is None:
            measured = self._sample(sim.read_state)
            if measured is None:
                return
        period = self._period_s
        ramp_over_s = max(abs(v) for v in self._ramp_from_m_s) / self.quick_stop_deceleration_m_s2
        over_for = now - self._ramp_start_s - ramp_over_s
        still = all(abs(v) < self.STANDSTILL_M_S for v in measured.velocities_m_s)
        if over_for >= 0.0 and (still or over_for >= self.STANDSTILL_TIMEOUT_S):
            sim.engage_brake()
            self._efforts = [0.0] * len(self._efforts)
            self.drive_state = "braked"
            self.counters["brake_engaged"] += 1
            self._apply()
            return
        fraction = self.VELOCITY_LOOP_FRACTION
        for i, (v, gain, limit) in enumerate(zip(measured.velocities_m_s, sim.acceleration_per_effort, sim.effort_limits)):
            reference = self._ramp(i, now)
            effort = ((self._ramp(i, now + period) - reference) + fraction * (reference - v)) / (gain * period)
            self._efforts[i] = min(limit, max(-limit, effort))
        self._apply()

    def _resume(self) -> None:
        """A command came: leave the quick stop, release the brake."""
        if self._sim is not None and self.drive_state == "braked":
            self._sim.release_brake()
        self.drive_state = "enabled"
        self.counters["command_resumed"] += 1

    def on_sync(self) -> None:
        self.on_clock()
        state = self._sample(self.robot.read_state)
        if state is None:
            return
        for spec, position, velocity in zip(self._states, state.positions_m, state.velocities_m_s):
            self.send(spec, {"Position": position, "Velocity": velocity})


class ForceSensorNode(SimNode):
    """A force sensor's node: publishes the wrench frame(s) on SYNC; answers ``SensorTare`` with ``Bias``."""

    def _wire(self) -> None:
        sensor = self.device
        if not isinstance(sensor, ForceSensor):
            raise TypeError(f"{self.name}: a force sensor node runs a ForceSensor, not a {type(sensor).__name__}")
        self.sensor = sensor
        self._wrench = [self.protocol.spec(n) for n in catalog.wrench_frames(self.layout)]
        self._bias = [self.protocol.spec(n) for n in catalog.bias_frames(self.layout)]
        self._listen({catalog.tare_frame(self.layout): self._on_tare})

    def _publish(self, specs: list[FrameSpec], axes: tuple[float, ...]) -> None:
        values = dict(zip(catalog.WRENCH_SIGNALS, axes))
        for spec in specs:
            self.send(spec, values)

    def on_sync(self) -> None:
        wrench = self._sample(self.sensor.read_wrench)
        if wrench is not None:
            self._publish(self._wrench, wrench.axes())

    def _on_tare(self, frame: DecodedFrame) -> None:
        bias = self._sample(lambda: self.sensor.tare(max(1, int(frame.values["Samples"]))), "tare_refused")
        if bias is None:
            return
        self.counters["tare"] += 1
        self._publish(self._bias, bias.axes())


class TrackerNode(SimNode):
    """A motion tracker's node: publishes ``TrackerPosition_<axis>`` per axis on SYNC."""

    def _wire(self) -> None:
        tracker = self.device
        if not isinstance(tracker, MotionTracker):
            raise TypeError(f"{self.name}: a tracker node runs a MotionTracker, not a {type(tracker).__name__}")
        self.tracker = tracker
        self._positions = [self.protocol.spec(catalog.tracker_frame(a, self.layout)) for a in tracker.axis_names]

    def on_sync(self) -> None:
        position = self._sample(self.tracker.read_position)
        if position is None:
            return
        for spec, value in zip(self._positions, position.positions_m):
            self.send(spec, {"Position": value})


def robot_profile(robot: Robot) -> str:
    """The command-frame profile of a simulated robot: ``phantom`` or ``quanser``."""
    from sim_backends.phantom import SimPhantom
    from sim_backends.quanser import SimQuanserPlanar

    if isinstance(robot, SimQuanserPlanar):
        return "quanser"
    if isinstance(robot, SimPhantom):
        return "phantom"
    raise ValueError(f"{robot.name}: cannot tell its CAN profile; pass profile='phantom' or 'quanser'")


class SimFirmware:
    """Every simulated node of a run, and one shared firmware-side endpoint per bus."""

    def __init__(self, protocol: Protocol | None = None) -> None:
        self.protocol = protocol or default_protocol()
        self.nodes: list[SimNode] = []
        self._ports: dict[tuple[str, str], CanPort] = {}

    def port(self, bus: BusConfig) -> CanPort:
        """The firmware side's endpoint on ``bus``, opened on first use (never records: the host does)."""
        port = self._ports.get(bus.key)
        if port is None:
            port = self._ports[bus.key] = CanPort.open(bus, name=f"firmware:{bus.channel}", record=False)
        elif port.config.frame_layout != bus.frame_layout:
            raise ValueError(f"bus {bus.channel!r} is declared with both {port.layout} and {bus.frame_layout} layouts")
        return port

    def add(self, node: SimNode) -> SimNode:
        self.nodes.append(node)
        return node

    def add_robot(self, robot: Robot, bus: BusConfig, node_id: int, **kwargs: Any) -> RobotNode:
        return self.add(RobotNode(robot, self.port(bus), node_id, protocol=self.protocol, **kwargs))  # type: ignore[return-value]

    def add_force_sensor(self, sensor: ForceSensor, bus: BusConfig, node_id: int, **kwargs: Any) -> ForceSensorNode:
        return self.add(ForceSensorNode(sensor, self.port(bus), node_id, protocol=self.protocol, **kwargs))  # type: ignore[return-value]

    def add_tracker(self, tracker: MotionTracker, bus: BusConfig, node_id: int, **kwargs: Any) -> TrackerNode:
        return self.add(TrackerNode(tracker, self.port(bus), node_id, protocol=self.protocol, **kwargs))  # type: ignore[return-value]

    def start(self) -> None:
        for node in self.nodes:
            node.start()

    def poll(self) -> None:
        """Every node answers what reached it: each shared endpoint is drained once, then heartbeats."""
        for port in self._ports.values():
            port.drain()
        for node in self.nodes:
            if node.owns_port:
                node.port.drain()
            node.tick()

    def close(self, *, shutdown_devices: bool = True) -> None:
        for node in self.nodes:
            node.close(shutdown_device=shutdown_devices)
        for port in self._ports.values():
            port.close()
        self.nodes.clear()
        self._ports.clear()

    def __enter__(self) -> SimFirmware:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ------------------------------------------------------------------------------------------------
def behind_bus_resources(name: str, resources: Mapping[str, Any]) -> tuple[Mapping[str, Device], Mapping[str, BusConfig]]:
    """What a firmware backend is built from: the simulated devices it runs and the buses by name."""
    devices = resources.get("simulated_devices")
    buses = resources.get("bus_configs")
    if devices is None or buses is None:
        raise MissingResourceError(f"{name}: needs resources 'simulated_devices' and 'bus_configs'")
    return devices, buses


class SimFirmwareBackend(Firmware):
    """Backend ``sim.can_firmware``: a ``SimFirmware`` as a device the service can own.

    The service builds it for the devices of a configuration that sit on a virtual bus with a
    ``simulated:`` section; ``configure`` brings the simulated devices behind the nodes to ACTIVE,
    ``poll`` runs every node once, ``shutdown`` takes the nodes off the buses and shuts the devices down.
    """

    Config: ClassVar[type[SimFirmwareConfig]] = SimFirmwareConfig

    def __init__(self, name: str, config: SimFirmwareConfig, resources: dict[str, Any]) -> None:
        super().__init__(name)
        self.config = config
        devices, buses = behind_bus_resources(name, resources)
        self.firmware = SimFirmware()
        for node in config.nodes:
            if node.device not in devices:
                raise MissingResourceError(f"{name}: node {node.node_id} runs device {node.device!r}, which was not built")
            if node.bus not in buses:
                raise MissingResourceError(f"{name}: node {node.node_id} is on bus {node.bus!r}, which is not declared")
            device, bus = devices[node.device], buses[node.bus]
            common: dict[str, Any] = {"heartbeat_period_s": node.heartbeat_period_s, "faults": node.faults, "seed": node.seed}
            if isinstance(device, Robot):
                self.firmware.add_robot(device, bus, node.node_id, profile=node.profile,
                                        command_timeout_s=node.command_timeout_s,
                                        quick_stop_deceleration_m_s2=node.quick_stop_deceleration_m_s2, **common)
            elif isinstance(device, ForceSensor):
                self.firmware.add_force_sensor(device, bus, node.node_id, **common)
            elif isinstance(device, MotionTracker):
                self.firmware.add_tracker(device, bus, node.node_id, **common)
            else:
                raise TypeError(f"{name}: device {node.device!r} is a {type(device).__name__}; a node runs a robot, "
                                "a force sensor or a motion tracker")

        self.nodes: tuple[SimNode, ...] = tuple(self.firmware.nodes)  # kept after shutdown, for their counters

    def health(self) -> Health:
        """The nodes' counters as ``<device>.<counter>`` (what each node received, rejected, sent)."""
        base = super().health()
        counters = dict(base.counters)
        for node in self.nodes:
            counters.update({f"{node.device.name}.{k}": v for k, v in sorted(node.counters.items())})
        return Health(base.device, base.state, base.faults, counters)

    def _on_configure(self) -> None:
        self.firmware.start()

    def _poll(self) -> None:
        self.firmware.poll()

    def _on_shutdown(self) -> None:
        self.firmware.close()
