"""Typed values exchanged with devices. SI units throughout; timestamps in seconds.

They are NamedTuples rather than dataclasses on purpose: the control cycle creates several per
cycle at 10 kHz, and a NamedTuple is immutable, cheap to build and cheap to unpack.
"""

from __future__ import annotations

import math
from typing import Final, NamedTuple

WRENCH_AXES: Final = ("fx", "fy", "fz", "tx", "ty", "tz")


class Wrench(NamedTuple):
    """A 6-axis force/torque reading in the sensor frame.

    Convention: the wrench the surroundings (a hand, tissue) apply to the tool beyond the
    sensor, as the sensor reports it (so it includes the tool's weight and inertia).
    """

    timestamp_s: float
    fx_n: float
    fy_n: float
    fz_n: float
    tx_nm: float
    ty_nm: float
    tz_nm: float

    @classmethod
    def from_axes(cls, timestamp_s: float, values: tuple[float, ...] | list[float]) -> Wrench:
        return cls(timestamp_s, *values)

    def axes(self) -> tuple[float, float, float, float, float, float]:
        return (self.fx_n, self.fy_n, self.fz_n, self.tx_nm, self.ty_nm, self.tz_nm)

    def is_finite(self) -> bool:
        return all(math.isfinite(v) for v in self)


class RobotState(NamedTuple):
    """Positions and velocities of a robot's Cartesian axes at one instant."""

    timestamp_s: float
    positions_m: tuple[float, ...]
    velocities_m_s: tuple[float, ...]


class RobotCommand(NamedTuple):
    """Actuator efforts for every axis, in the robot's effort unit (see ``Robot.effort_unit``)."""

    timestamp_s: float
    efforts: tuple[float, ...]


class TrackedPosition(NamedTuple):
    """The measured position of a moving target, such as the heart simulator's cam follower."""

    timestamp_s: float
    positions_m: tuple[float, ...]
