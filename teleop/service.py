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
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drivers import Device, ForceSensor, MotionTracker, Robot, Simulator, create_device
from teleop.config import LoadedConfig
from teleop.controller import Controller
from teleop.telemetry import TelemetryWriter


@dataclass
class RunResult:
    cycles: int
    sim_time_s: float
    wall_s: float
    stopped_by: str | None = None  # "SIGINT", "SIGTERM", an exception message, or None
    late_cycles: int = 0
    lateness_s: list[float] = field(default_factory=list)
    telemetry_path: Path | None = None


class Service:
    def __init__(self, loaded: LoadedConfig) -> None:
        self.loaded = loaded
        self.run_config = loaded.run
        self.world: Simulator | None = None
        self.devices: dict[str, Device] = {}
        self._stop_reason: str | None = None

    # -- composition --------------------------------------------------------------------------
    def build(self) -> None:
        run = self.run_config
        resources: dict[str, Any] = {"seed": run.seed}
        if run.world is not None:
            world = create_device(run.world.backend, "world", self.loaded.world, resources)  # type: ignore[arg-type]
            if not isinstance(world, Simulator):
                raise TypeError(f"world: backend {run.world.backend!r} is not a Simulator")
            self.world = world
            resources["world"] = world
        for name, section in run.devices.items():
            self.devices[name] = create_device(section.backend, name, self.loaded.devices[name], resources)
        roles = run.controller.roles
        self.master: Robot = self._role(roles.master_robot, Robot)
        self.slave: Robot = self._role(roles.slave_robot, Robot)
        self.master_sensor: ForceSensor = self._role(roles.master_sensor, ForceSensor)
        self.slave_sensor: ForceSensor = self._role(roles.slave_sensor, ForceSensor)
        self.heart_tracker: MotionTracker | None = self._role(roles.heart_tracker, MotionTracker) if roles.heart_tracker else None
        self.controller = Controller(run.controller, self.master.axis_names, self.slave.axis_names)

    def _role(self, name: str, interface: type) -> Any:
        device = self.devices[name]
        if not isinstance(device, interface):
            raise TypeError(f"{name} is a {type(device).__name__}, not a {interface.__name__}")
        return device

    def _all_devices(self) -> list[Device]:
        return ([self.world] if self.world is not None else []) + list(self.devices.values())

    def start(self) -> None:
        for device in self._all_devices():
            device.configure()
        if self.run_config.controller.tare_sensors:
            self.master_sensor.tare()
            self.slave_sensor.tare()
        for device in self._all_devices():
            device.activate()

    def shutdown(self) -> None:
        for device in reversed(self._all_devices()):
            device.shutdown()

    def telemetry_columns(self) -> list[str]:
        truth = [f"truth_{n}" for n in getattr(self.world, "truth_names", ())]
        return ["cycle", *self.controller.columns, *truth]

    # -- the loop -------------------------------------------------------------------------------
    def run(self, telemetry_path: Path | None = None, progress: Callable[[int, int], None] | None = None) -> RunResult:
        run = self.run_config
        period = run.controller.period_s
        cycles = int(round(run.duration_s * run.controller.rate_hz))
        decimation = run.telemetry.decimation
        writer = TelemetryWriter(telemetry_path, self.telemetry_columns(), run.telemetry.block_rows) if (
            telemetry_path is not None and run.telemetry.enabled) else None
        wall_clock = run.clock == "wall"
        previous = self._install_signal_handlers()
        # Everything the loop calls, resolved once: bound methods in locals cost the least to call.
        read_master, read_slave = self.master.read_state, self.slave.read_state
        read_master_wrench, read_slave_wrench = self.master_sensor.read_wrench, self.slave_sensor.read_wrench
        tracker = self.heart_tracker
        read_heart = tracker.read_position if tracker is not None else None
        write_master, write_slave = self.master.write_command, self.slave.write_command
        controller = self.controller
        update = controller.update
        step_world = self.world.step if self.world is not None else None
        truth = getattr(self.world, "truth_values", None)
        record = writer.append if writer is not None else None
        progress_every = max(1, cycles // 200)
        result = RunResult(0, 0.0, 0.0, telemetry_path=telemetry_path)
        # The loop makes no reference cycles (everything it allocates is freed by reference
        # counting), so the cyclic collector's passes over the heap would be pure overhead and
        # jitter in it: paused for the run, restored after.
        gc_was_enabled = gc.isenabled()
        gc.disable()
        start = time.perf_counter()
        deadline = start
        k = 0
        try:
            for k in range(cycles):
                if self._stop_reason is not None:
                    break
                if wall_clock:
                    now = time.perf_counter()
                    if now < deadline:
                        time.sleep(max(0.0, deadline - now - 50e-6))
                        while time.perf_counter() < deadline:
                            pass
                    late = time.perf_counter() - deadline
                    result.lateness_s.append(late)
                    if late > period:
                        result.late_cycles += 1
                    deadline += period
                t = k * period
                command_m, command_s = update(
                    t, read_master(), read_slave(), read_master_wrench(), read_slave_wrench(),
                    read_heart() if read_heart is not None else None,
                )
                write_master(command_m)
                write_slave(command_s)
                if record is not None and (decimation == 1 or k % decimation == 0):
                    row = controller.last_row
                    row.insert(0, k)
                    if truth is not None:
                        row += truth()
                    record(row)
                if step_world is not None:
                    step_world(period)
                if progress is not None and k % progress_every == 0:
                    progress(k, cycles)
            else:
                k = cycles
        except Exception as exc:
            result.stopped_by = f"{type(exc).__name__}: {exc}"
            raise
        finally:
            if gc_was_enabled:
                gc.enable()
            result.cycles = k  # cycles completed: a stop or an error leaves cycle k unrun
            result.sim_time_s = result.cycles * period
            result.wall_s = time.perf_counter() - start
            if self._stop_reason is not None:
                result.stopped_by = self._stop_reason
            self._restore_signal_handlers(previous)
            if writer is not None:
                writer.close()
            if progress is not None:
                progress(result.cycles, cycles)
        return result

    def _install_signal_handlers(self) -> dict[int, Any]:
        if threading.current_thread() is not threading.main_thread():
            return {}
        previous = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, self._on_signal)
        return previous

    def _restore_signal_handlers(self, previous: dict[int, Any]) -> None:
        for sig, handler in previous.items():
            signal.signal(sig, handler)

    def _on_signal(self, signum: int, frame: object) -> None:
        self._stop_reason = signal.Signals(signum).name

    def stop(self, reason: str = "requested") -> None:
        self._stop_reason = reason

