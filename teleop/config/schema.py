"""The run configuration's schema: what a YAML file may say, as pydantic models.

``RunConfig`` is the file's own structure; device and world sections are ``{backend: NAME, ...}``
(``BackendSection``) here, and their backends' own ``Config`` models check the rest
(``teleop.config.loading``).
"""

from __future__ import annotations

import os
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from drivers.can.config import BusConfig  # without python-can: a configuration without a bus loads none
from drivers.config import STRICT_CONFIG
from drivers.faults import FaultSpec
from teleop.impedance import Impedance, derive
from teleop.schemes import SCHEMES


class Strict(BaseModel):
    model_config = STRICT_CONFIG


class ImpedanceSpec(Strict):
    """Table 1: a reference model by stiffness, natural frequency and damping ratio."""

    # Bounds far outside any reference model a teleoperator renders (Table 3: 10-200 N/m, 1-50 rad/s),
    # inside which the models' exact discretization stays finite.
    stiffness_n_per_m: float = Field(ge=1e-3, le=1e6, description="k, N/m (Table 3: 10 to 200)")
    natural_frequency_rad_s: float = Field(ge=1e-3, le=1e4, description="wn, rad/s (Table 1: 1 or 50)")
    damping_ratio: float = Field(gt=0.0, le=5.0)

    def impedance(self) -> Impedance:
        return derive(self.stiffness_n_per_m, self.natural_frequency_rad_s, self.damping_ratio)


class PIDSpec(Strict):
    kp: float = Field(ge=0.0)
    ki: float = Field(ge=0.0)
    kd: float = Field(ge=0.0)
    output_limit: float = Field(gt=0.0, description="effort limit, in the robot's effort unit")
    integral_limit: float | None = Field(None, gt=0.0)
    derivative: Literal["error", "velocity"] = Field(
        "error", description="what kd multiplies: the error's change over a period (the paper's PID), or the "
                             "reference's velocity less the robot's measured one (as the da Vinci Research "
                             "Kit's PID does): a sample that comes a period late or early is then no jolt")


class RoleSpec(Strict):
    no_contact: ImpedanceSpec
    contact: ImpedanceSpec
    pid: PIDSpec


class ContactDetectionSpec(Strict):
    method: Literal["position", "force"]
    enter_threshold: float = Field(description="m of penetration (position) or N of tissue force (force)")
    exit_threshold: float
    enter_debounce_s: float = Field(0.0, ge=0.0, description="the signal must stay past enter_threshold this long")
    exit_debounce_s: float = Field(0.02, ge=0.0, description="the signal must stay below exit_threshold this long")

    @model_validator(mode="after")
    def _hysteresis(self) -> ContactDetectionSpec:
        if self.exit_threshold > self.enter_threshold:
            raise ValueError(
                f"exit_threshold ({self.exit_threshold}) must not exceed enter_threshold ({self.enter_threshold})"
            )
        return self


class RampSpec(Strict):
    """The paper's continuous impedance increase near the heart (option)."""

    distance_m: float = Field(gt=0.0, description="start raising the impedances when the slave is this close")
    time_s: float = Field(gt=0.0, description="time to go from the no-contact to the contact impedance")


class ForceReflectionSpec(Strict):
    """The baseline without motion compensation (``scheme: direct_force_reflection``)."""

    master: ImpedanceSpec | None = Field(
        None, description="the admittance the master renders to the operator; null: master.no_contact")


class Roles(Strict):
    master_robot: str
    master_sensor: str
    slave_robot: str
    slave_sensor: str
    heart_tracker: str | None = None


class ControllerConfig(Strict):
    rate_hz: float = Field(gt=0.0)
    force_scale: float = Field(gt=0.0, description="k_f")
    scheme: str = Field(
        "switched_impedance", description="the control scheme, a name in teleop.schemes.SCHEMES: 'switched_impedance' "
                                          "(the paper's), or 'direct_force_reflection' (the baseline it is compared with)")
    force_reflection: ForceReflectionSpec = Field(default_factory=ForceReflectionSpec)
    axis: str = Field("x", pattern="^[xyz]$", description="the axis the heart moves along: switched impedance")
    follow_axes: list[str] = Field(default_factory=list, description="other axes: slave follows master")
    roles: Roles
    master: RoleSpec
    slave: RoleSpec
    contact_detection: ContactDetectionSpec
    ramp: RampSpec | None = None
    tare_sensors: bool = True

    @field_validator("scheme")
    @classmethod
    def _known_scheme(cls, scheme: str) -> str:
        if scheme not in SCHEMES:
            raise ValueError(f"unknown scheme {scheme!r}; known: {', '.join(sorted(SCHEMES))}")
        return scheme

    @model_validator(mode="after")
    def _axes(self) -> ControllerConfig:
        if self.axis in self.follow_axes:
            raise ValueError(f"follow_axes must not contain the switched axis {self.axis!r}")
        if self.ramp is not None and not SCHEMES[self.scheme].has_ramp:
            raise ValueError("ramp: the impedance ramp belongs to the switched-impedance scheme; "
                             f"remove it for scheme {self.scheme!r}")
        if self.contact_detection.method == "position" and self.roles.heart_tracker is None:
            raise ValueError("contact_detection.method 'position' needs roles.heart_tracker")
        return self

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


class SafetyConfig(Strict):
    """The safety supervisor (``teleop.safety``): limits, detection thresholds, the safe reaction."""

    enabled: bool = True
    check_rate_hz: float = Field(
        1000.0, gt=0.0, description="the full checks run at this rate at most; what the controller uses is checked for "
                                    "NaN every cycle, and the limits on references and forces hold every cycle")
    force_limit_n: float | None = Field(
        5.5, gt=0.0, description="cap on the force commanded into the tissue, k_f f_h (scenario 1: tissue damage above 5.5 N)")
    tissue_force_limit_n: float = Field(5.5, gt=0.0, description="a measured tissue force f_e above this is a fault")
    slave_workspace_m: tuple[float, float] | None = Field(
        None, description="allowed slave positions along the switched axis; null: the slave robot's position limits")
    max_reference_velocity_m_s: float = Field(0.5, gt=0.0)
    max_reference_acceleration_m_s2: float = Field(
        2000.0, gt=0.0, description="the light contact model reacts hard to force noise: the paper scenarios peak near 400 m/s^2")
    max_effort_saturated_s: float = Field(0.05, gt=0.0, description="a PID at its output limit this long is a fault")
    staleness_limit_s: float = Field(0.005, gt=0.0, description="a reading older than this is a fault (the watchdog)")
    # 8 ms: a frozen sensor is caught within 10 cycles at 1 kHz. False alarms: a live sensor's
    # output noise (variance 0.005 N^2, sigma 0.071 N, white at its sample rate) quantized at its
    # resolution (q = 1/160 N for the ATI Gamma, 111/16384 N for the JR3) makes k + 1 bit-identical
    # readings from independent samples (k identical comparisons) improbable: with the true force
    # still (the worst case), P = sum over counts of P(count)^(k+1) ~ (q / (sigma sqrt(2 pi)))^k / sqrt(k + 1).
    # q / (sigma sqrt(2 pi)) is 0.035 (ATI) and 0.038 (JR3); with k = 8 comparisons, P is 8e-13
    # (ATI) and 1.5e-12 (JR3) per check: 3e-6 and 5e-6 per hour of checks at 1 kHz (one in 200,000 h).
    # tests/test_safety_detection.py checks the estimate against quantized noise and against long
    # fault-free runs. The supervisor compares readings a sensor sample period apart, so a sensor
    # slower than the checks needs k sample periods, not k checks (Supervisor._stuck_stride).
    stuck_window_s: float | None = Field(
        0.008, gt=0.0, description="a force reading bit-identical over this many seconds of checks (at least 2 "
                                   "comparisons, each a sensor sample period apart) while it must change (slave in "
                                   "contact with the beating heart, master handle moving) is a stuck sensor; null: off")
    stuck_min_speed_m_s: float = Field(0.002, ge=0.0, description="the master handle speed above which its force must change")
    max_force_step_n: float | None = Field(
        1.0, gt=0.0, description="a force reading that jumps more than this from one cycle to the next is a sensor fault "
                                 "(a lost tare, a glitch): the tissue and the hand cannot move that fast; null: off")
    lost_frames_limit: int = Field(
        0, ge=0, description="more CAN frames lost (no reply to the latest SYNC when read) or repeated (rolling counter) "
                             "than this within lost_frames_window_s is a fault. 0: the first one is; a fault-free bus "
                             "(the virtual one) never loses one, and a lab on a noisy bus may raise it")
    lost_frames_window_s: float = Field(0.1, gt=0.0)
    node_silent_s: float = Field(0.3, gt=0.0, description="a CAN node whose heartbeat has not come for this long is silent")
    retreat_distance_m: float = Field(
        0.015, gt=0.0, description="how far the slave backs away from the tissue on a fault in contact: more than the "
                                   "heart's peak-to-peak motion, so the heart cannot reach the tool")
    retreat_time_s: float = Field(0.3, gt=0.0, description="duration of the (minimum-jerk) retreat")

    @model_validator(mode="after")
    def _workspace(self) -> SafetyConfig:
        if self.slave_workspace_m is not None and not self.slave_workspace_m[0] < self.slave_workspace_m[1]:
            raise ValueError(f"slave_workspace_m must be (min, max) with min < max, got {self.slave_workspace_m}")
        return self


class TelemetryConfig(Strict):
    enabled: bool = True
    decimation: int = Field(1, ge=1, description="record every Nth control cycle")
    block_rows: int = Field(4096, ge=16, description="rows per written block: a crash loses at most one block")
    format: Literal["csv", "mcap"] = Field(
        "csv", description="telemetry.csv (one row per recorded cycle) or telemetry.mcap (the live view's channels, "
                           "JSON messages, zstd chunks: Foxglove, PlotJuggler and the ROS 2 tools open it)")
    live_rate_hz: float = Field(200.0, gt=0.0, le=10000.0,
                                description="messages per second per channel of `teleop run --live` (every Nth "
                                            "cycle: decimated, not averaged), per second of run time and at "
                                            "most as many per second of the wall clock (a lockstep run)")


class RealtimeConfig(Strict):
    """How the control loop's thread runs on the operating system (``teleop.realtime``), set for
    the run and undone after it. The defaults change nothing."""

    scheduler: Literal["other", "fifo", "rr"] = Field(
        "other", description="the loop thread's scheduling policy: SCHED_OTHER (the default time sharing), "
                             "SCHED_FIFO or SCHED_RR (real-time: runs before every SCHED_OTHER thread)")
    priority: int = Field(0, ge=0, le=99, description="the real-time priority, 1 (lowest) to 99; 0 with scheduler 'other'")
    cpu_affinity: list[int] | None = Field(
        None, min_length=1, description="the CPUs the loop thread may run on (an isolated core, say); null: any")
    lock_memory: bool = Field(False, description="mlockall(MCL_CURRENT | MCL_FUTURE): no page of the process is "
                                                 "swapped out or faulted in lazily during the run")
    freeze_gc: bool = Field(False, description="gc.freeze(): the objects made before the run are never scanned by "
                                               "the cyclic garbage collector (which is paused for the run anyway)")

    @field_validator("cpu_affinity")
    @classmethod
    def _cpus_exist(cls, cpus: list[int] | None) -> list[int] | None:
        if cpus is None:
            return None
        count = os.cpu_count() or 1
        wrong = [cpu for cpu in cpus if not 0 <= cpu < count]
        if wrong:
            raise ValueError(f"CPU {', '.join(map(str, wrong))} does not exist on this machine (CPUs 0 to {count - 1})")
        return cpus

    @model_validator(mode="after")
    def _priority_fits_policy(self) -> RealtimeConfig:
        if self.scheduler == "other" and self.priority != 0:
            raise ValueError(f"priority {self.priority} needs scheduler 'fifo' or 'rr' (SCHED_OTHER has only priority 0)")
        if self.scheduler != "other" and self.priority == 0:
            raise ValueError(f"scheduler {self.scheduler!r} needs a priority from 1 to 99")
        return self


class StudySpec(Strict):
    """``teleop study``: the paired conditions and how a drawing trial is scored (``teleop.study``)."""

    trials: int = Field(10, ge=2, description="trials per condition (one virtual participant per seed)")
    conditions: dict[str, dict[str, Any]] = Field(
        description="condition name -> {dotted.path: value} overrides of this config; exactly 'compensated' and 'baseline'")
    min_break_s: float = Field(0.05, ge=0.0, description="a contact loss during drawing this long is a break point")

    @field_validator("conditions")
    @classmethod
    def _two_conditions(cls, conditions: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
        if set(conditions) != {"compensated", "baseline"}:
            raise ValueError(f"must be exactly 'compensated' and 'baseline' (a paired comparison), got {sorted(conditions)}")
        return conditions


class BackendSection(BaseModel):
    """``backend: NAME`` plus that backend's own keys, checked in the second pass.

    A device on a CAN bus may carry ``simulated:``, the in-process simulated device it stands for
    (a section of its own, with the same interface). On a virtual bus a simulated firmware node
    runs that device behind the bus; ``teleop run --backend sim`` runs it instead of the bus device;
    on a real bus it is not used otherwise.
    """

    model_config = ConfigDict(extra="allow", allow_inf_nan=False)
    backend: str
    simulated: BackendSection | None = None

    def params(self) -> dict[str, Any]:
        return dict(self.model_extra or {})


class RunConfig(Strict):
    name: str
    paper_scenario: Literal["sim_mva", "sim_stc", "exp_mva", "exp_stc"] | None = None
    duration_s: float = Field(gt=0.0)
    seed: int = Field(0, ge=0, le=2**32 - 1, description="the random generators' seed (numpy takes 0 to 2^32 - 1)")
    clock: Literal["lockstep", "wall"] = "lockstep"
    world: BackendSection | None = None
    #: CAN buses the devices share, by name (a device's ``bus:`` names one, or holds its own)
    buses: dict[str, BusConfig] = Field(default_factory=dict)
    devices: dict[str, BackendSection]
    controller: ControllerConfig
    safety: SafetyConfig = Field(default_factory=SafetyConfig)
    telemetry: TelemetryConfig = Field(default_factory=TelemetryConfig)
    #: real-time scheduling, CPU affinity, locked memory for the run (wall clock: a deployment's)
    realtime: RealtimeConfig = Field(default_factory=RealtimeConfig)
    #: injected faults, for testing the safety layer on simulated devices (drivers.faults)
    faults: list[FaultSpec] = Field(default_factory=list)
    #: the user study's conditions and scoring (``teleop study``)
    study: StudySpec | None = None
