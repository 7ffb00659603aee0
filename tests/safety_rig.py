"""A controller and its supervisor on stand-in devices, for the safety tests: the tests hand the
readings in and read the commands from the controller, cycle by cycle, as teleop.loop does."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drivers import ForceSensor, Robot, RobotCommand, RobotState, Wrench
from teleop.config import ControllerConfig, SafetyConfig, load_config
from teleop.controller import WRENCH_FIELD, Controller
from teleop.safety import Supervisor, reference_limits

ROOT = Path(__file__).resolve().parents[1]
#: every reference of these tests lives in this workspace (both robots, every axis)
WORKSPACE_M = (-0.05, 0.05)
JR3_RANGE = (111.0, 111.0, 222.0, 2.8, 2.8, 2.8)  # the master's sensor (sim_backends.config.JR3Config)
ATI_RANGE = (32.0, 32.0, 100.0, 2.5, 2.5, 2.5)  # the slave's (ATIGammaConfig)
_CONTROLLERS: dict[str, ControllerConfig] = {}


def controller_config(name: str, **changes: Any) -> ControllerConfig:
    """A shipped config's controller section, with ``changes`` to its fields."""
    if name not in _CONTROLLERS:
        _CONTROLLERS[name] = load_config(ROOT / "configs" / f"{name}.yaml").run.controller
    config = _CONTROLLERS[name]
    return ControllerConfig.model_validate({**config.model_dump(), **changes}) if changes else config


class StandInRobot(Robot):
    """A robot the supervisor watches but the tests never read: they hand the readings in."""

    def __init__(self, name: str, axes: tuple[str, ...] = ("x",), link: object = None) -> None:
        super().__init__(name)
        self.axis_names = axes
        self.position_limits_m = tuple(WORKSPACE_M for _ in axes)
        self.link = link  # a CAN proxy's node link (drivers.can.link), which the supervisor watches

    def _read_state(self) -> RobotState:
        raise AssertionError("the tests hand the readings in")

    def _write_command(self, command: RobotCommand) -> None:
        raise AssertionError("the tests read the commands from the controller")


class StandInSensor(ForceSensor):
    def __init__(self, name: str, range_n: tuple[float, ...], sample_rate_hz: float = 10000.0) -> None:
        super().__init__(name)
        self.rated_range = range_n  # type: ignore[assignment]
        self.sample_rate_hz = sample_rate_hz

    def _read_wrench(self) -> Wrench:
        raise AssertionError("the tests hand the readings in")

    def _tare(self, samples: int) -> Wrench:
        raise AssertionError("not tared here")


@dataclass
class Rig:
    controller: Controller
    supervisor: Supervisor
    safety: SafetyConfig
    now_s: list[float] = field(default_factory=lambda: [0.0])  # the devices' clock

    @property
    def dt(self) -> float:
        return self.controller.config.period_s

    def readings(self, t: float, hand_n: tuple[float, ...] = (), tissue_n: tuple[float, ...] = (),
                 master_m: tuple[float, ...] | None = None, slave_m: tuple[float, ...] | None = None,
                 stamp_s: float | None = None, master_speed_m_s: float = 0.0) -> tuple[Any, ...]:
        """This cycle's readings: per controlled axis the forces (f_h, and f_e: the force on the
        tissue) and positions (default: each robot exactly at its reference, as a perfect tracker)."""
        controller = self.controller
        refs_m, refs_s = controller.reference_positions()
        n = len(controller.axes)
        stamp = t if stamp_s is None else stamp_s
        master = RobotState(stamp, tuple(refs_m if master_m is None else master_m),
                            (master_speed_m_s,) + (0.0,) * (n - 1))
        slave = RobotState(stamp, tuple(refs_s if slave_m is None else slave_m), (0.0,) * n)
        hand = [0.0] * 6
        tissue = [0.0] * 6
        for axis, f_h, f_e in zip(controller.axes, hand_n or (0.0,) * n, tissue_n or (0.0,) * n):
            hand[WRENCH_FIELD[axis] - 1] = f_h
            tissue[WRENCH_FIELD[axis] - 1] = -f_e  # a sensor reports the force on the tool
        return master, slave, Wrench(stamp, *hand), Wrench(stamp, *tissue), None

    def cycle(self, k: int, *readings: Any) -> bool:
        """One cycle of teleop.loop: check; then update and after_update, or track the supervisor's
        references. Returns whether the supervisor is tripped."""
        t = k * self.dt
        self.now_s[0] = max(self.now_s[0], t)
        master, slave, master_wrench, slave_wrench, heart = readings
        if self.supervisor.check(t, k, master, slave, master_wrench, slave_wrench, heart):
            references = self.supervisor.references(t)
            self.controller.track(t, master, slave, master_wrench, slave_wrench, heart, *references,
                                  *self.supervisor.zero_effort())
            return True
        self.controller.update(t, master, slave, master_wrench, slave_wrench, heart)
        self.supervisor.after_update(t, k)
        return False

    def kinds(self) -> set[tuple[str, str]]:
        return {(f.kind, f.device) for f in self.supervisor.faults}

    def first(self, kind: str, device: str | None = None) -> int | None:
        """The cycle of the first fault of ``kind`` (on ``device``), or None."""
        return next((f.cycle for f in self.supervisor.faults if f.kind == kind and device in (None, f.device)), None)


def rig(name: str = "vcan_mva", safety: SafetyConfig | None = None, config: ControllerConfig | None = None,
        slave_sample_rate_hz: float = 10000.0, master_sample_rate_hz: float = 10000.0,
        force_limit_n: float | None = -1.0, devices: dict[str, Any] | None = None, can_master: Any = None,
        slave: StandInRobot | None = None) -> Rig:
    """The controller of configs/NAME.yaml (or ``config``) under a supervisor with the default
    limits (``SafetyConfig()``, the workspace ``WORKSPACE_M``), on stand-in devices."""
    ctl = config or controller_config(name)
    safety = safety or SafetyConfig(slave_workspace_m=WORKSPACE_M)
    axes = (ctl.axis, *ctl.follow_axes)
    master_robot = StandInRobot("master", axes)
    slave_robot = slave or StandInRobot("slave", axes)
    limit = safety.force_limit_n if force_limit_n == -1.0 else force_limit_n
    controller = Controller(ctl, axes, axes, force_limit_n=limit,
                            limits=reference_limits(safety, axes, master_robot, slave_robot))
    now = [0.0]
    supervisor = Supervisor(safety, controller, ctl.period_s, master_robot, slave_robot,
                            StandInSensor("master_ft", JR3_RANGE, master_sample_rate_hz),
                            StandInSensor("slave_ft", ATI_RANGE, slave_sample_rate_hz),
                            devices=devices, can_master=can_master, clock=lambda: now[0])
    return Rig(controller, supervisor, safety, now)


def finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)
