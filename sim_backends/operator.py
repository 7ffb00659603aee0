"""The human operator's arm holding the master handle: eq. (6) driven by the muscle force of eq. (8).

    f_h = f_h*(t) - (m_h x_m'' + c_h x_m' + k_h x_m)                      (6)
    f_h*(t) = mean - amplitude cos(w t)   (eq. 8: 5 - 5 cos(0.05 pi t) N)   (8)

``f_h`` is the force the hand applies to the handle along ``axis``; ``x_m`` is measured from the
handle's start, where the arm is at rest.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class CosineForce(BaseModel):
    """Eq. (8): a smooth push and release over one period."""

    model_config = ConfigDict(extra="forbid")
    profile: Literal["cosine"] = "cosine"
    mean_n: float = 5.0
    amplitude_n: float = 5.0
    frequency_rad_s: float = Field(0.05 * math.pi, gt=0.0)

    def force_n(self, t_s: float) -> float:
        return self.mean_n - self.amplitude_n * math.cos(self.frequency_rad_s * t_s)

    def as_function(self) -> Callable[[float], float]:
        """``force_n`` as a plain function of ``t_s``, the same arithmetic on the same values.

        For the per-physics-step path: every attribute access on a pydantic model goes through its
        ``__getattr__`` hook, which costs more than the whole formula.
        """
        mean, amplitude, w = self.mean_n, self.amplitude_n, self.frequency_rad_s
        cos = math.cos

        def force_n(t_s: float) -> float:
            return mean - amplitude * cos(w * t_s)

        return force_n


class OperatorConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    holds: str = Field(description="the robot whose handle the operator holds")
    axis: str = Field("x", pattern="^[xyz]$")
    mass_kg: float = Field(3.25, gt=0.0, description="m_h (Table 3)")
    damping_ns_per_m: float = Field(20.0, ge=0.0, description="c_h (Table 3)")
    stiffness_n_per_m: float = Field(300.0, ge=0.0, description="k_h (Table 3)")
    force: CosineForce = Field(default_factory=CosineForce)


class Operator:
    __slots__ = ("_m", "_c", "_k", "_profile", "_muscle_force_n", "hand_force_n")

    def __init__(self, config: OperatorConfig) -> None:
        self._m = config.mass_kg
        self._c = config.damping_ns_per_m
        self._k = config.stiffness_n_per_m
        self._profile = config.force
        self._muscle_force_n = config.force.as_function()
        self.hand_force_n = 0.0

    def step(self, t_s: float, position_m: float, velocity_m_s: float, acceleration_m_s2: float) -> float:
        """The hand force at ``t_s`` given the handle's kinematics."""
        force = self.hand_force_n = self._muscle_force_n(t_s) - (
            self._m * acceleration_m_s2 + self._c * velocity_m_s + self._k * position_m
        )
        return force
