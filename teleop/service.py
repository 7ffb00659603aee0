"""The controller service: builds devices from the configuration, owns their lifecycle, runs the loop.

Build order: the world (if the configuration has one) first, since simulated devices attach to
it, then the devices in the order the file lists them. Start: configure all, tare the force
sensors (robots at rest, out of contact), activate all. Each cycle, as in ros2_control:

    read (robots, sensors, heart tracker) -> Controller.update -> write (robots) -> [world.step]

Clocks: ``lockstep`` advances the simulated world one period per cycle as fast as the machine
allows; ``wall`` paces cycles on ``time.perf_counter`` deadlines at the configured rate (with a
world present it is still stepped one period per cycle), and records how late each cycle
started. SIGINT and SIGTERM end the loop after the current cycle; devices are then deactivated
and shut down in reverse order, and the telemetry is flushed, whatever ended the run.
"""

from __future__ import annotations

import gc
import signal
import sys
import threading
import time
from collections import ChainMap
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from drivers import Device, DeviceState, Firmware, ForceSensor, Health, MotionTracker, Robot, Simulator, create_device
from drivers.faults import FaultSpec
from drivers.errors import DeviceError
from drivers.histogram import Histogram
from drivers.transport import FirmwareGroup, Transport
from teleop.config import ConfigError, ConfigIssue, LoadedConfig
from teleop import realtime
from teleop.controller import Controller
from teleop.loop import ControlLoop
from teleop.safety import SafetyFault, Supervisor, reference_limits
from teleop.live import LivePublisher
from teleop.telemetry import McapTelemetryWriter, TelemetryWriter


#: the wall-clock figures of metrics.json (``RunResult.wall_clock_metrics``)
WALL_CLOCK_METRICS = ("missed_deadlines", "lateness_p50", "lateness_p99", "lateness_max",
                      "frame_round_trip_p50_s", "frame_round_trip_p99_s")


@dataclass
class RunResult:
    cycles: int
    sim_time_s: float
    wall_s: float
    stopped_by: str | None = None  # "SIGINT", "SIGTERM", an exception message, or None
    #: rows written to the telemetry file (``teleop report`` checks a recording against it)
    telemetry_rows: int | None = None
    late_cycles: int = 0
    #: wall clock only (None on the lockstep clock): how late the cycles started, and each cycle's
    #: CAN frame round trip (None without a bus); histograms, bounded whatever the run's length
    lateness: Histogram | None = None
    round_trip: Histogram | None = None
    telemetry_path: Path | None = None
    #: the supervisor's state at the end ("ok", "hold", "retreat"; "off" without one) and every fault it logged
    safety_state: str = "off"
    faults: list[SafetyFault] = field(default_factory=list)

    def wall_clock_metrics(self, period_s: float) -> dict[str, float | None]:
        """metrics.json's wall-clock figures: ``missed_deadlines`` (the fraction of cycles that started
        more than a period late), ``lateness_p50/p99/max`` of cycle starts (fractions of the period),
        ``frame_round_trip_p50_s/p99_s`` (the SYNC sent to the last reply of its cycle received);
        the quantiles to 1 % of themselves (``drivers.histogram``). None where they do not apply:
        every one on the lockstep clock, the round trip without a bus."""
        lateness, trip = self.lateness, self.round_trip
        late = lateness is not None and lateness.count > 0
        timed = trip is not None and trip.count > 0
        return {
            "missed_deadlines": self.late_cycles / max(1, self.cycles) if lateness is not None else None,
            "lateness_p50": lateness.quantile(0.5) / period_s if late else None,
            "lateness_p99": lateness.quantile(0.99) / period_s if late else None,
            "lateness_max": lateness.max_s / period_s if late else None,
            "frame_round_trip_p50_s": trip.quantile(0.5) if timed and lateness is not None else None,
            "frame_round_trip_p99_s": trip.quantile(0.99) if timed and lateness is not None else None,
        }


class Service:
    def __init__(self, loaded: LoadedConfig, output_dir: Path | None = None, source: str = "configuration") -> None:
        self.loaded = loaded
        self.run_config = loaded.run
        self.output_dir = output_dir  # where relative CAN record files go
        self.world: Simulator | None = None
        #: the transports the devices talk over (drivers.transport), each assembled by itself
        self.transports: list[Transport] = []
        #: the simulated side behind the transports, polled by the loop (None: nothing simulated behind one)
        self.firmware: Firmware | None = None
        self.supervisor: Supervisor | None = None
        self.devices: dict[str, Device] = {}
        self._stop_reason: str | None = None
        self._loop: ControlLoop | None = None  # while run() runs
        #: a benchmark's per-part timing of each cycle, handed to the loop (``ControlLoop.profile``)
        self.profile: list[float] | None = None
        #: the result of the latest run(), filled in as far as it got even when the run raised
        self.result: RunResult | None = None
        self.source = source  # the configuration's file, for the errors build() reports
        self._building = "devices"  # the section build() is building, for its errors

    # -- composition --------------------------------------------------------------------------
    def build(self, *, open_buses: bool = True) -> None:
        """Build the world, the firmware behind the virtual buses, and the devices, in that order.

        A backend's constructor is the last judge of its configuration (an axis its world lacks, a
        sample rate above the physics rate, a simulated device without a world): what it refuses
        is a ``ConfigError`` naming the section (``devices.NAME``, ``world``, ...), as ``validate``
        reports it. ``open_buses=False`` (``teleop validate``) opens no bus but the in-process
        virtual ones, so that a hardware configuration validates without its hardware.
        """
        try:
            self._build(open_buses)
        except ConfigError:
            raise
        except _CONSTRUCTOR_ERRORS as exc:
            raise ConfigError([ConfigIssue(self._building, str(exc))], self.source) from None

    def build_simulated_side(self) -> None:
        """Build only what a rig runs (``teleop rig``): the world and the firmware behind the buses.

        No host device, no controller: the host is another process. The ports the transports open
        for the host's devices are closed again at once, so that nothing queues frames nobody reads.
        """
        try:
            self._build(open_buses=False, simulated_side_only=True)
        except ConfigError:
            raise
        except _CONSTRUCTOR_ERRORS as exc:
            raise ConfigError([ConfigIssue(self._building, str(exc))], self.source) from None

    def _build(self, open_buses: bool, simulated_side_only: bool = False) -> None:
        run, loaded = self.run_config, self.loaded
        resources: dict[str, Any] = {"seed": run.seed, "faults": self._faults_by_device()}
        network = loaded.network
        self.transports = [cls(network, self.output_dir) for cls in loaded.transport_classes]
        behind: dict[Transport, list[str]] = {
            t: [name for name in t.devices(network) if t.runs_simulated(network, name)] for t in self.transports}
        carried = {name for t in self.transports for name in t.devices(network)}
        in_process = [name for name in run.devices if name not in carried]
        # A hardware configuration may carry a world for `--backend sim`; it is built only when some
        # device is simulated in this process.
        if run.world is not None and (in_process or any(behind.values())):
            self._building = "world"
            world = create_device(run.world.backend, "world", loaded.world, resources)  # type: ignore[arg-type]
            if not isinstance(world, Simulator):
                raise TypeError(f"world: backend {run.world.backend!r} is not a Simulator")
            self.world = world
            resources["world"] = world
        device_configs = dict(loaded.devices)
        for transport in self.transports:
            simulated = {name: self._build_simulated(name, resources) for name in behind[transport]}
            self._building = "buses"
            transport.build(simulated, open_buses, resources)
            device_configs.update({name: transport.device_config(name, device_configs[name])
                                   for name in transport.devices(network)})
        firmwares = [t.firmware for t in self.transports if t.firmware is not None]
        self.firmware = firmwares[0] if len(firmwares) == 1 else FirmwareGroup(firmwares) if firmwares else None
        if simulated_side_only:
            for transport in self.transports:
                transport.close()
            if self.world is not None:
                self._building = "world"
                self.world.configure()
            return
        for name, section in run.devices.items():
            self._building = f"devices.{name}"
            self.devices[name] = create_device(section.backend, name, device_configs[name], resources)
        self._building = "controller.roles"
        roles = run.controller.roles
        self.master: Robot = self._role(roles.master_robot, Robot)
        self.slave: Robot = self._role(roles.slave_robot, Robot)
        self.master_sensor: ForceSensor = self._role(roles.master_sensor, ForceSensor)
        self.slave_sensor: ForceSensor = self._role(roles.slave_sensor, ForceSensor)
        self.heart_tracker: MotionTracker | None = self._role(roles.heart_tracker, MotionTracker) if roles.heart_tracker else None
        safety = run.safety
        self._building = "controller"
        axes = (run.controller.axis, *run.controller.follow_axes)
        self.controller = Controller(run.controller, self.master.axis_names, self.slave.axis_names,
                                     force_limit_n=safety.force_limit_n if safety.enabled else None,
                                     limits=reference_limits(safety, axes, self.master, self.slave) if safety.enabled else None)
        if self.world is not None:
            # Configuring the world only wires what the devices registered (the robot the operator
            # holds, the one touching the tissue): in-process, no hardware, so a wrong name is caught here.
            self._building = "world"
            self.world.configure()

    def _build_simulated(self, name: str, resources: dict[str, Any]) -> Device:
        """The simulated device a transport runs behind itself for device ``name`` (its ``simulated:`` section)."""
        section = self.run_config.devices[name].simulated
        assert section is not None  # the transport's checks refuse a simulated endpoint without one
        self._building = f"devices.{name}.simulated"
        device = create_device(section.backend, name, self.loaded.simulated[name], resources)
        _check_same_axes(self.loaded.devices[name], device)
        return device

    def _faults_by_device(self) -> dict[str, list[FaultSpec]]:
        """The injected sensor faults, by device (the simulated sensors take theirs from resources)."""
        faults: dict[str, list[FaultSpec]] = {}
        for fault in self.run_config.faults:
            if fault.scope == "sensor":
                faults.setdefault(fault.device, []).append(fault)
        return faults

    def _role(self, name: str, interface: type) -> Any:
        device = self.devices[name]
        if not isinstance(device, interface):
            raise TypeError(f"{name} is a {type(device).__name__}, not a {interface.__name__}")
        return device

    def _all_devices(self) -> list[Device]:
        """Lifecycle order: the world, the firmware behind the buses, then the devices as configured."""
        head: list[Device] = [d for d in (self.world, self.firmware) if d is not None]
        return head + list(self.devices.values())

    def start(self) -> None:
        """Configure everything, tare the force sensors (robots at rest, out of contact), activate.

        The firmware is activated as soon as it is configured: the nodes on the far side of a bus
        run before the host's devices connect, as powered hardware does (a CAN sensor's tare needs
        its node to answer).
        """
        for device in self._all_devices():
            if device.state is DeviceState.UNCONFIGURED:  # build() configured the world
                device.configure()
            if device is self.firmware:
                device.activate()
        for transport in self.transports:
            transport.start(self.devices)
        if self.run_config.controller.tare_sensors:
            self.master_sensor.tare()
            self.slave_sensor.tare()
        for device in self._all_devices():
            if device.state is not DeviceState.ACTIVE:
                device.activate()
        if self.run_config.safety.enabled:
            self.supervisor = Supervisor(
                self.run_config.safety, self.controller, self.run_config.controller.period_s, self.master, self.slave,
                self.master_sensor, self.slave_sensor, self.heart_tracker, self.devices, _TransportErrors.of(self.transports),
                clock=(lambda: world.time_s) if (world := self.world) is not None else None)

    def shutdown(self) -> None:
        """Shut down in reverse order. Deactivating a CAN robot sends it a zero command; the firmware
        runs once more so that its simulated robot gets it, as a real node would."""
        errors: list[BaseException] = []
        for device in reversed(list(self.devices.values())):
            errors += _attempt(device.shutdown)
        if self.firmware is not None:
            if self.firmware.state is DeviceState.ACTIVE:
                errors += _attempt(self.firmware.poll)
            errors += _attempt(self.firmware.shutdown)
        if self.world is not None:
            errors += _attempt(self.world.shutdown)
        for transport in self.transports:
            errors += _attempt(transport.close)
        if errors:
            raise errors[0]

    def __enter__(self) -> Service:
        """Build and start (shut down again if that fails); ``__exit__`` shuts down."""
        try:
            self.build()
            self.start()
        except BaseException:
            self.shutdown()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()

    def health(self) -> dict[str, Health]:
        """Every device's health (state, faults, counters), the firmware's and the world's included."""
        devices: list[Device] = []
        for device in self._all_devices():
            devices += device.members if isinstance(device, FirmwareGroup) else [device]
        return {device.name: device.health() for device in devices}

    def telemetry_columns(self) -> list[str]:
        truth = [f"truth_{n}" for n in getattr(self.world, "truth_names", ())]
        safety = ["safety_state"] if self.run_config.safety.enabled else []  # start() builds the supervisor then
        return ["cycle", *self.controller.columns, *truth, *safety]

    # -- the loop -------------------------------------------------------------------------------
    def run(self, telemetry_path: Path | None = None, progress: Callable[[int, int], None] | None = None,
            live: LivePublisher | None = None) -> RunResult:
        """Run the loop; ``telemetry_path``: the file of ``telemetry.format``; ``live``: the live
        view's publisher (``teleop.live``), handed every recorded row as the telemetry writer is."""
        run = self.run_config
        period = run.controller.period_s
        cycles = int(round(run.duration_s * run.controller.rate_hz))
        faults = self.supervisor.faults if self.supervisor is not None else []
        writer = self._telemetry_writer(telemetry_path, faults)
        if live is not None:
            live.faults = faults
        world = self.world
        loop = self._loop = ControlLoop(
            self.master, self.slave, self.master_sensor, self.slave_sensor, self.heart_tracker, self.controller,
            self.supervisor, world, self._cycle_start(), self.firmware,
            _recorder(writer, live), getattr(world, "truth_values", None),
            run.telemetry.decimation, checkpoint=_let_python_run)
        loop.stop_reason = self._stop_reason
        loop.profile = self.profile
        # after the telemetry writer's thread started: the scheduling and affinity are the loop
        # thread's alone (teleop.realtime); a refusal ends the run before its first cycle
        try:
            undo_realtime = realtime.apply(run.realtime, self.source)
        except BaseException:
            if writer is not None:
                writer.close()
            raise
        previous = self._install_signal_handlers()
        result = self.result = RunResult(0, 0.0, 0.0, telemetry_path=telemetry_path)
        # The loop makes no reference cycles (everything it allocates is freed by reference
        # counting), so the cyclic collector's passes over the heap would be pure overhead and
        # jitter in it: paused for the run, restored after.
        gc_was_enabled = gc.isenabled()
        gc.disable()
        switch_interval_s = sys.getswitchinterval()
        # A thread that wants the GIL waits a whole switch interval (5 ms by default) before CPython
        # asks the holder for it. On the wall clock the loop wakes from each cycle's sleep needing
        # it, while the telemetry writer may hold it; in lockstep the loop never lets go of it, and
        # the writer, which takes it several times a block, fell behind by 50-60 of a run's 98
        # blocks (finished only after the loop, a fifth of a second the user waited). A short one
        # bounds both waits.
        sys.setswitchinterval(RUN_SWITCH_INTERVAL_S)
        if run.clock == "wall":
            self._read_before_the_loop()
        start = time.perf_counter()
        try:
            loop.run(cycles, period, run.clock == "wall", progress)
        except Exception as exc:
            result.stopped_by = f"{type(exc).__name__}: {exc}"
            raise
        finally:
            if gc_was_enabled:
                gc.enable()
            sys.setswitchinterval(switch_interval_s)
            undo_realtime()
            result.cycles = loop.cycles_done  # cycles completed: a stop or an error leaves cycle k unrun
            result.sim_time_s = result.cycles * period
            result.wall_s = time.perf_counter() - start
            result.lateness, result.late_cycles = loop.lateness, loop.late_cycles
            if loop.lateness is not None:
                result.round_trip = Histogram.merged(self._ports_round_trips())
            if loop.stop_reason is not None:
                result.stopped_by = loop.stop_reason
            if self.supervisor is not None:
                result.safety_state = self.supervisor.state.name.lower()
                result.faults = list(self.supervisor.faults)
            self._loop = None
            self._restore_signal_handlers(previous)
            if writer is not None:
                writer.close()
                result.telemetry_rows = writer.rows_written
            if progress is not None:
                progress(result.cycles, cycles)
        return result

    #: the writer to record into instead of ``telemetry.format``'s file, if set before ``run``
    #: (``teleop.telemetry.MemoryTelemetryWriter``: a sweep's point, whose telemetry is not kept)
    telemetry_sink: TelemetryWriter | None = None
    #: handed every block the telemetry file's writer has written (``TelemetryWriter.on_block``),
    #: if set before ``run``: ``teleop.analysis.RecordedMetrics.add_rows``, the run's metrics
    #: without reading its file back
    telemetry_observer: Callable[[Any], None] | None = None

    def _read_before_the_loop(self) -> None:
        """Wall clock: a SYNC, and every device read, just before the first cycle.

        A node answers only a SYNC, so what the devices hold from start-up (the tare, activation) is
        older than the supervisor's staleness limit by the time the loop starts; if the first cycle's
        own answers then come after its wait (a rig in another process, a busy bus), its data would
        be stale and the supervisor would latch at cycle 0. Read this way, they are at most the
        start-up's few milliseconds old. As ros2_control reads its hardware before the first update.
        Three times, a period apart: the first exchange across processes is the slowest (each side's
        first pass through its code), and one answered late left the start-up's data in place (a
        latch at cycle 0 on the rig, 12.8 ms old, in one run of three).
        """
        cycle_start = self._cycle_start()
        if cycle_start is None:
            return
        for attempt in range(READS_BEFORE_THE_LOOP):
            if attempt:
                time.sleep(self.run_config.controller.period_s)
            cycle_start()
            if self.firmware is not None:
                self.firmware.poll()
            self.master.read_state()
            self.slave.read_state()
            self.master_sensor.read_wrench()
            self.slave_sensor.read_wrench()
            if self.heart_tracker is not None:
                self.heart_tracker.read_position()

    def _telemetry_writer(self, path: Path | None, faults: list[SafetyFault]) -> TelemetryWriter | None:
        telemetry = self.run_config.telemetry
        if path is None or not telemetry.enabled:
            return None
        if self.telemetry_sink is not None:
            return self.telemetry_sink
        if telemetry.format == "mcap":
            return McapTelemetryWriter(path, self.telemetry_columns(), telemetry.block_rows,
                                       self.run_config.controller.force_scale, faults, self.telemetry_observer)
        return TelemetryWriter(path, self.telemetry_columns(), telemetry.block_rows, self.telemetry_observer)

    def _ports_round_trips(self) -> list[Histogram]:
        """The frame round trips of every CAN port the devices use (a shared one once)."""
        if "drivers.can.bus" not in sys.modules:  # no device has a port: python-can is not needed
            return []
        from drivers.can.bus import CanPort

        ports = {id(port): port for device in self.devices.values()
                 if isinstance(port := getattr(device, "port", None), CanPort)}
        return [port.round_trip for port in ports.values() if port.round_trip.count]

    def _cycle_start(self) -> Callable[[], None] | None:
        """What starts every cycle: each transport's SYNC (None: no transport has one)."""
        starts = [t.cycle_start for t in self.transports if t.has_cycle_start]
        if len(starts) <= 1:
            return starts[0] if starts else None

        def start_all() -> None:
            for start in starts:
                start()
        return start_all

    def _install_signal_handlers(self) -> dict[int, Any]:
        if threading.current_thread() is not threading.main_thread():
            return {}
        previous: dict[int, Any] = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, self._on_signal)
        return previous

    def _restore_signal_handlers(self, previous: dict[int, Any]) -> None:
        for sig, handler in previous.items():
            signal.signal(sig, handler)

    def _on_signal(self, signum: int, frame: object) -> None:
        self.stop(signal.Signals(signum).name)

    def reset_faults(self) -> None:
        """The operator's reset of a latched safety fault: teleoperation resumes from where the robots are."""
        if self.supervisor is not None:
            self.supervisor.reset()

    def stop(self, reason: str = "requested") -> None:
        """End the run after the current cycle (or, called before ``run``, before its first)."""
        self._stop_reason = reason
        if self._loop is not None:
            self._loop.stop_reason = reason


#: what a backend's constructor raises when its configuration cannot work (drivers.errors.DeviceError
#: covers a missing resource, such as a world for a simulated device; ArithmeticError a model whose
#: numbers overflow or divide by zero when it is discretized)
_CONSTRUCTOR_ERRORS = (ValueError, TypeError, ArithmeticError, DeviceError)


#: the GIL's switch interval during a run (see Service.run)
RUN_SWITCH_INTERVAL_S = 100e-6
#: SYNC-and-read exchanges before a wall-clock run's first cycle (Service._read_before_the_loop)
READS_BEFORE_THE_LOOP = 3


def _let_python_run() -> None:
    """The compiled loop's checkpoint (teleop.loop.ControlLoop): being interpreted, a call to it is
    where CPython runs a pending SIGINT or SIGTERM handler and lets other threads have the GIL."""


def _recorder(writer: TelemetryWriter | None, live: LivePublisher | None) -> Callable[[list[float]], None] | None:
    """What the loop hands each recorded row to: the telemetry writer, the live view, or both."""
    if writer is None:
        return live.offer if live is not None else None
    if live is None:
        return writer.append
    append, offer = writer.append, live.offer

    def record_and_publish(row: list[float]) -> None:
        append(row)
        offer(row)
    return record_and_publish


def _attempt(action: Callable[[], object]) -> list[BaseException]:
    """Run one shutdown step; return its error instead of raising, so that every step runs."""
    try:
        action()
    except Exception as exc:  # noqa: BLE001 - collected and re-raised by the caller
        return [exc]
    return []


class _TransportErrors:
    """Every transport's refused frames per bus, as the supervisor reads them each cycle (``errors``:
    a live view of the transports' own counts, so that reading it builds nothing)."""

    def __init__(self, transports: list[Transport]) -> None:
        counts = [t.errors() for t in transports]
        self.errors: Mapping[str, int] = counts[0] if len(counts) == 1 else ChainMap(*counts)

    @classmethod
    def of(cls, transports: list[Transport]) -> _TransportErrors | None:
        """None when no transport counts errors (the supervisor then skips the check)."""
        counting = [t for t in transports if t.errors()]
        return cls(counting) if counting else None


def _check_same_axes(config: BaseModel, device: Device) -> None:
    """A device and the simulated device behind its transport must agree on the axes."""
    wanted = getattr(config, "axes", None)
    actual = getattr(device, "axis_names", None)
    if wanted is not None and actual is not None and tuple(wanted) != tuple(actual):
        raise ValueError(f"the proxy has axes {list(wanted)}, its simulated device {list(actual)}: they must be the same")
