"""Reference impedance models, eqs. (1) and (2), parameterized per Table 1.

    m xr'' + c xr' + k (xr - x_ini) = f

Table 1 specifies each model by stiffness ``k``, natural frequency ``wn`` and damping ratio
``zeta``; mass and damping follow: ``m = k / wn^2``, ``c = 2 zeta sqrt(m k)`` (``derive``).

The model is integrated exactly: the force is held constant over the control period (zero-order
hold) and the 2x2 system is discretized with a matrix exponential (``scipy.linalg.expm`` of the
augmented matrix), recomputed only when the parameters change and cached per parameter set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.linalg import expm


@dataclass(frozen=True)
class Impedance:
    """Mass (kg), damping (N·s/m) and stiffness (N/m) of a reference model."""

    mass_kg: float
    damping_ns_per_m: float
    stiffness_n_per_m: float

    @property
    def natural_frequency_rad_s(self) -> float:
        return math.sqrt(self.stiffness_n_per_m / self.mass_kg)

    @property
    def damping_ratio(self) -> float:
        return self.damping_ns_per_m / (2.0 * math.sqrt(self.mass_kg * self.stiffness_n_per_m))


def derive(stiffness_n_per_m: float, natural_frequency_rad_s: float, damping_ratio: float) -> Impedance:
    """Table 1: mass and damping from stiffness, natural frequency and damping ratio."""
    mass = stiffness_n_per_m / natural_frequency_rad_s**2
    return Impedance(mass, 2.0 * damping_ratio * math.sqrt(mass * stiffness_n_per_m), stiffness_n_per_m)


def blend(free: Impedance, contact: Impedance, weight: float) -> Impedance:
    """An impedance ``weight`` of the way from ``free`` to ``contact`` (0 <= weight <= 1).

    Stiffness and damping ratio move linearly, natural frequency geometrically (it spans 1 to
    50 rad/s on the slave), so every intermediate model is a Table-1 model.
    """
    k = free.stiffness_n_per_m + weight * (contact.stiffness_n_per_m - free.stiffness_n_per_m)
    wn = free.natural_frequency_rad_s ** (1.0 - weight) * contact.natural_frequency_rad_s**weight
    zeta = free.damping_ratio + weight * (contact.damping_ratio - free.damping_ratio)
    return derive(k, wn, zeta)


@lru_cache(maxsize=4096)
def _zoh(mass: float, damping: float, stiffness: float, dt_s: float) -> tuple[float, ...]:
    m = np.zeros((3, 3))
    m[0, 1] = dt_s
    m[1, 0] = -stiffness / mass * dt_s
    m[1, 1] = -damping / mass * dt_s
    m[1, 2] = dt_s / mass
    e = expm(m)
    # Python floats, not numpy scalars: the same doubles, but arithmetic on numpy scalars costs about
    # ten times more, and these coefficients would make every signal downstream a numpy scalar.
    return tuple(float(v) for v in (e[0, 0], e[0, 1], e[1, 0], e[1, 1], e[0, 2], e[1, 2]))


class ReferenceModel:
    """One reference impedance model: state (position, velocity), parameters, anchor ``x_ini``."""

    __slots__ = ("dt_s", "position_m", "velocity_m_s", "impedance", "anchor_m", "_a00", "_a01", "_a10", "_a11", "_b0", "_b1", "_k")

    def __init__(self, impedance: Impedance, dt_s: float, position_m: float = 0.0) -> None:
        self.dt_s = dt_s
        self.position_m = position_m
        self.velocity_m_s = 0.0
        self.anchor_m = 0.0
        self.set_impedance(impedance, 0.0)

    def set_impedance(self, impedance: Impedance, anchor_m: float) -> None:
        """Change parameters and anchor; the state (position, velocity) carries over: bumpless."""
        self.impedance = impedance
        self.anchor_m = anchor_m
        self._a00, self._a01, self._a10, self._a11, self._b0, self._b1 = _zoh(
            impedance.mass_kg, impedance.damping_ns_per_m, impedance.stiffness_n_per_m, self.dt_s
        )
        self._k = impedance.stiffness_n_per_m

    def step(self, force_n: float) -> float:
        """Advance one period with ``force_n`` held; return the new reference position."""
        u = force_n + self._k * self.anchor_m
        x, v = self.position_m, self.velocity_m_s
        position = self.position_m = self._a00 * x + self._a01 * v + self._b0 * u
        self.velocity_m_s = self._a10 * x + self._a11 * v + self._b1 * u
        return position
