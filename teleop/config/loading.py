"""Loading a run configuration: the file (``extends:`` bases merged in), ``--set`` overrides,
``--backend sim``, then validation in two passes.

The first pass validates the file's own structure (``RunConfig``); the second each device and world
section against its backend's ``Config`` model from the registry, so one line (``backend:``) swaps a
simulated device for another backend. Then the checks across sections (``teleop.config.checks``).
Every problem becomes one ``ConfigIssue``; ``ConfigError`` carries them all.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml
from pydantic import BaseModel, ValidationError

from drivers.config import refused_values
from drivers.errors import BackendNotFoundError
from drivers.registry import get_backend
from teleop.config import checks
from drivers.transport import Network, Transport, transports_for
from teleop.config.issues import ConfigError, ConfigIssue, issues_from
from teleop.config.schema import BackendSection, RunConfig

if TYPE_CHECKING:  # python-can and cantools, which a configuration without a bus does not import
    from drivers.can.busload import BusLoad

#: how many ``extends:`` bases may nest
MAX_EXTENDS_DEPTH = 8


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

    @property
    def network(self) -> Network:
        """What the transports see of this configuration (``drivers.transport``)."""
        return network_of(self.run, self.devices, self.simulated)

    @property
    def transport_classes(self) -> list[type[Transport]]:
        """The transports some device of this configuration talks over."""
        return used_transports(self.devices)


def network_of(run: RunConfig, devices: dict[str, BaseModel], simulated: dict[str, BaseModel]) -> Network:
    simulated_backends = {name: s.simulated.backend for name, s in run.devices.items() if s.simulated is not None}
    return Network(run.controller.rate_hz, devices, simulated_backends, simulated, run.buses, run.faults, run.seed)


def used_transports(devices: dict[str, BaseModel]) -> list[type[Transport]]:
    return transports_for(list(devices.values()))


def apply_overrides(raw: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``dotted.path=value`` overrides (values parsed as YAML) to a copy of ``raw``."""
    out = copy.deepcopy(raw)
    for item in overrides:
        path, sep, text = item.partition("=")
        keys = path.split(".")
        if not sep or not all(keys):
            raise ConfigError([ConfigIssue(item, "an override must look like dotted.path=value")], "--set")
        node: Any = out
        for key in keys[:-1]:
            if not isinstance(node, dict):
                raise ConfigError([ConfigIssue(path, f"{key!r} is inside a value that is not a mapping")], "--set")
            node = node.setdefault(key, {})
        if not isinstance(node, dict):
            raise ConfigError([ConfigIssue(path, "the parent of this key is not a mapping")], "--set")
        try:
            node[keys[-1]] = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise ConfigError([ConfigIssue(path, f"the value {text!r} is not valid YAML ({_yaml_problem(exc)})")],
                              "--set") from None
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
        raw = read_yaml(Path(source), "<file>", name)
    if not isinstance(raw, dict):
        raise ConfigError([ConfigIssue("<root>", "the file must hold a mapping")], name)
    if "extends" in raw:
        chain = (Path(source).resolve(),) if not isinstance(source, dict) else ()
        raw = _extend(raw, Path(source).parent if not isinstance(source, dict) else Path.cwd(), name, chain)
    raw = apply_overrides(raw, overrides or [])
    if simulate:
        raw = as_simulation(raw)
    try:
        run = RunConfig.model_validate(raw)
    except ValidationError as exc:
        raise ConfigError(issues_from(exc), name) from None

    issues = [ConfigIssue(path, rule) for path, rule in refused_values(raw, run, "")]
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
            issues += checks.check_simulated(dev_name, section)
    issues += checks.check_roles(run)
    network, transports = network_of(run, devices, simulated), used_transports(devices)
    issues += checks.check_transports(network, transports)
    issues += checks.check_clock(run, network, transports)
    issues += checks.check_faults(run, network, transports)
    issues += checks.check_timing(run, world)
    loads: dict[str, BusLoad] = {}
    warnings: list[str] = []
    if not issues:
        from teleop.stability import check_rates  # late import: stability imports this package

        issues += check_rates(run, world, devices, simulated)
        issues += checks.check_retreat(run, world)
        loads = checks.transport_loads(network, transports)
        issues += checks.check_bus_loads(loads, set(run.buses), warnings)
    if issues:
        raise ConfigError(issues, name, loads)
    return LoadedConfig(run, world, devices, raw, simulated, loads, tuple(warnings))


def read_yaml(path: Path, field_path: str, source: str) -> Any:
    """The YAML document in ``path``, or a ``ConfigError`` at ``field_path`` saying why it cannot be read."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ConfigError([ConfigIssue(field_path, f"cannot read {path}: {exc.strerror or exc}")], source) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError([ConfigIssue(field_path, f"{path} is not UTF-8 text (byte 0x{data[exc.start]:02x} at offset "
                                                   f"{exc.start}): a configuration is a YAML text file")], source) from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError([ConfigIssue(field_path, f"{path} is not valid YAML ({_yaml_problem(exc)})")], source) from None
    except RecursionError:
        raise ConfigError([ConfigIssue(field_path, f"{path} nests too deeply to be a configuration")], source) from None


def _yaml_problem(exc: yaml.YAMLError) -> str:
    """PyYAML's complaint on one line: what is wrong and where (line and column, 1-based)."""
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    mark = getattr(exc, "problem_mark", None)
    return f"{problem} at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else problem


def _extend(raw: dict[str, Any], directory: Path, name: str, chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    """``extends: BASE.yaml`` (relative to the file): the base, with this file's keys merged over it.

    Mappings merge key by key, recursively; anything else (a list, a value) replaces the base's.
    ``chain``: the files extended so far, to refuse a cycle by name.
    """
    base_name = raw.get("extends")
    if not isinstance(base_name, str) or not base_name:
        raise ConfigError([ConfigIssue("extends", f"must name one base file, got {base_name!r}")], name)
    base_path = directory / base_name
    if base_path.resolve() in chain:
        cycle = " -> ".join(p.name for p in (*chain, base_path))
        raise ConfigError([ConfigIssue("extends", f"is a cycle: {cycle}; a base must not extend what extends it")], name)
    if len(chain) > MAX_EXTENDS_DEPTH:
        raise ConfigError([ConfigIssue("extends", f"bases nest more than {MAX_EXTENDS_DEPTH} deep")], name)
    base = read_yaml(base_path, "extends", name)
    if not isinstance(base, dict):
        raise ConfigError([ConfigIssue("extends", f"{base_path} must hold a mapping")], name)
    if "extends" in base:
        base = _extend(base, base_path.parent, name, (*chain, base_path.resolve()))
    own = {k: v for k, v in raw.items() if k != "extends"}
    return _merge(base, own)


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for key, value in over.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else copy.deepcopy(value)
    return out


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
            elif "bus" in section or "host" in section:  # a CAN bus, or a network address (a Net F/T box)
                where = "on a bus" if "bus" in section else "on the network"
                issues.append(ConfigIssue(f"devices.{name}", f"is {where} and has no simulated: section, so --backend "
                                                             "sim cannot replace it"))
    if issues:
        raise ConfigError(issues, "--backend sim")
    out.pop("buses", None)
    return out


def _validate_section(path: str, section: BackendSection, issues: list[ConfigIssue]) -> BaseModel | None:
    try:
        spec = get_backend(section.backend)
        model = spec.config_model
    except BackendNotFoundError as exc:
        issues.append(ConfigIssue(f"{path}.backend", str(exc)))
        return None
    params = section.params()
    try:
        parsed = model.model_validate(params)
    except ValidationError as exc:
        issues.extend(issues_from(exc, tuple(path.split("."))))
        return None
    refused = [ConfigIssue(field, rule) for field, rule in refused_values(params, parsed, path)]
    issues.extend(refused)
    return None if refused else parsed
