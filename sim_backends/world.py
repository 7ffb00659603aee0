"""The simulated world: robots' dynamics, heart motion, tissue contact, the operator's arm.

It is a ``drivers.Simulator``: the service calls ``step(period)`` once per control cycle, after
writing commands. Each physics step (``1 / physics_rate_hz``) it

1. advances every robot axis with its latched effort (exact ZOH, ``sim_backends.plant``);
2. evaluates the heart surface at the new time (``sim_backends.heart``);
3. computes the interaction forces from the new kinematics: tissue on the tool that touches it
   (``sim_backends.tissue``), the operator's hand on the handle (``sim_backends.operator``);
4. lets every force sensor take a sample if one is due (``sim_backends.force_sensor``).

Forces are signals that the sensors measure and the controller's impedance models consume; they
do not act on the robots' plant inputs, as in the paper's simulation (the PHANToM model's input is
its actuator effort in the model's own units, and its tiny effective mass would make a contact
force applied there explode). Simulated devices find the world through ``resources["world"]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar, Final

from mypy_extensions import mypyc_attr

from drivers import MissingResourceError, Simulator
from sim_backends.config import (  # noqa: F401 - re-exported: the backend's own configuration and its parts
    HeartConfig,
    NoiseConfig,
    OperatorConfig,
    RegulatedForce,
    TissueConfig,
    WorldConfig,
)
from sim_backends.heart import HeartMotion
from sim_backends.operator import Operator, TaskOperator
from sim_backends.plant import LinearAxis
from sim_backends.tissue import Tissue

WORLD_AXES: Final = ("x", "y", "z")


@mypyc_attr(allow_interpreted_subclasses=True)  # compiled; other packages may subclass it
class PhysicsStepListener:
    """What the world calls after every physics step, once the forces are known: a simulated
    sensor's sample chain (``sim_backends.force_sensor``). A base class rather than a Protocol:
    compiled, the world then calls it directly."""

    def physics_step(self, t_s: float, on_grid: bool = True) -> None:
        raise NotImplementedError(f"{type(self).__name__} does not implement physics_step")


@dataclass
class Body:
    """A robot in the world: its axes, their plants, latched efforts, and the external force on its tool."""

    name: str
    axis_names: tuple[str, ...]
    plants: list[LinearAxis]
    efforts: list[float]
    #: world-frame (x, y, z) force the surroundings apply to the tool, N
    external_force_n: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    #: index of each world axis in ``axis_names``, or None if the robot does not move along it
    world_axis_index: tuple[int | None, int | None, int | None] = (None, None, None)

    def position_m(self, world_axis: int) -> float:
        i = self.world_axis_index[world_axis]
        return 0.0 if i is None else self.plants[i].position_m

    def velocity_m_s(self, world_axis: int) -> float:
        i = self.world_axis_index[world_axis]
        return 0.0 if i is None else self.plants[i].velocity_m_s

    def acceleration_m_s2(self, world_axis: int) -> float:
        i = self.world_axis_index[world_axis]
        return 0.0 if i is None else self.plants[i].acceleration_m_s2


@mypyc_attr(allow_interpreted_subclasses=True)  # compiled; other packages may subclass it
class SimWorld(Simulator):
    """Backend ``sim.world``."""

    Config: ClassVar[type[WorldConfig]] = WorldConfig
    #: ground-truth signals the world offers for the telemetry record (``truth_values``)
    truth_names: tuple[str, ...] = ("heart_position_m", "tissue_force_n", "tissue_deformation_m", "hand_force_n")

    def __init__(self, name: str, config: WorldConfig, resources: dict[str, Any]) -> None:
        super().__init__(name)
        self.config = config
        self.seed = int(resources.get("seed", 0))
        self.physics_dt_s = 1.0 / config.physics_rate_hz
        self.gravity_m_s2 = config.gravity_m_s2
        self.heart = HeartMotion(config.heart)
        self.heart_axis = WORLD_AXES.index(config.heart.axis)
        self.tissue = Tissue(config.tissue) if config.tissue else None
        regulated = config.operator is not None and isinstance(config.operator.force, RegulatedForce)
        #: eq. (6)-(8)'s operator (the paper's simulation), or the experiments' force-holding one
        self.operator = Operator(config.operator) if config.operator and not regulated else None
        self.task_operator = TaskOperator(config.operator, self.seed, self.physics_dt_s) if regulated else None  # type: ignore[arg-type]
        self.operator_axis = WORLD_AXES.index(config.operator.axis) if config.operator else 0
        self.truth_names = self.truth_names + self._task_truth_names()
        self.bodies: dict[str, Body] = {}
        # every axis as (its plant, the list holding its latched effort, the index in that list)
        self._plant_efforts: list[tuple[LinearAxis, list[float], int]] = []
        self._substeps_for: tuple[float, int] = (0.0, 0)
        self._listeners: list[PhysicsStepListener] = []
        #: the simulated time (s), what ``time_s`` returns, as a plain attribute for the simulated
        #: devices, which read it every cycle
        self.now_s = 0.0
        self._steps = 0
        self._tissue_plant: LinearAxis | None = None
        self._operator_plant: LinearAxis | None = None
        self._tissue_force_vector: list[float] = []
        self._operator_force_vector: list[float] = []
        self.heart_position_m = self.heart.position_m(0.0)
        self.heart_velocity_m_s = 0.0

    def _task_truth_names(self) -> tuple[str, ...]:
        task = self.task_operator
        if task is None:
            return ()
        if task.draw is None:
            return ("operator_target_n",)
        return (f"hand_force_{task.draw.axis}_n", "operator_target_n", "operator_drawing", "line_length_m")

    # -- wiring, called by the simulated devices -------------------------------------------
    def add_robot(self, name: str, axis_names: tuple[str, ...], plants: list[LinearAxis]) -> Body:
        if name in self.bodies:
            raise ValueError(f"world {self.name!r} already has a robot named {name!r}")
        index = tuple(axis_names.index(a) if a in axis_names else None for a in WORLD_AXES)
        body = Body(name, axis_names, plants, [0.0] * len(plants), world_axis_index=index)  # type: ignore[arg-type]
        self.bodies[name] = body
        self._plant_efforts += [(plant, body.efforts, i) for i, plant in enumerate(plants)]
        return body

    def body(self, name: str, *, needed_by: str) -> Body:
        try:
            return self.bodies[name]
        except KeyError:
            raise MissingResourceError(
                f"{needed_by}: no robot named {name!r} in world {self.name!r} (robots: {', '.join(self.bodies) or 'none'}); "
                "declare the robot before the devices mounted on it"
            ) from None

    def add_physics_listener(self, listener: PhysicsStepListener) -> None:
        self._listeners.append(listener)

    # -- Simulator ---------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        return self.now_s

    def _on_configure(self) -> None:
        for role, robot in (("tissue.touched_by", self.config.tissue), ("operator.holds", self.config.operator)):
            if robot is None:
                continue
            name = robot.touched_by if role.startswith("tissue") else robot.holds  # type: ignore[union-attr]
            body = self.body(name, needed_by=f"world {self.name!r} {role}")
            axis = self.config.heart.axis if role.startswith("tissue") else robot.axis  # type: ignore[union-attr]
            if axis not in body.axis_names:
                raise ValueError(f"world {self.name!r} {role}: robot {name!r} has no axis {axis!r} (axes: {body.axis_names})")
        # Resolved once: the per-step path touches plants and force vectors directly.
        if self.config.tissue is not None:
            body = self.bodies[self.config.tissue.touched_by]
            self._tissue_plant = body.plants[body.world_axis_index[self.heart_axis]]  # type: ignore[index]
            self._tissue_force_vector = body.external_force_n
        if self.operator is not None:
            body = self.bodies[self.config.operator.holds]  # type: ignore[union-attr]
            self._operator_plant = body.plants[body.world_axis_index[self.operator_axis]]  # type: ignore[index]
            self._operator_force_vector = body.external_force_n
        if self.task_operator is not None:
            self._attach_task_operator(self.task_operator)
        self._update_interactions(0.0, 0.0)

    def _attach_task_operator(self, task: TaskOperator) -> None:
        operator = self.config.operator
        assert operator is not None
        handle = self.bodies[operator.holds]
        plant_x = handle.plants[handle.world_axis_index[self.operator_axis]]  # type: ignore[index]
        if task.draw is None:
            task.attach(plant_x, None, None, None, handle.external_force_n, self.operator_axis, 0)
            return
        draw_axis = WORLD_AXES.index(task.draw.axis)
        if self.config.tissue is None:
            raise ValueError(f"world {self.name!r} operator.draw: drawing needs a tissue to draw on (add world.tissue)")
        slave = self.bodies[self.config.tissue.touched_by]
        for role, body in (("operator.holds", handle), ("tissue.touched_by", slave)):
            if body.world_axis_index[draw_axis] is None:
                raise ValueError(f"world {self.name!r} operator.draw.axis: robot {body.name!r} ({role}) has no axis "
                                 f"{task.draw.axis!r} to draw along (axes: {body.axis_names})")
        task.attach(plant_x, handle.plants[handle.world_axis_index[draw_axis]],  # type: ignore[index]
                    slave.plants[slave.world_axis_index[draw_axis]], self.tissue,  # type: ignore[index]
                    handle.external_force_n, self.operator_axis, draw_axis)

    def _substeps(self, dt_s: float) -> int:
        substeps = dt_s / self.physics_dt_s
        n = round(substeps)
        if n < 1 or abs(substeps - n) > 1e-6:
            raise ValueError(
                f"world {self.name!r}: step of {dt_s} s is not a whole number of physics steps of {self.physics_dt_s} s"
            )
        self._substeps_for = (dt_s, n)
        return n

    def _step(self, dt_s: float) -> None:
        last_dt, n = self._substeps_for
        if dt_s != last_dt:
            n = self._substeps(dt_s)
        h = self.physics_dt_s
        task = self.task_operator
        for _ in range(n):
            steps = self._steps = self._steps + 1
            t = steps * h
            for plant, efforts, i in self._plant_efforts:
                plant.step(efforts[i])
            self._update_interactions(t, h)
            if task is not None:
                task.step(t)
            for listener in self._listeners:
                listener.physics_step(t)
            self.now_s = t

    def _update_interactions(self, t: float, h: float) -> None:
        x_e, v_e = self.heart.position_velocity(t)
        self.heart_position_m = x_e
        self.heart_velocity_m_s = v_e
        tissue, plant = self.tissue, self._tissue_plant
        if tissue is not None and plant is not None:
            force = tissue.step(plant.position_m, plant.velocity_m_s, x_e, v_e, h) if h > 0.0 else 0.0
            self._tissue_force_vector[self.heart_axis] = -force  # the tissue pushes the tool back
        operator, plant = self.operator, self._operator_plant
        if operator is not None and plant is not None:
            self._operator_force_vector[self.operator_axis] = operator.step(
                t, plant.position_m, plant.velocity_m_s, plant.acceleration_m_s2
            )

    def truth_values(self) -> tuple[float, ...]:
        tissue = self.tissue
        task = self.task_operator
        values: tuple[float, ...] = (
            self.heart_position_m,
            tissue.contact_force_n if tissue else 0.0,
            tissue.deformation_m if tissue else 0.0,
            self.operator.hand_force_n if self.operator else task.hand_force_n if task else 0.0,
        )
        if task is None:
            return values
        if task.draw is None:
            return (*values, task.target_n)
        return (*values, task.draw_hand_force_n, task.target_n, 1.0 if task.drawing else 0.0, task.line_length_m)


def world_from(resources: dict[str, Any], needed_by: str) -> SimWorld:
    world = resources.get("world")
    if not isinstance(world, SimWorld):
        raise MissingResourceError(
            f"{needed_by} is a simulated device and needs a simulated world: add a top-level "
            "'world:' section with 'backend: sim.world' to the configuration"
        )
    return world
