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

from sim_backends.config import (  # noqa: F401 - re-exported: the backend's own configuration
    Harmonic,
    HeartConfig,
    Respiration,
)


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

    def position_m(self, t_s: float) -> float:
        return self._offset + sum((a * (1.0 - math.cos(w * t_s + p)) for a, w, p in self._terms), 0.0)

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

