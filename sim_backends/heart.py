"""Heart surface motion along one axis: eq. (9), its quasi-periodic extension, and the cam.

Eq. (9) of the paper is ``x_e = -0.005 cos(7.5 t) + 0.005`` (m): a raised cosine of amplitude
``A`` about ``A``. Here it is shifted by ``offset_m`` so that the robot, starting at 0, first
approaches the heart, then touches it:

    x_e(t) = offset + A (1 - cos(w t)) + sum_k a_k (1 - cos(k w t + phi_k)) + respiration

``harmonics`` and ``respiration`` make the motion quasi-periodic, as a real heart's is; both
default to none, which is the paper's simulation.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from pydantic import BaseModel, ConfigDict, Field

_cos, _sin = math.cos, math.sin


class Harmonic(BaseModel):
    model_config = ConfigDict(extra="forbid")
    multiple: int = Field(ge=2, description="harmonic number k: frequency k * frequency_rad_s")
    amplitude_m: float = Field(ge=0.0)
    phase_rad: float = 0.0


class Respiration(BaseModel):
    model_config = ConfigDict(extra="forbid")
    amplitude_m: float = Field(ge=0.0)
    frequency_rad_s: float = Field(gt=0.0, description="breathing, typically 12-20 per minute (1.3-2.1 rad/s)")


class HeartConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    axis: str = Field("x", pattern="^[xyz]$", description="world axis along which the surface moves")
    offset_m: float = Field(0.010, description="surface position at its closest to the robot's start")
    amplitude_m: float = Field(0.005, ge=0.0, description="half of the peak-to-peak motion (eq. 9: 0.005)")
    frequency_rad_s: float = Field(7.5, gt=0.0, description="heartbeat (eq. 9: 7.5 rad/s, about 72 bpm)")
    harmonics: list[Harmonic] = Field(default_factory=list)
    respiration: Respiration | None = None

    @property
    def peak_to_peak_bound_m(self) -> float:
        """The surface's travel is at most this: each raised-cosine term ``A (1 - cos)`` spans 2 A."""
        amplitudes = [self.amplitude_m, *(h.amplitude_m for h in self.harmonics)]
        if self.respiration is not None:
            amplitudes.append(self.respiration.amplitude_m)
        return 2.0 * sum(amplitudes)


class HeartMotion:
    """Position, velocity and acceleration of the undeformed heart surface, in closed form."""

    def __init__(self, config: HeartConfig) -> None:
        self.config = config
        self._offset = config.offset_m
        # (amplitude, angular frequency, phase) of every raised-cosine term
        terms = [(config.amplitude_m, config.frequency_rad_s, 0.0)]
        terms += [(h.amplitude_m, h.multiple * config.frequency_rad_s, h.phase_rad) for h in config.harmonics]
        if config.respiration is not None:
            terms.append((config.respiration.amplitude_m, config.respiration.frequency_rad_s, 0.0))
        self._terms = tuple(terms)
        # The world asks for position and velocity every physics step: with one term (eq. 9, the
        # paper's simulation) ``position_velocity`` is replaced, for this instance, by a plain
        # function with the term's constants in its closure (``_one_term``): no loop, no attribute
        # lookups, no bound method; a * w precomputed (the loop computes the same product).
        if len(self._terms) == 1:
            self.position_velocity = _one_term(self._offset, *self._terms[0])

    def position_m(self, t_s: float) -> float:
        return self._offset + sum(a * (1.0 - math.cos(w * t_s + p)) for a, w, p in self._terms)

    def kinematics(self, t_s: float) -> tuple[float, float, float]:
        """(position m, velocity m/s, acceleration m/s^2) at ``t_s``."""
        x = self._offset
        v = 0.0
        acc = 0.0
        for a, w, p in self._terms:
            phase = w * t_s + p
            c = math.cos(phase)
            x += a * (1.0 - c)
            v += a * w * math.sin(phase)
            acc += a * w * w * c
        return x, v, acc

    def position_velocity(self, t_s: float) -> tuple[float, float]:
        """(position m, velocity m/s) at ``t_s``: ``kinematics`` without the acceleration."""
        x = self._offset
        v = 0.0
        for a, w, p in self._terms:
            phase = w * t_s + p
            x += a * (1.0 - math.cos(phase))
            v += a * w * math.sin(phase)
        return x, v


def _one_term(offset: float, a: float, w: float, p: float) -> Callable[[float], tuple[float, float]]:
    """``HeartMotion.position_velocity`` for a single raised-cosine term: the same arithmetic, in the
    same order, as the loop's first iteration from ``x = offset``, ``v = 0.0``."""
    aw = a * w

    def position_velocity(t_s: float) -> tuple[float, float]:
        phase = w * t_s + p
        return offset + a * (1.0 - _cos(phase)), 0.0 + aw * _sin(phase)

    return position_velocity
