"""The configuration of the simulated backends: what their YAML sections may say.

Pydantic models only, one per backend section (``world:``, a robot's, a force sensor's, the heart
tracker's) and the parts they are made of. The simulation itself (``sim_backends.world``,
``.robot``, ``.force_sensor``, ...) is compiled (README, Speed), and a compiled module cannot
hold a pydantic model (its class body is plain Python that pydantic rewrites), so the models live
here and the backends re-export the ones they take.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from pydantic import BaseModel, Field, field_validator, model_validator

from drivers.can.catalog import NODE_ID_MAX, NODE_ID_MIN
from drivers.config import STRICT_CONFIG
from drivers.faults import FaultSpec
from drivers.presets import ROBOT_PRESETS, SENSOR_PRESETS


class Harmonic(BaseModel):
    model_config = STRICT_CONFIG
    multiple: int = Field(ge=2, description="harmonic number k: frequency k * frequency_rad_s")
    amplitude_m: float = Field(ge=0.0)
    phase_rad: float = 0.0


class Respiration(BaseModel):
    model_config = STRICT_CONFIG
    amplitude_m: float = Field(ge=0.0)
    frequency_rad_s: float = Field(gt=0.0, description="breathing, typically 12-20 per minute (1.3-2.1 rad/s)")


class HeartConfig(BaseModel):
    model_config = STRICT_CONFIG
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


class TissueConfig(BaseModel):
    model_config = STRICT_CONFIG
    touched_by: str = Field(description="the robot whose tool touches the tissue")
    stiffness_n_per_m: float = Field(200.0, gt=0.0, description="k_e (Table 3: 200)")
    damping_ns_per_m: float = Field(4.5, ge=0.0, description="c_e (Table 3: 4.5)")
    mass_kg: float = Field(0.25, gt=0.0, description="m_e (Table 3: 0.25)")
    contact_stiffness_n_per_m: float = Field(2000.0, gt=0.0, description="k_c, tool-tissue penalty stiffness")
    contact_damping_ns_per_m: float = Field(4.0, ge=0.0, description="c_c, tool-tissue contact damping")

    def force_per_displacement(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """``f_c / x`` (s) while touching, the heart still: the contact ``k_c + c_c s`` in series with
        the layer ``m_e s^2 + c_e s + k_e``, as (numerator, denominator) in descending powers of s."""
        contact = np.array([self.contact_damping_ns_per_m, self.contact_stiffness_n_per_m])
        layer = np.array([self.mass_kg, self.damping_ns_per_m, self.stiffness_n_per_m])
        return tuple(np.polymul(contact, layer)), tuple(np.polyadd(contact, layer))

    def stability_number(self, dt_s: float) -> float:
        """sqrt((k_e + k_c) / m_e) * dt; the semi-implicit Euler integration needs it below 2."""
        return math.sqrt((self.stiffness_n_per_m + self.contact_stiffness_n_per_m) / self.mass_kg) * dt_s


class CosineForce(BaseModel):
    """Eq. (8): a smooth push and release over one period."""

    model_config = STRICT_CONFIG
    profile: Literal["cosine"] = "cosine"
    mean_n: float = 5.0
    amplitude_n: float = 5.0
    frequency_rad_s: float = Field(0.05 * math.pi, gt=0.0)

    def force_n(self, t_s: float) -> float:
        return self.mean_n - self.amplitude_n * math.cos(self.frequency_rad_s * t_s)


class ForceSegment(BaseModel):
    model_config = STRICT_CONFIG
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

    model_config = STRICT_CONFIG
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
        from sim_backends.operator import ForcePlan  # the runtime half (compiled), which imports this module

        return ForcePlan(self).target_n(t_s)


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

    model_config = STRICT_CONFIG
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

    model_config = STRICT_CONFIG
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
    model_config = STRICT_CONFIG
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


class NoiseConfig(BaseModel):
    model_config = STRICT_CONFIG
    variance_n2: float = Field(0.005, ge=0.0, description="force-signal noise variance (paper: 0.005 N^2)")
    torque_variance_nm2: float = Field(1e-6, ge=0.0, description="torque-signal noise variance")


class WorldConfig(BaseModel):
    model_config = STRICT_CONFIG
    physics_rate_hz: float = Field(10000.0, gt=0.0)
    gravity_m_s2: tuple[float, float, float] = (0.0, 0.0, -9.81)
    heart: HeartConfig = Field(default_factory=HeartConfig)
    tissue: TissueConfig | None = None
    operator: OperatorConfig | None = None
    noise: NoiseConfig = Field(default_factory=NoiseConfig)

    @model_validator(mode="after")
    def _tissue_integration_stable(self) -> WorldConfig:
        if self.tissue is not None:
            number = self.tissue.stability_number(1.0 / self.physics_rate_hz)
            if number >= 2.0:
                raise ValueError(
                    f"physics_rate_hz {self.physics_rate_hz} is too low for the tissue: sqrt((k_e + k_c) / m_e) * dt = "
                    f"{number:.3f} must be < 2 for its semi-implicit Euler integration"
                )
        return self


class SimRobotConfig(BaseModel):
    """Keys every simulated robot accepts. Subclasses add their model parameters.

    ``command_timeout_s`` and ``quick_stop_deceleration_m_s2`` are the simulated drive's command
    watchdog, what a real drive is configured with on the drive itself (CiA 402: the lost-command
    reaction and the quick stop deceleration, 0x6085). They take effect where a firmware node runs
    the robot behind a bus (``sim_backends.can_nodes.RobotNode``, which reads them from here: a
    device's ``simulated:`` section is the one place to set them); in-process
    (``--backend sim``) the controller writes to the robot directly and there is no command stream
    to lose. After ``command_timeout_s`` without a command the drive quick-stops: it decelerates each
    axis at ``quick_stop_deceleration_m_s2`` to standstill and holds it with its brake.
    """

    model_config = STRICT_CONFIG
    axes: list[str] = Field(description="Cartesian axes this robot simulates, a subset of its own")
    workspace_m: tuple[float, ...] = Field(description="workspace extent along each of the robot's own axes, centred on the start")
    command_timeout_s: float | None = Field(
        0.01, gt=0.0, description="the drive's command watchdog behind a bus: ten 1 kHz cycles without a command; null: off")
    quick_stop_deceleration_m_s2: float = Field(
        20.0, gt=0.0, description="the drive's quick stop after a command timeout (CiA 402 0x6085), per axis")

    @model_validator(mode="after")
    def _axes_unique(self) -> SimRobotConfig:
        if len(set(self.axes)) != len(self.axes):
            raise ValueError(f"axes must not repeat, got {self.axes}")
        return self


# Eq. (5): numerator and denominator of x/u in descending powers of s.
EQ5_NUMERATOR = (1.0, 5.716, 9.201e4)


EQ5_DENOMINATOR = (3.329e-6, 0.001226, 1.536, 0.0, 0.0)


_PHANTOM, _QUANSER = ROBOT_PRESETS["phantom"], ROBOT_PRESETS["quanser"]
WORKSPACE_M = (_PHANTOM.workspace_m["x"], _PHANTOM.workspace_m["y"], _PHANTOM.workspace_m["z"])


class PhantomConfig(SimRobotConfig):
    axes: list[str] = Field(default_factory=lambda: ["x", "y", "z"])
    numerator: tuple[float, ...] = EQ5_NUMERATOR
    denominator: tuple[float, ...] = EQ5_DENOMINATOR
    effort_limit: float = Field(_PHANTOM.effort_limit, gt=0.0, description="per axis, in the model's effort unit")
    workspace_m: tuple[float, float, float] = WORKSPACE_M


class QuanserConfig(SimRobotConfig):
    axes: list[str] = Field(default_factory=lambda: ["x", "y"])
    equivalent_mass_kg: float = Field(0.3, gt=0.0)
    viscous_friction_ns_per_m: float = Field(5.0, ge=0.0)
    current_loop_time_constant_s: float = Field(0.5e-3, gt=0.0)
    force_limit_n: float = Field(_QUANSER.effort_limit, gt=0.0)
    workspace_m: tuple[float, float] = (_QUANSER.workspace_m["x"], _QUANSER.workspace_m["y"])


Six = tuple[float, float, float, float, float, float]


#: the lowest low-pass cutoff a simulated sensor accepts, as a fraction of its sample rate: a
#: Butterworth filter's rest state is a singular system from about 2e-9 of it (orders 2-8)
MIN_CUTOFF_OF_SAMPLE_RATE = 1e-6


class ForceSensorConfig(BaseModel):
    model_config = STRICT_CONFIG
    mounted_on: str = Field(description="the robot whose tool this sensor carries")
    tool_mass_kg: float = Field(0.01, ge=0.0, description="mass beyond the sensor (tool, handle)")
    sample_rate_hz: float = Field(gt=0.0)
    filter_cutoff_hz: float | None = Field(500.0, gt=0.0)
    filter_order: int = Field(2, ge=1, le=8)
    noise_variance_n2: float | None = Field(None, ge=0.0, description="null: the world's noise.variance_n2")
    torque_noise_variance_nm2: float | None = Field(None, ge=0.0, description="null: the world's noise.torque_variance_nm2")
    bias: Six = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    rated_range: Six
    resolution: Six

    @field_validator("rated_range", "resolution")
    @classmethod
    def _positive(cls, value: Six) -> Six:
        if any(v <= 0.0 for v in value):
            raise ValueError("every axis must be > 0")
        return value

    @model_validator(mode="after")
    def _filter_below_nyquist(self) -> ForceSensorConfig:
        if self.filter_cutoff_hz is not None and self.filter_cutoff_hz >= self.sample_rate_hz / 2:
            raise ValueError(f"filter_cutoff_hz ({self.filter_cutoff_hz:g} Hz) must be below half of sample_rate_hz "
                             f"({self.sample_rate_hz / 2:g} Hz): a digital filter cannot cut off above Nyquist")
        if self.filter_cutoff_hz is not None and self.filter_cutoff_hz < MIN_CUTOFF_OF_SAMPLE_RATE * self.sample_rate_hz:
            raise ValueError(f"filter_cutoff_hz ({self.filter_cutoff_hz:g} Hz) must be at least "
                             f"{MIN_CUTOFF_OF_SAMPLE_RATE:g} of sample_rate_hz ({self.sample_rate_hz:g} Hz): below that "
                             "the filter's sections are singular in double precision (and would take days to settle)")
        return self


class JR3Config(ForceSensorConfig):
    """JR3 50M31 (the -I25 load rating): +-111 N in x and y, +-222 N in z, +-2.8 N·m; the DSP
    receiver samples at 8 kHz and reports full scale as 16384 counts; filter 1 of its cascade of
    on-board low-pass filters is at 500 Hz (the next ones at 125, 31.25, 7.8 Hz)."""

    sample_rate_hz: float = Field(SENSOR_PRESETS["jr3"].sample_rate_hz, gt=0.0)
    rated_range: Six = SENSOR_PRESETS["jr3"].rated_range
    resolution: Six = SENSOR_PRESETS["jr3"].resolution


class ATIGammaConfig(ForceSensorConfig):
    """ATI Gamma, SI-32-2.5 calibration: +-32 N in x and y, +-100 N in z, +-2.5 N·m; resolution
    1/160 N, 1/80 N, 1/2000 N·m (x, y torque) and 1/4000 N·m (z torque); the Net F/T box streams
    at up to 7 kHz and filters on board."""

    sample_rate_hz: float = Field(SENSOR_PRESETS["ati_gamma"].sample_rate_hz, gt=0.0)
    rated_range: Six = SENSOR_PRESETS["ati_gamma"].rated_range
    resolution: Six = SENSOR_PRESETS["ati_gamma"].resolution


class HeartTrackerConfig(BaseModel):
    model_config = STRICT_CONFIG
    resolution_m: float = Field(1e-6, gt=0.0)


# ------------------------------------------------------------------------------------------------
# sim.can_firmware (sim_backends.can_nodes): the simulated CAN nodes
class FirmwareNodeConfig(BaseModel):
    """One node: which simulated device it puts on which bus, at which node id."""

    model_config = STRICT_CONFIG
    device: str = Field(description="a simulated device, by name, in resources['simulated_devices']")
    bus: str = Field(description="a bus, by name, in resources['bus_configs']")
    node_id: int = Field(ge=NODE_ID_MIN, le=NODE_ID_MAX)
    profile: Literal["phantom", "quanser"] | None = Field(None, description="robots: the command profile; null: from the robot")
    heartbeat_period_s: float = Field(0.1, gt=0.0)
    command_timeout_s: float | Literal["robot"] | None = Field(
        "robot", description="robots: the firmware's command watchdog (s); 'robot': the simulated robot's own; null: off")
    quick_stop_deceleration_m_s2: float | Literal["robot"] = Field(
        "robot", description="robots: the quick stop after a command timeout; 'robot': the simulated robot's own")

    @field_validator("command_timeout_s", "quick_stop_deceleration_m_s2")
    @classmethod
    def _positive(cls, value: float | str | None) -> float | str | None:
        if isinstance(value, float) and not value > 0.0:
            raise ValueError(f"must be > 0, got {value}")
        return value
    faults: list[FaultSpec] = Field(default_factory=list, description="injected frame and node faults (drivers.faults)")
    seed: int = Field(0, description="seeds the draws of the probabilistic faults")


class SimFirmwareConfig(BaseModel):
    model_config = STRICT_CONFIG
    nodes: list[FirmwareNodeConfig] = Field(min_length=1)
