"""CAN-backed device proxies: a ``Robot``, a ``ForceSensor`` and a ``MotionTracker`` on a python-can bus.

Backends ``can.robot`` (``CanRobot``), ``can.force_sensor`` (``CanForceSensor``) and
``can.heart_tracker`` (``CanHeartTracker``). Each talks to one firmware node (``node_id``) on a bus
that is either its own (``bus:`` a ``BusConfig``: opened at configure, closed at shutdown) or shared
(``bus:`` a name in ``resources["can_buses"]``, a mapping of ``CanPort``: the owner opens and closes it).

Per control cycle the controller side sends a SYNC on every bus (``drivers.can.master.CanMaster``);
the nodes answer with their frames; a read drains the bus (waiting up to the bus's
``receive_timeout_s`` for this cycle's frames; not at all if an earlier read on the shared port
already brought this device's answer) and returns the latest valid value, stamped with the time it
was received; a write encodes and sends the command frames. See ``drivers.can.link`` for the
counters, the clock and the staleness fault.

Quantization these frames add (``teleop.dbc``): positions 1 nm; velocities 1 um/s (classic) or
10 nm/s (FD); PHANToM efforts 1e-9 model units, Quanser efforts 1 uN; forces 4 mN (classic) or
0.1 mN (FD); torques 1e-4 N·m (classic) or 1e-6 N·m (FD). Each is finer than the device's own
resolution except where a simulated device has none (robot positions and velocities).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from typing import Any, ClassVar

from drivers.can import catalog
from drivers.can.bus import CanPort
from drivers.can.config import (  # noqa: F401 - re-exported: the proxies' configuration
    CanForceSensorConfig,
    CanHeartTrackerConfig,
    CanRobotConfig,
    Six,
)
from drivers.can.link import CanLink
from drivers.can.protocol import DecodedFrame, FrameSpec
from drivers.errors import CommandError, DeviceError
from drivers.interfaces import ForceSensor, MotionTracker, Robot
from drivers.presets import ROBOT_PRESETS
from drivers.types import RobotCommand, RobotState, TrackedPosition, Wrench


def _check_in_range(device: str, spec_name: str, signal: str, limits: tuple[float, float], lo: float, hi: float) -> None:
    if lo < limits[0] or hi > limits[1]:
        raise ValueError(
            f"{device}: {spec_name}.{signal} carries {limits[0]:g}..{limits[1]:g}, less than the device's "
            f"range {lo:g}..{hi:g}; use the FD layout or narrow the range"
        )


class _Parts:
    """A value assembled from several frames: when each part came, and the SYNC count it answered."""

    __slots__ = ("rx_s", "sync_seen")

    def __init__(self, n: int) -> None:
        self.rx_s = [0.0] * n
        self.sync_seen = [0] * n

    def reset(self, t_s: float) -> None:
        self.rx_s[:] = [t_s] * len(self.rx_s)
        self.sync_seen[:] = [0] * len(self.sync_seen)

    def oldest_rx_s(self) -> float:
        return min(self.rx_s)


# ------------------------------------------------------------------------------------------------
class CanRobot(Robot):
    """A robot behind a CAN node: one state frame and one command frame per axis and cycle."""

    Config: ClassVar[type[CanRobotConfig]] = CanRobotConfig

    def __init__(self, name: str, config: CanRobotConfig, resources: dict[str, Any]) -> None:
        super().__init__(name)
        self.config = config
        preset = ROBOT_PRESETS[config.profile]
        limit, workspace, unit = preset.effort_limit, preset.workspace_m, preset.effort_unit
        self.axis_names = tuple(config.axes)
        self.effort_unit = unit
        self.effort_limits = tuple((config.effort_limit or limit) for _ in config.axes)
        limits = config.position_limits_m or [(-workspace[a] / 2, workspace[a] / 2) for a in config.axes]
        self.position_limits_m = tuple((float(lo), float(hi)) for lo, hi in limits)
        self._link = CanLink(self, config, resources)
        n = len(self.axis_names)
        self._positions = [0.0] * n
        self._velocities = [0.0] * n
        self._parts = _Parts(n)
        self._latest: RobotState | None = None
        self._command_specs: tuple[FrameSpec, ...] = ()

    @property
    def port(self) -> CanPort | None:
        """The bus endpoint, once configured (``CanMaster.for_devices`` looks for it)."""
        return self._link.port

    @property
    def link(self) -> CanLink:
        return self._link

    def _on_configure(self) -> None:
        link = self._link
        link.open()
        try:
            layout = link.layout
            states = [link.spec(catalog.state_frame(a, layout)) for a in self.axis_names]
            self._command_specs = tuple(
                link.spec(catalog.command_frame(self.config.profile, a, layout)) for a in self.axis_names
            )
            for spec, (lo, hi) in zip(states, self.position_limits_m):
                _check_in_range(self.name, spec.name, "Position", spec.limits["Position"], lo, hi)
            for spec, limit in zip(self._command_specs, self.effort_limits):
                _check_in_range(self.name, spec.name, "Effort", spec.limits["Effort"], -limit, limit)
            handlers: dict[str, Callable[[DecodedFrame, float], None]] = {
                spec.name: self._state_handler(i) for i, spec in enumerate(states)
            }
            handlers[catalog.heartbeat_frame(layout)] = link.on_heartbeat
            link.subscribe(handlers)
        except Exception:
            link.close()
            raise

    def _state_handler(self, axis: int) -> Callable[[DecodedFrame, float], None]:
        positions, velocities, parts = self._positions, self._velocities, self._parts

        def on_state(frame: DecodedFrame, rx_time_s: float) -> None:
            values = frame.values
            positions[axis] = values["Position"]
            velocities[axis] = values["Velocity"]
            parts.rx_s[axis] = rx_time_s
            parts.sync_seen[axis] = self._link.sync_count
            self._latest = None

        return on_state

    def _on_activate(self) -> None:
        self._link.activate()
        self._parts.reset(self._link.activated_s)
        self._latest = None

    def _read_state(self) -> RobotState:
        link, parts = self._link, self._parts
        link.wait_for_cycle(parts.sync_seen)
        oldest = parts.oldest_rx_s()
        link.check_fresh(oldest, "state")
        state = self._latest
        if state is None:
            state = self._latest = RobotState(oldest, tuple(self._positions), tuple(self._velocities))
        return state

    def _write_command(self, command: RobotCommand) -> None:
        efforts = command.efforts
        if len(efforts) != len(self._command_specs):
            raise CommandError(
                f"{self.name}: command has {len(efforts)} efforts, the robot has {len(self._command_specs)} axes {self.axis_names}"
            )
        for i, effort in enumerate(efforts):
            if not math.isfinite(effort):
                raise CommandError(f"{self.name}: effort for axis {self.axis_names[i]!r} is {effort}, not finite")
        send = self._link.send
        for spec, effort in zip(self._command_specs, efforts):
            send(spec, {"Effort": effort})

    def _on_deactivate(self) -> None:
        # Stop the actuators: a zero command, best effort (the node's own watchdog is the backstop).
        for spec in self._command_specs:
            self._link.send(spec, {"Effort": 0.0})

    def _on_shutdown(self) -> None:
        self._link.close()

    def _on_recover(self) -> None:
        self._link.close()


# ------------------------------------------------------------------------------------------------
class CanForceSensor(ForceSensor):
    """A 6-axis force/torque sensor behind a CAN node.

    ``tare`` is done on the node, as JR3 and ATI boards do it: the proxy sends ``SensorTare``, the
    node averages fresh samples, subtracts them from then on and answers with the bias it removed
    (``Bias*`` frames), which ``tare`` returns. While it waits, it calls ``resources["can_pump"]``
    if given: in a single-threaded lockstep simulation that is what lets the simulated node answer
    (``sim_backends.can_nodes.SimFirmware.poll``); on hardware the node answers by itself.
    """

    Config: ClassVar[type[CanForceSensorConfig]] = CanForceSensorConfig

    def __init__(self, name: str, config: CanForceSensorConfig, resources: dict[str, Any]) -> None:
        super().__init__(name)
        self.config = config
        self.rated_range = config.rated_range  # type: ignore[assignment]
        self.resolution = config.resolution  # type: ignore[assignment]
        self.sample_rate_hz = config.sample_rate_hz  # type: ignore[assignment]
        self._link = CanLink(self, config, resources)
        self._pump: Callable[[], object] | None = resources.get("can_pump")
        self._values = dict.fromkeys(catalog.WRENCH_SIGNALS, 0.0)
        self._bias = dict.fromkeys(catalog.WRENCH_SIGNALS, 0.0)
        self._parts = _Parts(1)
        self._bias_seen: list[int] = []
        self._wrench: Wrench | None = None
        self._tare_spec: FrameSpec | None = None

    @property
    def port(self) -> CanPort | None:
        """The bus endpoint, once configured (``CanMaster.for_devices`` looks for it)."""
        return self._link.port

    @property
    def link(self) -> CanLink:
        return self._link

    def _on_configure(self) -> None:
        link = self._link
        link.open()
        try:
            layout = link.layout
            wrench = [link.spec(n) for n in catalog.wrench_frames(layout)]
            bias = [link.spec(n) for n in catalog.bias_frames(layout)]
            self._tare_spec = link.spec(catalog.tare_frame(layout))
            for spec in wrench:
                for signal in spec.signals:
                    r = self.rated_range[catalog.WRENCH_SIGNALS.index(signal)]
                    _check_in_range(self.name, spec.name, signal, spec.limits[signal], -r, r)
            self._parts = _Parts(len(wrench))
            self._bias_seen = [0] * len(bias)
            handlers: dict[str, Callable[[DecodedFrame, float], None]] = {}
            handlers.update({spec.name: self._wrench_handler(i) for i, spec in enumerate(wrench)})
            handlers.update({spec.name: self._bias_handler(i) for i, spec in enumerate(bias)})
            handlers[catalog.heartbeat_frame(layout)] = link.on_heartbeat
            link.subscribe(handlers)
        except Exception:
            link.close()
            raise

    def _wrench_handler(self, part: int) -> Callable[[DecodedFrame, float], None]:
        values, parts = self._values, self._parts

        def on_wrench(frame: DecodedFrame, rx_time_s: float) -> None:
            decoded = frame.values
            for signal in frame.spec.signals:
                values[signal] = decoded[signal]
            parts.rx_s[part] = rx_time_s
            parts.sync_seen[part] = self._link.sync_count
            self._wrench = None

        return on_wrench

    def _bias_handler(self, part: int) -> Callable[[DecodedFrame, float], None]:
        def on_bias(frame: DecodedFrame, rx_time_s: float) -> None:
            for signal in frame.spec.signals:
                self._bias[signal] = frame.values[signal]
            self._bias_seen[part] += 1

        return on_bias

    def _on_activate(self) -> None:
        self._link.activate()
        self._parts.reset(self._link.activated_s)
        self._wrench = None

    def _read_wrench(self) -> Wrench:
        link, parts = self._link, self._parts
        link.wait_for_cycle(parts.sync_seen)
        oldest = parts.oldest_rx_s()
        link.check_fresh(oldest, "wrench")
        wrench = self._wrench
        if wrench is None:
            v = self._values
            wrench = self._wrench = Wrench(oldest, v["Fx"], v["Fy"], v["Fz"], v["Tx"], v["Ty"], v["Tz"])
        return wrench

    def _tare(self, samples: int) -> Wrench:
        link, spec, port = self._link, self._tare_spec, self._link.port
        if spec is None or port is None:
            raise DeviceError(f"{self.name}: tare() needs the CAN link open (configure first)")
        before = list(self._bias_seen)

        def answered() -> bool:  # every Bias part arrived since the request
            return all(seen > b for seen, b in zip(self._bias_seen, before))

        if not link.send(spec, {"Samples": min(samples, 0xFFFF)}):
            raise DeviceError(f"{self.name}: could not send the tare request to node {link.node_id}")
        deadline = time.monotonic() + self.config.tare_timeout_s
        while True:
            if self._pump is not None:
                self._pump()  # lockstep: let the simulated node answer
                done = port.wait(0.0, answered)
            else:
                done = port.wait(max(0.0, deadline - time.monotonic()), answered)
            if done:
                break
            if time.monotonic() >= deadline:
                hint = "" if self._pump is not None else " (a simulated node needs resources['can_pump'] to answer in lockstep)"
                raise DeviceError(
                    f"{self.name}: node {link.node_id} did not answer the tare request within "
                    f"{self.config.tare_timeout_s} s{hint}"
                )
        b = self._bias
        return Wrench(link.clock(), b["Fx"], b["Fy"], b["Fz"], b["Tx"], b["Ty"], b["Tz"])

    def _on_shutdown(self) -> None:
        self._link.close()

    def _on_recover(self) -> None:
        self._link.close()


# ------------------------------------------------------------------------------------------------
class CanHeartTracker(MotionTracker):
    """A motion tracker (the heart simulator's cam follower) behind a CAN node: one frame per axis and cycle."""

    Config: ClassVar[type[CanHeartTrackerConfig]] = CanHeartTrackerConfig

    def __init__(self, name: str, config: CanHeartTrackerConfig, resources: dict[str, Any]) -> None:
        super().__init__(name)
        self.config = config
        self.axis_names = tuple(config.axes)
        self._link = CanLink(self, config, resources)
        self._positions = [0.0] * len(self.axis_names)
        self._parts = _Parts(len(self.axis_names))
        self._position: TrackedPosition | None = None

    @property
    def port(self) -> CanPort | None:
        """The bus endpoint, once configured (``CanMaster.for_devices`` looks for it)."""
        return self._link.port

    @property
    def link(self) -> CanLink:
        return self._link

    def _on_configure(self) -> None:
        link = self._link
        link.open()
        try:
            layout = link.layout
            handlers: dict[str, Callable[[DecodedFrame, float], None]] = {
                catalog.tracker_frame(a, layout): self._position_handler(i) for i, a in enumerate(self.axis_names)
            }
            handlers[catalog.heartbeat_frame(layout)] = link.on_heartbeat
            link.subscribe(handlers)
        except Exception:
            link.close()
            raise

    def _position_handler(self, axis: int) -> Callable[[DecodedFrame, float], None]:
        positions, parts = self._positions, self._parts

        def on_position(frame: DecodedFrame, rx_time_s: float) -> None:
            positions[axis] = frame.values["Position"]
            parts.rx_s[axis] = rx_time_s
            parts.sync_seen[axis] = self._link.sync_count
            self._position = None

        return on_position

    def _on_activate(self) -> None:
        self._link.activate()
        self._parts.reset(self._link.activated_s)
        self._position = None

    def _read_position(self) -> TrackedPosition:
        link, parts = self._link, self._parts
        link.wait_for_cycle(parts.sync_seen)
        oldest = parts.oldest_rx_s()
        link.check_fresh(oldest, "position")
        position = self._position
        if position is None:
            position = self._position = TrackedPosition(oldest, tuple(self._positions))
        return position

    def _on_shutdown(self) -> None:
        self._link.close()

    def _on_recover(self) -> None:
        self._link.close()


def can_devices(devices: Mapping[str, Any]) -> dict[str, CanRobot | CanForceSensor | CanHeartTracker]:
    """The CAN proxies among ``devices`` (name -> device)."""
    return {n: d for n, d in devices.items() if isinstance(d, (CanRobot, CanForceSensor, CanHeartTracker))}
