"""Simulated PHANToM Premium 1.5A (backend ``sim.phantom``).

Each Cartesian axis follows the identified x-axis model of eq. (5) (after Cavusoglu et al.), as
reconstructed in the project notes:

    x/u (s) = (s^2 + 5.716 s + 9.201e4) / ( s^2 (3.329e-6 s^2 + 0.001226 s + 1.536) )

a double integrator with a lightly damped zero pair at 303 rad/s and pole pair at 679 rad/s, as
a cable-driven arm shows. The input ``u`` is the actuator effort in the model's own unit: the
paper does not say what it is, only that the gain is large (hence the tiny tracking errors). The
paper identified the x axis only; the same model is used for y and z, and the paper's simulation
configures ``axes: [x]``.

Workspace: 381 x 267 x 191 mm (the vendor's figure for the Premium 1.5), centred on the start.
Effort limit: the model's low-frequency gain is 9.201e4 / 1.536 = 5.99e4 (m/s^2) per unit, so
the default 1e-3 units bounds the commanded acceleration near 60 m/s^2 (about 6 g).
"""

from __future__ import annotations

from typing import ClassVar

from mypy_extensions import mypyc_attr

from sim_backends.config import (  # noqa: F401 - re-exported: the backend's own configuration
    EQ5_DENOMINATOR,
    EQ5_NUMERATOR,
    WORKSPACE_M,
    PhantomConfig,
)
from sim_backends.robot import SimRobot, SimRobotConfig  # noqa: F401 - re-exported, as before


@mypyc_attr(allow_interpreted_subclasses=True)  # compiled; other packages may subclass it
class SimPhantom(SimRobot):
    Config: ClassVar[type[PhantomConfig]] = PhantomConfig
    effort_unit = "model unit of eq. (5)"

    @classmethod
    def effort_limit(cls, config: PhantomConfig) -> float:  # type: ignore[override]
        return config.effort_limit

    @classmethod
    def nominal_transfer_function(cls, config: object, axis: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
        cfg: PhantomConfig = config  # type: ignore[assignment]
        return cfg.numerator, cfg.denominator
