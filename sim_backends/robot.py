"""Common part of the simulated robots: axes as exact-ZOH plants living in the world."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Final

from mypy_extensions import mypyc_attr

from drivers import CommandError, Robot, RobotCommand, RobotState
from sim_backends.config import SimRobotConfig  # noqa: F401 - re-exported: the backend's own configuration
from sim_backends.plant import LinearAxis
from sim_backends.world import world_from

# RobotState from a 3-tuple without the NamedTuple's Python-level __new__: read_state runs twice a cycle
_new_tuple: Final = tuple.__new__


@mypyc_attr(allow_interpreted_subclasses=True)  # compiled; other packages may subclass it
class SimRobot(Robot):
    """A robot whose axes are ``LinearAxis`` plants stepped by the world.

    Efforts beyond ``effort_limits`` saturate, as a current-limited drive does, and are counted
    (``health().counters['effort_saturated']``). A non-finite effort or a command of the wrong
    length is refused with ``CommandError``.

    The drive's holding brake: ``engage_brake()`` locks every axis where it is, at rest, and the
    world's physics steps leave it there whatever the effort (``LinearAxis.hold``) until
    ``release_brake()``. It is a holding brake, engaged at standstill by the firmware's quick
    stop (``sim_backends.can_nodes.RobotNode``), not a way to stop a moving arm.
    ``acceleration_per_effort`` is each axis's nominal acceleration per unit effort, what the
    drive's own loop needs to decelerate at a given rate.
    """

    ALL_AXES: tuple[str, ...] = ("x", "y", "z")

    def __init__(self, name: str, config: SimRobotConfig, resources: dict[str, Any]) -> None:
        super().__init__(name)
        unknown = [a for a in config.axes if a not in self.ALL_AXES]
        if unknown:
            raise ValueError(f"{name}: axes {unknown} not among this robot's axes {self.ALL_AXES}")
        self.config = config
        self.effort_limits = tuple(self.effort_limit(config) for _ in config.axes)
        workspace = axis_values(config.workspace_m, config.axes, self.ALL_AXES)
        self.position_limits_m = tuple((-w / 2, w / 2) for w in workspace)  # centred on the start
        self.world = world_from(resources, f"robot {name!r}")
        self.axis_names = tuple(config.axes)
        dt = self.world.physics_dt_s
        self._plants = [self._make_plant(axis, dt) for axis in self.axis_names]
        self._body = self.world.add_robot(name, self.axis_names, self._plants)
        self._limits = tuple(self.effort_limits)
        self._n_axes = len(self._plants)
        self._latched = self._body.efforts  # the world reads the efforts from this list; updated in place
        #: the simulated drive's command watchdog behind a bus (SimRobotConfig)
        self.command_timeout_s: float | None = config.command_timeout_s
        self.quick_stop_deceleration_m_s2: float = config.quick_stop_deceleration_m_s2
        self.acceleration_per_effort: tuple[float, ...] = tuple(
            self._acceleration_per_effort(config, axis) for axis in self.axis_names)

    @classmethod
    def effort_limit(cls, config: SimRobotConfig) -> float:
        """Largest absolute effort per axis, in ``effort_unit``."""
        raise NotImplementedError

    @classmethod
    def _acceleration_per_effort(cls, config: SimRobotConfig, axis: str) -> float:
        """``num(0) / (s^2 coefficient of den)``: the acceleration per effort of the arm's rigid
        motion, below the PHANToM's cable resonance and above the Quanser's friction corner."""
        model = cls.nominal_transfer_function(config, axis)
        if model is None:
            raise NotImplementedError(f"{cls.__name__} has no transfer function")
        num, den = model
        if len(den) < 3 or den[-3] == 0.0:
            raise ValueError(f"{cls.__name__}: the model of axis {axis!r} has no s^2 term: no rigid-body acceleration gain")
        return num[-1] / den[-3]

    @property
    def braked(self) -> bool:
        """Whether the holding brake is engaged."""
        return any(p.held for p in self._plants)

    def engage_brake(self) -> None:
        """Lock every axis where it is, at rest, until ``release_brake()``; the efforts go to zero."""
        for i, plant in enumerate(self._plants):
            plant.hold()
            self._latched[i] = 0.0

    def release_brake(self) -> None:
        for plant in self._plants:
            plant.release()

    def _make_plant(self, axis: str, dt_s: float) -> LinearAxis:
        model = self.nominal_transfer_function(self.config, axis)
        if model is None:
            raise NotImplementedError(f"{type(self).__name__} has no transfer function to simulate")
        num, den = model
        return LinearAxis(num, den, dt_s)

    def _on_deactivate(self) -> None:
        self._body.efforts[:] = [0.0] * len(self._plants)

    def _on_shutdown(self) -> None:
        self._body.efforts[:] = [0.0] * len(self._plants)

    def _read_state(self) -> RobotState:
        plants = self._plants
        return _new_tuple(RobotState, (
            self.world.now_s,
            tuple([p.position_m for p in plants]),
            tuple([p.velocity_m_s for p in plants]),
        ))

    def _write_command(self, command: RobotCommand) -> None:
        efforts = command[1]
        n = self._n_axes
        if len(efforts) != n:
            raise CommandError(
                f"{self.name}: command has {len(efforts)} efforts, the robot has {n} axes {self.axis_names}"
            )
        latched = self._latched
        for i, effort in enumerate(efforts):  # refuse the whole command before any of it takes effect
            if not math.isfinite(effort):
                raise CommandError(f"{self.name}: effort for axis {self.axis_names[i]!r} is {effort}, not finite")
        for i, (effort, limit) in enumerate(zip(efforts, self._limits)):
            if effort > limit or effort < -limit:
                self.count("effort_saturated")
                effort = limit if effort > 0 else -limit
            latched[i] = effort


def axis_values(values: Sequence[float], axes: Sequence[str], all_axes: Sequence[str]) -> tuple[float, ...]:
    """Pick the entries of a per-axis list (ordered as ``all_axes``) for ``axes``."""
    return tuple(values[all_axes.index(a)] for a in axes)
