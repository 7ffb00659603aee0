"""The human operator's arm holding the master handle.

The paper's simulation (``force.profile: cosine``, ``Operator``): eq. (6) driven by the muscle
force of eq. (8),

    f_h = f_h*(t) - (m_h x_m'' + c_h x_m' + k_h x_m)                      (6)
    f_h*(t) = mean - amplitude cos(w t)   (eq. 8: 5 - 5 cos(0.05 pi t) N)   (8)

``f_h`` is the force the hand applies to the handle along ``axis``; ``x_m`` is measured from the
handle's start, where the arm is at rest.

The experiments' operator (``force.profile: regulated``, ``TaskOperator``): the same arm, holding
a force profile by feel (``RegulatedForce``), optionally drawing a line along a second axis
(``DrawTask``), one virtual participant per seed (``OperatorVariability``).
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from sim_backends.config import (  # noqa: F401 - re-exported: the backend's own configuration
    CosineForce,
    DrawTask,
    ForceSegment,
    OperatorConfig,
    OperatorVariability,
    RegulatedForce,
)
from sim_backends.tissue import Tissue


class Kinematics(Protocol):
    """What the operator feels of a plant: its motion along one axis (a ``LinearAxis``)."""

    position_m: float
    velocity_m_s: float
    acceleration_m_s2: float


class ForcePlan:
    """A ``RegulatedForce``'s targets over plain values, for the per-physics-step path (every
    attribute access on a pydantic model goes through its ``__getattr__`` hook)."""

    def __init__(self, profile: RegulatedForce) -> None:
        ends, forces, starts, previous = [], [], [], []
        elapsed, last = 0.0, profile.segments[0].force_n
        for segment in profile.segments:
            starts.append(elapsed)
            elapsed += segment.duration_s
            ends.append(elapsed)
            forces.append(segment.force_n)
            previous.append(last)
            last = segment.force_n
        #: per segment: (end s, start s, force N, the force before it N)
        self.segments: list[tuple[float, float, float, float]] = list(zip(ends, starts, forces, previous))
        self.transition_s: float = profile.transition_s

    def target_n(self, t_s: float) -> float | None:
        """The force she aims for at ``t_s`` (a raised cosine from the segment before over
        ``transition_s``), or None once the profile is over."""
        transition = self.transition_s
        for end, start, force, before in self.segments:
            if t_s < end:
                into = t_s - start
                if into < transition and force != before:
                    w = 0.5 - 0.5 * math.cos(math.pi * into / transition)
                    return before + w * (force - before)
                return force
        return None


class Operator:
    def __init__(self, config: OperatorConfig) -> None:
        self._m = config.mass_kg
        self._c = config.damping_ns_per_m
        self._k = config.stiffness_n_per_m
        if not isinstance(config.force, CosineForce):
            raise TypeError("Operator needs force.profile 'cosine' (eq. 8); 'regulated' is TaskOperator's")
        self._profile = config.force
        # eq. (8)'s constants as plain floats: the per-physics-step path reads them
        self._mean_n = config.force.mean_n
        self._amplitude_n = config.force.amplitude_n
        self._frequency_rad_s = config.force.frequency_rad_s
        self.hand_force_n = 0.0

    def step(self, t_s: float, position_m: float, velocity_m_s: float, acceleration_m_s2: float) -> float:
        """The hand force at ``t_s`` given the handle's kinematics."""
        muscle_n = self._mean_n - self._amplitude_n * math.cos(self._frequency_rad_s * t_s)
        force = self.hand_force_n = muscle_n - (
            self._m * acceleration_m_s2 + self._c * velocity_m_s + self._k * position_m
        )
        return force


class TaskOperator:
    """The operator of the experiments and of the user study (``force.profile: regulated``).

    Stepped by the world every physics step (``step``); writes her hand force on the handle along
    ``axis`` (and along ``draw.axis`` when drawing) into the handle's external-force vector.
    ``participant`` holds the parameters this seed drew (``OperatorVariability``).
    """

    def __init__(self, config: OperatorConfig, seed: int, dt_s: float) -> None:
        profile = config.force
        if not isinstance(profile, RegulatedForce):
            raise TypeError("TaskOperator needs force.profile 'regulated'")
        variability = config.variability
        # her own random stream, independent of the sensors' noise (same seed: same participant)
        rng = np.random.default_rng([seed, 0x0BE7])
        draws = rng.uniform(-1.0, 1.0, size=4)  # always four, so one fraction does not shift the others
        delay_s = (profile.reaction_delay_s if variability.reaction_delay_s is None
                   else float(rng.uniform(*variability.reaction_delay_s)))
        self.participant = {
            "force_scale": 1.0 + variability.force_fraction * draws[0],
            "speed_scale": 1.0 + variability.speed_fraction * draws[1],
            "gain_m_per_n_s": profile.gain_m_per_n_s * (1.0 + variability.gain_fraction * draws[2]),
            "arm_stiffness_n_per_m": config.stiffness_n_per_m * (1.0 + variability.stiffness_fraction * draws[3]),
            "reaction_delay_s": delay_s,
        }
        self._plan = ForcePlan(profile)
        self._force_scale = self.participant["force_scale"]
        self._gain = self.participant["gain_m_per_n_s"]
        self._max_speed = profile.max_speed_m_s
        self._leave_speed = profile.leave_speed_m_s
        self._m, self._c = config.mass_kg, config.damping_ns_per_m
        self._k = self.participant["arm_stiffness_n_per_m"]
        self._dt = dt_s
        # the force she felt, reaction_delay_s ago: a ring of past hand forces, one per physics step
        self._felt = [0.0] * max(1, round(delay_s / dt_s))
        self._felt_length = len(self._felt)
        self._felt_index = 0
        self._intent_m = 0.0
        self.hand_force_n = 0.0
        self.target_n = 0.0
        self.draw = draw = config.draw
        self._draw_speed = draw.hand_speed_m_s * self.participant["speed_scale"] if draw else 0.0
        # the task's thresholds as plain floats: _draw_step reads them every physics step
        self._contact_fraction = draw.felt_contact_fraction if draw else 0.0
        self._start_after_s = draw.start_after_s if draw else 0.0
        self._resume_after_s = draw.resume_after_s if draw else 0.0
        self._ink_force_n = draw.ink_force_n if draw else 0.0
        self._line_length_m = draw.length_m if draw else 0.0
        self._draw_intent_m = 0.0
        self._felt_contact_s = 0.0
        self._perceived_n = 0.0
        self._perception_weight = (1.0 - math.exp(-dt_s / draw.perception_time_constant_s)
                                   if draw and draw.perception_time_constant_s > 0.0 else 1.0)
        self.drawing = False
        self.started = False  # she has begun the line
        self.line_length_m = 0.0
        self.line_done = False
        self.draw_hand_force_n = 0.0
        self._slave_draw_last_m = 0.0
        self._handle: Kinematics | None = None
        self._handle_draw: Kinematics | None = None
        self._slave_draw: Kinematics | None = None
        self._tissue: Tissue | None = None
        self._forces: list[float] = []
        self._axis = self._draw_axis = 0

    def attach(self, handle: Kinematics, handle_draw: Kinematics | None, slave_draw: Kinematics | None,
               tissue: Tissue | None, forces: list[float],
               axis: int, draw_axis: int) -> None:
        """The world's parts she acts on and sees: the handle's plants along her pressing and drawing
        axes, the slave's plant along the drawing axis and the tissue (the line), and the handle's
        external-force vector (world axes)."""
        self._handle, self._handle_draw, self._slave_draw, self._tissue = handle, handle_draw, slave_draw, tissue
        self._forces, self._axis, self._draw_axis = forces, axis, draw_axis
        if slave_draw is not None:
            self._slave_draw_last_m = slave_draw.position_m

    def step(self, t_s: float) -> None:
        felt = self._felt[self._felt_index]
        target = self._plan.target_n(t_s)
        if target is None or self.line_done:
            self.target_n = 0.0
            # she lets go: back to where her hand started, and rests there
            v_d = -self._leave_speed if self._intent_m > 0.0 else 0.0
        else:
            target *= self._force_scale
            self.target_n = target
            v_d = self._gain * (target - felt)
            v_d = max(-self._max_speed, min(self._max_speed, v_d))
        self._intent_m += v_d * self._dt
        h = self._handle
        if h is None:
            raise RuntimeError("TaskOperator.step before attach")
        force = self._k * (self._intent_m - h.position_m) + self._c * (v_d - h.velocity_m_s) - self._m * h.acceleration_m_s2
        self._felt[self._felt_index] = force
        self._felt_index = (self._felt_index + 1) % self._felt_length
        self.hand_force_n = self._forces[self._axis] = force
        if self.draw is not None:
            self._draw_step(felt)

    def _draw_step(self, felt_n: float) -> None:
        perceived = self._perceived_n = self._perceived_n + self._perception_weight * (felt_n - self._perceived_n)
        believes_contact = (not self.line_done and self.target_n > 0.0
                            and perceived >= self._contact_fraction * self.target_n)
        if believes_contact:
            self._felt_contact_s += self._dt
            if self._felt_contact_s >= (self._resume_after_s if self.started else self._start_after_s):
                self.drawing = self.started = True
        else:
            self._felt_contact_s = 0.0
            self.drawing = False
        v_d = self._draw_speed if self.drawing else 0.0
        self._draw_intent_m += v_d * self._dt
        h, slave, tissue = self._handle_draw, self._slave_draw, self._tissue
        if h is None or slave is None or tissue is None:
            raise RuntimeError("TaskOperator: drawing before attach (or attached without the drawing axis and tissue)")
        force = (self._k * (self._draw_intent_m - h.position_m) + self._c * (v_d - h.velocity_m_s)
                 - self._m * h.acceleration_m_s2)
        self.draw_hand_force_n = self._forces[self._draw_axis] = force
        slave_m = slave.position_m
        if tissue.contact_force_n >= self._ink_force_n:
            self.line_length_m += abs(slave_m - self._slave_draw_last_m)
            if self.line_length_m >= self._line_length_m:
                self.line_done = True
        self._slave_draw_last_m = slave_m
