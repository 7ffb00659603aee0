"""The run configuration: YAML loaded with ``yaml.safe_load``, validated by pydantic.

Two passes. The first validates the file's own structure (``RunConfig``); device and world
sections are ``{backend: NAME, ...}`` there. The second validates each section against its
backend's ``Config`` model from the registry, so one line (``backend:``) swaps a simulated device
for another backend. Every problem becomes one ``ConfigIssue`` with the dotted path of the field
and the rule it broke; ``ConfigError`` carries them all.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from drivers.can.bus import BusConfig
from drivers.can.busload import BusLoad, bus_loads
from drivers.can.link import CanDeviceConfig
from drivers.errors import BackendNotFoundError
from drivers.faults import FaultSpec
from drivers.registry import get_backend
from teleop.impedance import Impedance, derive


#: a bus above this worst-case utilization validates with a warning; above 1.0 it is refused
BUS_LOAD_WARNING = 0.70


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ImpedanceSpec(Strict):
    """Table 1: a reference model by stiffness, natural frequency and damping ratio."""

    stiffness_n_per_m: float = Field(gt=0.0)
    natural_frequency_rad_s: float = Field(gt=0.0)
    damping_ratio: float = Field(gt=0.0, le=5.0)

    def impedance(self) -> Impedance:
        return derive(self.stiffness_n_per_m, self.natural_frequency_rad_s, self.damping_ratio)


class PIDSpec(Strict):
    kp: float = Field(ge=0.0)
    ki: float = Field(ge=0.0)
    kd: float = Field(ge=0.0)
    output_limit: float = Field(gt=0.0, description="effort limit, in the robot's effort unit")
    integral_limit: float | None = Field(None, gt=0.0)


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
    scheme: Literal["switched_impedance", "direct_force_reflection"] = Field(
        "switched_impedance", description="the paper's scheme, or the baseline it is compared with (teleop.force_reflection)")
    force_reflection: ForceReflectionSpec = Field(default_factory=ForceReflectionSpec)
    axis: str = Field("x", pattern="^[xyz]$", description="the axis the heart moves along: switched impedance")
    follow_axes: list[str] = Field(default_factory=list, description="other axes: slave follows master")
    roles: Roles
    master: RoleSpec
    slave: RoleSpec
    contact_detection: ContactDetectionSpec
    ramp: RampSpec | None = None
    tare_sensors: bool = True

    @model_validator(mode="after")
    def _axes(self) -> ControllerConfig:
        if self.axis in self.follow_axes:
            raise ValueError(f"follow_axes must not contain the switched axis {self.axis!r}")
        if self.scheme == "direct_force_reflection" and self.ramp is not None:
            raise ValueError("ramp: the impedance ramp belongs to the switched-impedance scheme; "
                             "remove it for scheme 'direct_force_reflection'")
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
    stuck_window_s: float | None = Field(
        0.05, gt=0.0, description="a force reading bit-identical this long while it must change (slave in contact with "
                                  "the beating heart, master handle moving) is a stuck sensor; null: off")
    stuck_min_speed_m_s: float = Field(0.002, ge=0.0, description="the master handle speed above which its force must change")
    max_force_step_n: float | None = Field(
        1.0, gt=0.0, description="a force reading that jumps more than this from one cycle to the next is a sensor fault "
                                 "(a lost tare, a glitch): the tissue and the hand cannot move that fast; null: off")
    lost_frames_limit: int = Field(3, ge=0, description="more CAN frames lost or repeated than this within lost_frames_window_s is a fault")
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

    model_config = ConfigDict(extra="allow")
    backend: str
    simulated: BackendSection | None = None

    def params(self) -> dict[str, Any]:
        return dict(self.model_extra or {})


class RunConfig(Strict):
    name: str
    paper_scenario: Literal["sim_mva", "sim_stc", "exp_mva", "exp_stc"] | None = None
    duration_s: float = Field(gt=0.0)
    seed: int = 0
    clock: Literal["lockstep", "wall"] = "lockstep"
    world: BackendSection | None = None
    #: CAN buses the devices share, by name (a device's ``bus:`` names one, or holds its own)
    buses: dict[str, BusConfig] = Field(default_factory=dict)
    devices: dict[str, BackendSection]
    controller: ControllerConfig
    safety: SafetyConfig = Field(default_factory=SafetyConfig)
    telemetry: TelemetryConfig = Field(default_factory=TelemetryConfig)
    #: injected faults, for testing the safety layer on simulated devices (drivers.faults)
    faults: list[FaultSpec] = Field(default_factory=list)
    #: the user study's conditions and scoring (``teleop study``)
    study: StudySpec | None = None


@dataclass(frozen=True)
class ConfigIssue:
    path: str
    message: str

    def __str__(self) -> str:
        return f"{self.path}: {self.message}"


class ConfigError(ValueError):
    def __init__(self, issues: list[ConfigIssue], source: str = "configuration",
                 bus_loads: dict[str, BusLoad] | None = None) -> None:
        self.issues = issues
        self.source = source
        #: the bus loads, if they were computed (``teleop bus-load`` prints them for an invalid config too)
        self.bus_loads = bus_loads or {}
        super().__init__(f"{source} is invalid:\n" + "\n".join(f"  {issue}" for issue in issues))


@dataclass(frozen=True)
class LoadedConfig:
    """A validated run configuration, with every backend section parsed by its backend's model."""

    run: RunConfig
    world: BaseModel | None
    devices: dict[str, BaseModel]
    raw: dict[str, Any]  # the resolved mapping (after --set), as saved next to a run's results
    #: each device's ``simulated:`` section, parsed by its backend's model
    simulated: dict[str, BaseModel] = field(default_factory=dict)
    #: worst-case utilization of each CAN bus at the control rate (``drivers.can.busload``)
    bus_loads: dict[str, BusLoad] = field(default_factory=dict)
    #: what is valid but worth a look (a bus loaded above ``BUS_LOAD_WARNING``)
    warnings: tuple[str, ...] = ()

    def on_virtual_bus(self, device: str) -> bool:
        """Whether ``device`` talks over a python-can virtual bus (so a simulated node must answer it)."""
        return is_virtual(bus_of(self.devices[device], self.run.buses))


def _issues_from(exc: ValidationError, prefix: tuple[Any, ...] = ()) -> list[ConfigIssue]:
    issues = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in (*prefix, *err["loc"]))
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown key (not a field of this section)"
        elif err["type"] == "missing":
            msg = "required field is missing"
        issues.append(ConfigIssue(loc or "<root>", msg))
    return issues


def apply_overrides(raw: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``dotted.path=value`` overrides (values parsed as YAML) to a copy of ``raw``."""
    out = copy.deepcopy(raw)
    for item in overrides:
        path, sep, text = item.partition("=")
        if not sep or not path:
            raise ConfigError([ConfigIssue(item, "an override must look like dotted.path=value")], "--set")
        keys = path.split(".")
        node: Any = out
        for key in keys[:-1]:
            if not isinstance(node, dict):
                raise ConfigError([ConfigIssue(path, f"{key!r} is inside a value that is not a mapping")], "--set")
            node = node.setdefault(key, {})
        if not isinstance(node, dict):
            raise ConfigError([ConfigIssue(path, "the parent of this key is not a mapping")], "--set")
        node[keys[-1]] = yaml.safe_load(text)
    return out


def load_config(source: str | Path | dict[str, Any], overrides: list[str] | None = None, *,
                simulate: bool = False) -> LoadedConfig:
    """Read, override and validate a run configuration; raise ``ConfigError`` listing every issue.

    ``simulate``: after the overrides, put every device on its ``simulated:`` backend (``as_simulation``).
    """
    name = str(source) if not isinstance(source, dict) else "configuration"
    if isinstance(source, dict):
        raw = source
    else:
        try:
            raw = yaml.safe_load(Path(source).read_text())
        except (OSError, yaml.YAMLError) as exc:
            raise ConfigError([ConfigIssue("<file>", str(exc))], name) from None
    if not isinstance(raw, dict):
        raise ConfigError([ConfigIssue("<root>", "the file must hold a mapping")], name)
    if "extends" in raw:
        raw = _extend(raw, Path(source).parent if not isinstance(source, dict) else Path.cwd(), name)
    raw = apply_overrides(raw, overrides or [])
    if simulate:
        raw = as_simulation(raw)
    try:
        run = RunConfig.model_validate(raw)
    except ValidationError as exc:
        raise ConfigError(_issues_from(exc), name) from None

    issues: list[ConfigIssue] = []
    world = _validate_section("world", run.world, issues) if run.world else None
    devices, simulated = {}, {}
    for dev_name, section in run.devices.items():
        parsed = _validate_section(f"devices.{dev_name}", section, issues)
        if parsed is not None:
            devices[dev_name] = parsed
        if section.simulated is not None:
            parsed_sim = _validate_section(f"devices.{dev_name}.simulated", section.simulated, issues)
            if parsed_sim is not None:
                simulated[dev_name] = parsed_sim
            issues += _check_simulated(dev_name, section)
    issues += _check_roles(run)
    issues += _check_buses(run, devices)
    issues += _check_faults(run, devices)
    loads: dict[str, BusLoad] = {}
    warnings: list[str] = []
    if not issues:
        from teleop.stability import check_rates  # late import: stability needs the parsed devices

        issues += check_rates(run, world, devices, simulated)
        issues += _check_retreat(run, world)
        loads = _bus_loads(run, devices)
        issues += _check_bus_loads(loads, set(run.buses), warnings)
    if issues:
        raise ConfigError(issues, name, loads)
    return LoadedConfig(run, world, devices, raw, simulated, loads, tuple(warnings))


def _extend(raw: dict[str, Any], directory: Path, name: str, depth: int = 0) -> dict[str, Any]:
    """``extends: BASE.yaml`` (relative to the file): the base, with this file's keys merged over it.

    Mappings merge key by key, recursively; anything else (a list, a value) replaces the base's.
    """
    base_name = raw.get("extends")
    if not isinstance(base_name, str) or depth > 8:
        raise ConfigError([ConfigIssue("extends", "must name one base file (and bases may nest 8 deep at most)")], name)
    base_path = directory / base_name
    try:
        base = yaml.safe_load(base_path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError([ConfigIssue("extends", f"cannot read {base_path}: {exc}")], name) from None
    if not isinstance(base, dict):
        raise ConfigError([ConfigIssue("extends", f"{base_path} must hold a mapping")], name)
    if "extends" in base:
        base = _extend(base, base_path.parent, name, depth + 1)
    own = {k: v for k, v in raw.items() if k != "extends"}
    return _merge(base, own)


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for key, value in over.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else copy.deepcopy(value)
    return out


def bus_of(device_config: BaseModel, buses: dict[str, BusConfig]) -> BusConfig | None:
    """The bus a device is on (its own, or the named one), or None for a device not on a CAN bus."""
    bus = getattr(device_config, "bus", None) if isinstance(device_config, CanDeviceConfig) else None
    if isinstance(bus, str):
        return buses.get(bus)
    return bus


def is_virtual(bus: BusConfig | None) -> bool:
    """A python-can virtual bus: only simulated nodes in this process can answer on it."""
    return bus is not None and bus.interface == "virtual"


def as_simulation(raw: dict[str, Any]) -> dict[str, Any]:
    """``raw`` with every device on its ``simulated:`` backend and no buses (``teleop run --backend sim``).

    Same device parameters, same controller; only the transport goes. A device on a bus without a
    ``simulated:`` section cannot be replaced, and is reported as a ``ConfigError``.
    """
    out = copy.deepcopy(raw)
    issues = []
    devices = out.get("devices")
    if isinstance(devices, dict):
        for name, section in devices.items():
            if not isinstance(section, dict):
                continue
            if isinstance(section.get("simulated"), dict):
                devices[name] = section["simulated"]
            elif "bus" in section:
                issues.append(ConfigIssue(f"devices.{name}", "is on a bus and has no simulated: section, so --backend sim "
                                                             "cannot replace it"))
    if issues:
        raise ConfigError(issues, "--backend sim")
    out.pop("buses", None)
    return out


def _check_simulated(dev_name: str, section: BackendSection) -> list[ConfigIssue]:
    path = f"devices.{dev_name}.simulated"
    assert section.simulated is not None
    if section.simulated.simulated is not None:
        return [ConfigIssue(f"{path}.simulated", "a simulated device stands for itself: no simulated: inside simulated:")]
    try:
        wanted, actual = get_backend(section.backend).interface, get_backend(section.simulated.backend).interface
    except BackendNotFoundError:
        return []  # already reported at .backend
    if wanted != actual:
        return [ConfigIssue(f"{path}.backend", f"is a {actual}; it stands for device {dev_name!r}, a {wanted}")]
    return []


def _check_buses(run: RunConfig, devices: dict[str, BaseModel]) -> list[ConfigIssue]:
    issues = []
    for dev_name, config in devices.items():
        if not isinstance(config, CanDeviceConfig):
            continue
        if isinstance(config.bus, str) and config.bus not in run.buses:
            declared = ", ".join(run.buses) or "none"
            issues.append(ConfigIssue(f"devices.{dev_name}.bus", f"names bus {config.bus!r}, which is not under buses: ({declared})"))
            continue
        bus = bus_of(config, run.buses)
        if is_virtual(bus) and run.devices[dev_name].simulated is None:
            issues.append(ConfigIssue(
                f"devices.{dev_name}", "is on a virtual bus, where only a simulated node can answer it: add a simulated: "
                                       "section (the simulated device the node runs)"))
    return issues


def _check_faults(run: RunConfig, devices: dict[str, BaseModel]) -> list[ConfigIssue]:
    """A fault must name a device that can have it: frame and node faults a device behind a
    simulated node (on a virtual bus), sensor faults a simulated force sensor."""
    issues = []
    for i, fault in enumerate(run.faults):
        path = f"faults.{i}.device"
        section = run.devices.get(fault.device)
        if section is None:
            issues.append(ConfigIssue(path, f"names device {fault.device!r}, which is not under devices: ({', '.join(run.devices)})"))
            continue
        config = devices.get(fault.device)
        bus = bus_of(config, run.buses) if config is not None else None
        on_virtual_bus = is_virtual(bus)
        if fault.scope in ("frame", "node") and not on_virtual_bus:
            issues.append(ConfigIssue(path, f"a {fault.kind!r} fault acts on a simulated CAN node: {fault.device!r} is not "
                                            "on a virtual bus"))
        if fault.scope == "sensor":
            simulated = section.simulated if bus is not None else section
            try:
                interface = get_backend(simulated.backend).interface if simulated is not None else None
            except BackendNotFoundError:
                continue
            if simulated is None or interface != "ForceSensor" or not simulated.backend.startswith("sim."):
                issues.append(ConfigIssue(path, f"a {fault.kind!r} fault acts on a simulated force sensor (sim.*): "
                                                f"{fault.device!r} is not one"))
    return issues


def _check_retreat(run: RunConfig, world: BaseModel | None) -> list[ConfigIssue]:
    """A retreat must outrun the heart: back the slave away by more than the surface can travel
    (known when the world simulates the heart)."""
    travel = getattr(getattr(world, "heart", None), "peak_to_peak_bound_m", None)
    distance = run.safety.retreat_distance_m
    if not run.safety.enabled or travel is None or distance > travel:
        return []
    return [ConfigIssue("safety.retreat_distance_m", f"{distance:g} m does not clear the heart, whose surface travels up to "
                                                     f"{travel:g} m: a retreat must back away farther than that")]


def _bus_loads(run: RunConfig, devices: dict[str, BaseModel]) -> dict[str, BusLoad]:
    on_bus = {name: config for name, config in devices.items() if isinstance(config, CanDeviceConfig)}
    if not on_bus:
        return {}
    used = {config.bus for config in on_bus.values() if isinstance(config.bus, str)}
    return bus_loads(on_bus, {name: bus for name, bus in run.buses.items() if name in used}, run.controller.rate_hz)


def _check_bus_loads(loads: dict[str, BusLoad], declared: set[str], warnings: list[str]) -> list[ConfigIssue]:
    issues = []
    for bus_name, load in loads.items():
        path = f"buses.{bus_name}" if bus_name in declared else f"devices.{bus_name}"  # else a device's own bus
        summary = (f"worst-case utilization {100 * load.utilization:.1f}% ({load.frames_per_s:g} frames/s, "
                   f"{load.bits_per_s / 1e6:.3g} Mbit/s); `teleop bus-load` prints it per frame")
        if load.utilization > 1.0:
            issues.append(ConfigIssue(path, f"is overloaded: {summary}. Lower controller.rate_hz, raise the "
                                                           "bit rates, use CAN FD or spread the devices over more buses"))
        elif load.utilization > BUS_LOAD_WARNING:
            warnings.append(f"{path}: {summary}, above {100 * BUS_LOAD_WARNING:.0f}%: little room for "
                            "retransmissions and other traffic")
    return issues


def _validate_section(path: str, section: BackendSection, issues: list[ConfigIssue]) -> BaseModel | None:
    try:
        spec = get_backend(section.backend)
        model = spec.config_model
    except BackendNotFoundError as exc:
        issues.append(ConfigIssue(f"{path}.backend", str(exc)))
        return None
    try:
        return model.model_validate(section.params())
    except ValidationError as exc:
        issues.extend(_issues_from(exc, tuple(path.split("."))))
        return None


def _check_roles(run: RunConfig) -> list[ConfigIssue]:
    issues = []
    wanted = {
        "master_robot": "Robot",
        "slave_robot": "Robot",
        "master_sensor": "ForceSensor",
        "slave_sensor": "ForceSensor",
        "heart_tracker": "MotionTracker",
    }
    for role, interface in wanted.items():
        device = getattr(run.controller.roles, role)
        if device is None:
            continue
        path = f"controller.roles.{role}"
        if device not in run.devices:
            issues.append(ConfigIssue(path, f"names device {device!r}, which is not under devices: ({', '.join(run.devices)})"))
            continue
        try:
            actual = get_backend(run.devices[device].backend).interface
        except BackendNotFoundError:
            continue  # already reported at devices.<name>.backend
        if actual != interface:
            issues.append(ConfigIssue(path, f"device {device!r} is a {actual}, this role needs a {interface}"))
    return issues
