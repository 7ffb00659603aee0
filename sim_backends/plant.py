"""A single-input linear axis, discretized exactly with a zero-order hold.

Both simulated robots are sets of such axes: the PHANToM with the identified transfer function of
eq. (5), the Quanser with a mass and viscous friction. The step runs once per axis per physics step
(10 kHz in the paper's simulation); it is compiled with the rest of the cycle (README, Speed).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import linalg

from sim_backends import lti


class LinearAxis:
    """Position/effort transfer function ``num(s)/den(s)`` with relative degree >= 2.

    State-space form from ``lti.tf2ss``; ZOH discretization from ``lti.zoh`` (scipy.signal's
    ``tf2ss`` and ``cont2discrete``, the same arithmetic, without scipy.signal's import time).
    Position is ``C x``; velocity is ``C A x``, exact because ``C B = 0`` for relative degree >= 2.
    ``acceleration_m_s2`` is the mean acceleration over the last step, ``(v[k+1] - v[k]) / dt``,
    which is what an accelerometer averaging over the step reads.

    ``hold()`` is a holding brake: the axis is locked where it is, at rest (its state set to the
    rest state at that position, ``A x = 0``, ``C x = p``), and steps leave it there whatever the
    effort, until ``release()``. Only an axis with a free integrator (a rest state at every
    position: both simulated robots) can be held.
    """

    def __init__(self, num: Sequence[float], den: Sequence[float], dt_s: float) -> None:
        num_arr = np.atleast_1d(np.asarray(num, dtype=float))
        den_arr = np.atleast_1d(np.asarray(den, dtype=float))
        if len(np.trim_zeros(den_arr, "f")) - len(np.trim_zeros(num_arr, "f")) < 2:
            raise ValueError("LinearAxis needs a transfer function of relative degree >= 2 (position from effort)")
        a, b, c, _ = lti.tf2ss(num_arr, den_arr)
        ad, bd = lti.zoh(a, b, dt_s)
        self.dt_s: float = dt_s
        self._order: int = a.shape[0]
        # Python floats, not numpy scalars: arithmetic on numpy scalars costs ten times more
        self._ad: list[list[float]] = [[float(v) for v in row] for row in ad]
        self._bd: list[float] = [float(v) for v in bd[:, 0]]
        self._c: list[float] = [float(v) for v in c[0]]
        self._cv: list[float] = [float(v) for v in (c @ a)[0]]
        self._x: list[float] = [0.0] * self._order
        self.position_m: float = 0.0
        self.velocity_m_s: float = 0.0
        self.acceleration_m_s2: float = 0.0
        # the rest state at 1 m (A x = 0, C x = 1), scaled by the position when the axis is held
        self._rest: list[float] = _rest_state(a, c)
        self.held: bool = False

    @property
    def at_rest(self) -> bool:
        return not any(self._x)

    def reset(self) -> None:
        self._x = [0.0] * self._order
        self.position_m = self.velocity_m_s = self.acceleration_m_s2 = 0.0

    def hold(self) -> None:
        """Lock the axis at its position, at rest (a holding brake), until ``release()``."""
        if not self._rest:
            raise ValueError("this axis has no rest state at an arbitrary position (no free integrator): it cannot be held")
        position = self.position_m
        self._x = [position * r for r in self._rest]
        self.velocity_m_s = self.acceleration_m_s2 = 0.0
        self.held = True

    def release(self) -> None:
        """Let the axis move again, from rest where it was held."""
        self.held = False

    def step(self, effort: float) -> None:
        """Advance one ``dt_s`` with ``effort`` held constant over the step: ``x <- Ad x + Bd effort``."""
        x = self._x
        if self.held:
            self.acceleration_m_s2 = 0.0
            return
        if effort == 0.0 and not any(x):
            # an axis at rest with zero effort stays exactly at rest
            self.acceleration_m_s2 = 0.0
            return
        ad, bd = self._ad, self._bd
        new = [0.0] * len(x)
        for i in range(len(x)):
            row = ad[i]
            total = 0.0
            for j in range(len(x)):
                total += row[j] * x[j]
            new[i] = total + bd[i] * effort
        self._x = new
        velocity = _dot(self._cv, new)
        self.acceleration_m_s2 = (velocity - self.velocity_m_s) / self.dt_s
        self.position_m = _dot(self._c, new)
        self.velocity_m_s = velocity


def _rest_state(a: np.ndarray, c: np.ndarray) -> list[float]:
    """The state at rest at position 1 (``A x = 0``, ``C x = 1``), or [] if there is none."""
    null = linalg.null_space(a)
    for k in range(null.shape[1]):
        vector = null[:, k]
        position = float((c @ vector)[0])
        if abs(position) > 1e-12:
            return [float(v) / position for v in vector]
    return []


def _dot(coefficients: list[float], values: list[float]) -> float:
    total = 0.0
    for i in range(len(values)):
        total += coefficients[i] * values[i]
    return total
