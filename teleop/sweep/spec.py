"""The sweep file and its points, every one validated before anything runs.

A sweep file (YAML) says::

    base: ../configs/sim_mva.yaml        # relative to the sweep file
    backend: sim                         # optional: every device on its simulated: backend (--backend sim)
    set: {duration_s: 20}                # fixed overrides, dotted paths as --set
    grid:                                # every combination of the listed values ...
      world.heart.frequency_rad_s: [6.28, 9.42, 12.57]
      world.tissue.stiffness_n_per_m: [100, 200, 400]
    # random: {n: 200, seed: 7, ranges: {controller.force_scale: {low: 0.3, high: 1.0, log: false}}}
    seeds: 3                             # replicates: the base's seed and the next ones (or a list)
    maps: [hfcs_ratio, force_mae_n]      # the metrics mapped (these two by default)
    bands: {hfcs_ratio: [0.85, 1.10]}    # optional acceptance bands [low, high] (null: unbounded)

A point is the base with ``set``, the point's values and its seed; it is identified by the hash of
its fully resolved configuration (every section's validated model, as JSON with sorted keys) and
its seed, so that a resumed or changed sweep runs only the points not yet in the table.

What is wrong with the sweep itself is a ``ConfigError`` naming the sweep file and its field (exit
2, before anything runs): an unknown key, an empty grid, a dotted path no configuration has, a value
of the wrong type. What the configuration's checks refuse for one point (an unstable rate, an
overloaded bus, a value out of its range) refuses that point alone: it is recorded, not run.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field, ValidationError, field_validator, model_validator

from teleop.config import ConfigError, ConfigIssue, LoadedConfig, apply_overrides, as_simulation, load_config
from teleop.config.issues import issues_from
from teleop.config.loading import _extend, read_yaml  # the same resolution `teleop run` applies
from teleop.config.schema import Strict

#: the metrics mapped when the sweep file names none
DEFAULT_MAPS = ("hfcs_ratio", "force_mae_n")
#: what the loader says of a key no model has, and of a value of the wrong type: the sweep's own
#: mistakes (every point would have them), as opposed to a point a rule refuses
_STRUCTURAL = ("unknown key", "Input should be a valid", "required field is missing")
SEED_RANGE = (0, 2**32 - 1)


class RangeSpec(Strict):
    low: float
    high: float
    log: bool = Field(False, description="log-uniform: uniform in log(value); low must be > 0")

    @model_validator(mode="after")
    def _ordered(self) -> RangeSpec:
        if not self.low < self.high:
            raise ValueError(f"low {self.low} must be below high {self.high}")
        if self.log and self.low <= 0.0:
            raise ValueError(f"a log-uniform range needs low > 0, got {self.low}")
        return self


class RandomSpec(Strict):
    n: int = Field(ge=1, le=1_000_000, description="points drawn")
    seed: int = Field(0, ge=SEED_RANGE[0], le=SEED_RANGE[1], description="the design's own generator seed")
    ranges: dict[str, RangeSpec] = Field(min_length=1)


class SweepFile(Strict):
    base: str = Field(min_length=1, description="the run configuration, relative to the sweep file")
    backend: str | None = Field(None, pattern="^sim$", description="sim: every device on its simulated: backend")
    set: dict[str, Any] = Field(default_factory=dict, description="dotted path -> value, applied to every point")
    grid: dict[str, list[Any]] | None = None
    random: RandomSpec | None = None
    seeds: int | list[int] = Field(1, description="replicates per point: a count, or the seeds themselves")
    maps: list[str] = Field(default_factory=lambda: list(DEFAULT_MAPS), min_length=1)
    bands: dict[str, tuple[float | None, float | None]] = Field(default_factory=dict)

    @field_validator("grid")
    @classmethod
    def _grid_not_empty(cls, grid: dict[str, list[Any]] | None) -> dict[str, list[Any]] | None:
        if grid is None:
            return None
        if not grid:
            raise ValueError("is empty: name at least one dotted path and its values")
        empty = [path for path, values in grid.items() if not values]
        if empty:
            raise ValueError(f"{empty[0]} has no values: a grid axis needs at least one")
        return grid

    @field_validator("seeds")
    @classmethod
    def _seeds(cls, seeds: int | list[int]) -> int | list[int]:
        if isinstance(seeds, int) and seeds < 1:
            raise ValueError(f"{seeds}: at least 1 replicate per point")
        if isinstance(seeds, list):
            if not seeds:
                raise ValueError("is an empty list: name at least one seed")
            if len(set(seeds)) != len(seeds):
                raise ValueError("lists a seed twice")
            wrong = [s for s in seeds if not SEED_RANGE[0] <= s <= SEED_RANGE[1]]
            if wrong:
                raise ValueError(f"{wrong[0]} is outside {SEED_RANGE[0]}..{SEED_RANGE[1]}")
        return seeds

    @model_validator(mode="after")
    def _one_design(self) -> SweepFile:
        if (self.grid is None) == (self.random is None):
            raise ValueError("give exactly one design: grid: or random:")
        varied = list(self.grid or {}) + list(self.random.ranges if self.random else {})
        if "seed" in varied or "seed" in self.set:
            raise ValueError("seed is not a parameter: seeds: sets the replicates")
        return self


@dataclass(frozen=True)
class Sweep:
    path: Path
    spec: SweepFile
    base: Path
    #: the varied dotted paths, in the file's order
    parameters: tuple[str, ...]
    #: each point's values, by parameter
    designs: tuple[dict[str, Any], ...]
    #: the seeds every point is run with
    seeds: tuple[int, ...]
    #: the base configuration's mapping, its ``extends:`` merged in (read once)
    base_raw: dict[str, Any] = field(default_factory=dict)

    @property
    def design(self) -> str:
        return "grid" if self.spec.grid is not None else "random"

    def field_of(self, path: str) -> str:
        """The sweep file's field that sets a dotted configuration path."""
        if path in self.spec.set:
            return f"set.{path}"
        return f"grid.{path}" if self.spec.grid is not None else f"random.ranges.{path}"


@dataclass(frozen=True)
class Point:
    """One point and seed: its values, its resolved configuration (what a worker runs), its identity."""

    values: dict[str, Any]
    seed: int
    point_id: str
    raw: dict[str, Any]
    #: why the configuration's checks refuse it (None: it runs)
    refused: str | None = None
    #: analytic figures of the point (``teleop.sweep.maps.analytic``), for the maps
    analytic: dict[str, float] = field(default_factory=dict)


def load_sweep(path: Path) -> Sweep:
    """Read and check a sweep file (its structure; ``plan_points`` checks the points)."""
    source = str(path)
    data = read_yaml(path, "<file>", source)
    if not isinstance(data, dict):
        raise ConfigError([ConfigIssue("<root>", "a sweep file must hold a mapping")], source)
    try:
        spec = SweepFile.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(issues_from(exc), source) from None
    base = path.parent / spec.base
    if not base.is_file():
        raise ConfigError([ConfigIssue("base", f"{base}: no such file (the path is relative to the sweep file)")], source)
    if spec.grid is not None:
        parameters = tuple(spec.grid)
        designs = tuple(dict(zip(parameters, combo)) for combo in itertools.product(*spec.grid.values()))
    else:
        assert spec.random is not None
        parameters = tuple(spec.random.ranges)
        designs = _random_design(spec.random)
    base_raw = _resolved_base(base)
    base_seed = _base_seed(base_raw, base, source)
    seeds = tuple(range(base_seed, base_seed + spec.seeds)) if isinstance(spec.seeds, int) else tuple(spec.seeds)
    if seeds[-1] > SEED_RANGE[1]:
        raise ConfigError([ConfigIssue("seeds", f"the base's seed {base_seed} + {spec.seeds} replicates passes "
                                                f"{SEED_RANGE[1]}: list the seeds instead")], source)
    return Sweep(path, spec, base, parameters, designs, seeds, base_raw)


def _random_design(random: RandomSpec) -> tuple[dict[str, Any], ...]:
    """``n`` points, each parameter drawn in the file's order from the design's own generator."""
    rng = np.random.default_rng(random.seed)
    columns = {}
    for path, r in random.ranges.items():
        if r.log:
            columns[path] = np.exp(rng.uniform(math.log(r.low), math.log(r.high), random.n))
        else:
            columns[path] = rng.uniform(r.low, r.high, random.n)
    return tuple({path: float(columns[path][i]) for path in columns} for i in range(random.n))


def _base_seed(raw: dict[str, Any], base: Path, source: str) -> int:
    seed = raw.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or not SEED_RANGE[0] <= seed <= SEED_RANGE[1]:
        raise ConfigError([ConfigIssue("base", f"{base}: its seed {seed!r} is not a seed; list the seeds in seeds:")], source)
    return seed


def _resolved_base(base: Path) -> dict[str, Any]:
    """The base configuration as ``teleop run`` reads it: the file with its ``extends:`` merged in."""
    raw = read_yaml(base, "<file>", str(base))
    if not isinstance(raw, dict):
        raise ConfigError([ConfigIssue("<root>", "the file must hold a mapping")], str(base))
    return _extend(raw, base.parent, str(base), (base.resolve(),)) if "extends" in raw else raw


def overrides_of(values: dict[str, Any]) -> list[str]:
    """``--set`` overrides for dotted path -> value pairs (JSON is YAML: each value round-trips)."""
    return [f"{path}={json.dumps(value)}" for path, value in values.items()]


def resolved_config(sweep: Sweep, values: dict[str, Any], seed: int) -> dict[str, Any]:
    """The point's configuration mapping, as ``teleop run BASE --set ... --seed SEED`` resolves it."""
    raw = apply_overrides(sweep.base_raw, [*overrides_of(sweep.spec.set), *overrides_of(values),
                                                      f"seed={seed}"])
    return as_simulation(raw) if sweep.spec.backend == "sim" else raw


def point_identity(loaded: LoadedConfig, seed: int) -> str:
    """The hash of a point's fully resolved configuration (every validated section) and its seed."""
    resolved = {
        "run": loaded.run.model_dump(mode="json"),
        "world": loaded.world.model_dump(mode="json") if loaded.world is not None else None,
        "devices": {name: model.model_dump(mode="json") for name, model in loaded.devices.items()},
        "simulated": {name: model.model_dump(mode="json") for name, model in loaded.simulated.items()},
        "seed": seed,
    }
    text = json.dumps(resolved, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def _raw_identity(raw: dict[str, Any], seed: int) -> str:
    """A refused point's identity: its configuration mapping (no model accepts it) and its seed."""
    text = json.dumps({"raw": raw, "seed": seed}, sort_keys=True, separators=(",", ":"), default=str)
    return "refused-" + hashlib.sha256(text.encode()).hexdigest()[:12]


def plan_points(sweep: Sweep) -> list[Point]:
    """Every point and seed, validated: refused points carry their reason; a mistake of the sweep
    file itself is a ``ConfigError`` naming the file and the field."""
    from teleop.sweep.maps import analytic

    points = []
    for values in sweep.designs:
        for seed in sweep.seeds:
            try:
                raw = resolved_config(sweep, values, seed)
            except ConfigError as exc:  # a dotted path into a value that is not a mapping
                _raise_if_structural(sweep, values, exc, every_issue=True)
                raise
            try:
                loaded = load_config(copy.deepcopy(raw))
            except ConfigError as exc:
                _raise_if_structural(sweep, values, exc)
                reason = "; ".join(str(issue) for issue in exc.issues)
                points.append(Point(values, seed, _raw_identity(raw, seed), raw, reason, analytic(raw)))
                continue
            points.append(Point(values, seed, point_identity(loaded, seed), raw, None, analytic(raw)))
    return points


def _raise_if_structural(sweep: Sweep, values: dict[str, Any], exc: ConfigError, every_issue: bool = False) -> None:
    """A key no model has or a value of the wrong type is the sweep file's mistake: say where."""
    structural = [issue for issue in exc.issues if every_issue or issue.message.startswith(_STRUCTURAL)]
    if not structural:
        return
    varied = {**sweep.spec.set, **values}
    problems = []
    for issue in structural:
        path = next((p for p in varied if issue.path == p or issue.path.startswith(p + ".")
                     or p.startswith(issue.path + ".")), None)
        if path is None:  # not a path of the sweep: the base (with set:) is wrong for every point
            problems.append(ConfigIssue("base", f"{sweep.base}: {issue}"))
        elif issue.message.startswith("unknown key"):
            problems.append(ConfigIssue(sweep.field_of(path), f"no configuration has this dotted path ({issue.path}: "
                                                              f"{issue.message})"))
        else:
            problems.append(ConfigIssue(sweep.field_of(path), f"value {varied[path]!r}: {issue.message} (at {issue.path})"))
    raise ConfigError(problems, str(sweep.path))
