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
from collections.abc import Callable
from typing import Any, Literal

import numpy as np

from pydantic import BaseModel, ConfigDict, Field, model_validator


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



class ForceSegment(BaseModel):
    model_config = ConfigDict(extra="forbid")
    force_n: float = Field(ge=0.0, description="the hand force the operator aims for")
    duration_s: float = Field(gt=0.0)


class RegulatedForce(BaseModel):
    """The experiments' operator (Sec. 5.1): she holds a force profile on the handle by feel.

    Her arm is eq. (6)'s impedance about a hand position she intends, ``x_d``:

        f_h = k_h (x_d - x_m) + c_h (v_d - v_m) - m_h a_m

    and she moves ``x_d`` to bring the force she felt ``reaction_delay_s`` ago to the target:

        v_d = clip(gain (f_target(t) - f_h(t - delay)), -max_speed, +max_speed)

    In free space the handle resists little, so she moves toward the tissue at ``max_speed``: the
    approach. In contact she settles where the handle pushes back with the target force. After
    the last segment (or, in the drawing task, once the line is drawn) she backs away at
    ``leave_speed_m_s`` to where her hand started, and rests there: the release. Targets change between segments on a raised cosine over
    ``transition_s``. She cannot follow a heartbeat: with ``gain * k`` about 1-2 /s for the
    stiffness ``k`` she feels, her force loop is slower than 1 Hz, as a person's is.
    """

    model_config = ConfigDict(extra="forbid")
    profile: Literal["regulated"] = "regulated"
    segments: list[ForceSegment] = Field(min_length=1)
    transition_s: float = Field(1.0, ge=0.0)
    reaction_delay_s: float = Field(0.15, ge=0.0, description="how old the force she acts on is")
    gain_m_per_n_s: float = Field(0.005, gt=0.0, description="hand speed per newton of force error")
    max_speed_m_s: float = Field(0.01, gt=0.0, description="her fastest deliberate hand speed (the approach)")
    leave_speed_m_s: float = Field(0.01, gt=0.0)

    @property
    def total_s(self) -> float:
        return sum(s.duration_s for s in self.segments)

    def target_n(self, t_s: float) -> float | None:
        """The force she aims for at ``t_s``, or None once the profile is over (she leaves)."""
        return self.as_function()(t_s)

    def as_function(self) -> Callable[[float], float | None]:
        """``target_n`` as a plain function over plain values (the per-physics-step path: see
        ``CosineForce.as_function``)."""
        ends, forces, starts, previous = [], [], [], []
        elapsed, last = 0.0, self.segments[0].force_n
        for segment in self.segments:
            starts.append(elapsed)
            elapsed += segment.duration_s
            ends.append(elapsed)
            forces.append(segment.force_n)
            previous.append(last)
            last = segment.force_n
        plan = tuple(zip(ends, starts, forces, previous))
        transition = self.transition_s
        cos, pi = math.cos, math.pi

        def target_n(t_s: float) -> float | None:
            for end, start, force, before in plan:
                if t_s < end:
                    into = t_s - start
                    if into < transition and force != before:
                        w = 0.5 - 0.5 * cos(pi * into / transition)
                        return before + w * (force - before)
                    return force
            return None

        return target_n


class DrawTask(BaseModel):
    """The user study's task (Sec. 5.2): in contact, draw a line of ``length_m`` along ``axis``.

    She draws (moves her hand along ``axis`` at ``hand_speed_m_s``) while she believes the tool is
    on the tissue, that is while the force she perceives is at least ``felt_contact_fraction`` of
    her target. She starts once she has perceived contact for ``start_after_s``; when it falls
    below, she stops and presses on, and she draws again once she has perceived contact for
    ``resume_after_s``. What she perceives is the force she felt
    ``reaction_delay_s`` ago, smoothed over ``perception_time_constant_s``: a person does not
    resolve each heartbeat's dip in a steady push as losing the tissue. The line is the slave's
    travel along ``axis`` while the tool presses on the tissue with at least ``ink_force_n`` (the
    marker leaves no mark below it). When it is ``length_m`` long she lets go of the tissue.
    """

    model_config = ConfigDict(extra="forbid")
    axis: str = Field("y", pattern="^[xyz]$")
    length_m: float = Field(0.03, gt=0.0, description="the line to draw on the tissue (paper: ~3 cm)")
    hand_speed_m_s: float = Field(0.0025, gt=0.0, description="her hand's speed along the line while drawing")
    felt_contact_fraction: float = Field(0.5, gt=0.0, lt=1.0)
    start_after_s: float = Field(1.0, ge=0.0, description="perceived contact before she starts the line")
    resume_after_s: float = Field(0.3, ge=0.0)
    perception_time_constant_s: float = Field(0.3, ge=0.0)
    ink_force_n: float = Field(0.05, gt=0.0)


class OperatorVariability(BaseModel):
    """One virtual participant per seed: her parameters, scaled by ``1 + U(-f, f)`` each, drawn
    from the run's seed (the same seed gives the same person, for paired comparisons)."""

    model_config = ConfigDict(extra="forbid")
    force_fraction: float = Field(0.0, ge=0.0, lt=1.0, description="the target forces")
    speed_fraction: float = Field(0.0, ge=0.0, lt=1.0, description="the drawing speed")
    gain_fraction: float = Field(0.0, ge=0.0, lt=1.0, description="how hard she corrects a force error")
    stiffness_fraction: float = Field(0.0, ge=0.0, lt=1.0, description="her arm's stiffness")
    reaction_delay_s: tuple[float, float] | None = Field(None, description="uniform range; null: the profile's")

    @model_validator(mode="after")
    def _delay_range(self) -> OperatorVariability:
        if self.reaction_delay_s is not None and not 0.0 <= self.reaction_delay_s[0] <= self.reaction_delay_s[1]:
            raise ValueError(f"reaction_delay_s must be (low, high) with 0 <= low <= high, got {self.reaction_delay_s}")
        return self

class OperatorConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    holds: str = Field(description="the robot whose handle the operator holds")
    axis: str = Field("x", pattern="^[xyz]$")
    mass_kg: float = Field(3.25, gt=0.0, description="m_h (Table 3)")
    damping_ns_per_m: float = Field(20.0, ge=0.0, description="c_h (Table 3)")
    stiffness_n_per_m: float = Field(300.0, ge=0.0, description="k_h (Table 3)")
    force: CosineForce | RegulatedForce = Field(default_factory=CosineForce, discriminator="profile")
    draw: DrawTask | None = Field(None, description="the user study's line drawing (needs force profile 'regulated')")
    variability: OperatorVariability = Field(default_factory=OperatorVariability)

    @model_validator(mode="after")
    def _draw_needs_regulation(self) -> OperatorConfig:
        if self.draw is not None and not isinstance(self.force, RegulatedForce):
            raise ValueError("draw: the drawing operator holds her force by feel: it needs force.profile 'regulated'")
        if self.draw is not None and self.draw.axis == self.axis:
            raise ValueError(f"draw.axis must differ from the pressing axis {self.axis!r}")
        return self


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
        self._target_n = profile.as_function()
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
        self._handle = self._handle_draw = self._slave_draw = None
        self._tissue: Any = None
        self._forces: list[float] = []
        self._axis = self._draw_axis = 0

    def attach(self, handle: Any, handle_draw: Any, slave_draw: Any, tissue: Any, forces: list[float],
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
        target = self._target_n(t_s)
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
        h = self._handle_draw
        force = (self._k * (self._draw_intent_m - h.position_m) + self._c * (v_d - h.velocity_m_s)
                 - self._m * h.acceleration_m_s2)
        self.draw_hand_force_n = self._forces[self._draw_axis] = force
        slave_m = self._slave_draw.position_m
        if self._tissue.contact_force_n >= self._ink_force_n:
            self.line_length_m += abs(slave_m - self._slave_draw_last_m)
            if self.line_length_m >= self._line_length_m:
                self.line_done = True
        self._slave_draw_last_m = slave_m
