"""The control schemes, by the name ``controller.scheme`` gives: name -> how to build its channels.

A scheme is one module with its ``teleop.channel.Channel`` subclasses and one entry here. Its
builder gets the controller's configuration and the force cap and returns one channel per
controlled axis, the switched axis (``controller.axis``) first, then ``follow_axes`` in order.
The configuration schema validates ``controller.scheme`` against this table, and refuses a
``controller.ramp`` for a scheme whose entry says it has none.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Final

from teleop.channel import Channel
from teleop.force_reflection import ForceReflectionAxis
from teleop.switching import FollowAxis, SwitchedAxis

if TYPE_CHECKING:  # the schema imports this table to validate against it
    from teleop.config.schema import ControllerConfig


@dataclass(frozen=True)
class Scheme:
    build: Callable[[ControllerConfig, float | None], list[Channel]]
    #: whether ``controller.ramp`` (the impedance ramp near the heart) applies
    has_ramp: bool
    description: str


def switched_impedance(config: ControllerConfig, force_limit_n: float | None) -> list[Channel]:
    """The paper's scheme on the switched axis (``teleop.switching``); the other axes follow."""
    dt, kf = config.period_s, config.force_scale
    m, s, ramp = config.master, config.slave, config.ramp
    switched = SwitchedAxis(m.no_contact.impedance(), m.contact.impedance(), s.no_contact.impedance(),
                            s.contact.impedance(), kf, dt, ramp.distance_m if ramp else None,
                            ramp.time_s if ramp else None, force_limit_n)
    follow: list[Channel] = [FollowAxis(m.no_contact.impedance(), s.no_contact.impedance(), kf, dt, force_limit_n)
                             for _ in config.follow_axes]
    return [switched, *follow]


def direct_force_reflection(config: ControllerConfig, force_limit_n: float | None) -> list[Channel]:
    """The baseline without motion compensation (``teleop.force_reflection``), on every axis."""
    admittance = (config.force_reflection.master or config.master.no_contact).impedance()
    return [ForceReflectionAxis(admittance, config.force_scale, config.period_s, force_limit_n)
            for _ in (config.axis, *config.follow_axes)]


SCHEMES: Final[dict[str, Scheme]] = {
    "switched_impedance": Scheme(switched_impedance, True, "the paper's switched-impedance scheme (Cheng & Tavakoli)"),
    "direct_force_reflection": Scheme(direct_force_reflection, False,
                                      "the baseline it is compared with, without motion compensation"),
}
