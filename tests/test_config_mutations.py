"""Any damage to a shipped configuration ends in exit 0, 2 or 3 of `validate` and `run`, never in
a traceback or a run-time failure: what the checks let through must run (hypothesis).

A damaged file is one shipped config (or a fault config with its base beside it) with one value
replaced by an out-of-range, non-finite, wrong-typed or missing one, a key misspelt, or the whole
file replaced by random bytes. A file that validates is then run for a few cycles.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Any

import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from teleop.cli import main

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = sorted(p.relative_to(ROOT / "configs") for p in (ROOT / "configs").rglob("*.yaml"))
NUMBERS = [-1, 0, -0.0, 1e-300, -1e300, 1e300, 1e30, 1e9, 1e-9, math.inf, -math.inf, math.nan]
OTHERS = ["abc", "", True, False, None, [], {}, [1, 2, 3], {"x": 1}]


def leaf_paths(node: Any, path: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    paths = [path] if path else []
    if isinstance(node, dict):
        for key, value in node.items():
            paths += leaf_paths(value, (*path, key))
    elif isinstance(node, list):
        for i, value in enumerate(node):
            paths += leaf_paths(value, (*path, i))
    return paths


def mutate(raw: dict[str, Any], path: tuple[Any, ...], how: str, value: Any) -> None:
    node: Any = raw
    for key in path[:-1]:
        node = node[key]
    key = path[-1]
    if how == "delete":
        del node[key]
    elif how == "misspell" and isinstance(node, dict):
        node[f"{key}_"] = node.pop(key)
    else:
        node[key] = value


@st.composite
def damaged_configs(draw: st.DrawFn) -> tuple[Path, bytes | dict[str, Any], str]:
    name = draw(st.sampled_from(CONFIGS))
    if draw(st.integers(0, 19)) == 0:
        return name, draw(st.binary(min_size=1, max_size=300)), "random bytes"
    raw = yaml.safe_load((ROOT / "configs" / name).read_text())
    path = draw(st.sampled_from(leaf_paths(raw)))
    how = draw(st.sampled_from(["value", "value", "value", "delete", "misspell"]))
    old: Any = raw
    for key in path:
        old = old[key]
    numeric = isinstance(old, (int, float)) and not isinstance(old, bool)
    pool = NUMBERS + ([old * 1000, old / 1000, -old] if numeric else []) + OTHERS
    value = draw(st.sampled_from(pool))
    mutate(raw, path, how, value)
    return name, raw, f"{how} {'.'.join(map(str, path))} -> {value!r}"


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                   HealthCheck.too_slow])
@given(damaged_configs())
def test_a_damaged_config_is_refused_or_runs_never_a_traceback(tmp_path_factory, capsys, damaged):
    name, content, what = damaged
    tmp = tmp_path_factory.mktemp("mutated")
    shutil.copytree(ROOT / "configs", tmp / "configs")
    config = tmp / "configs" / name
    if isinstance(content, bytes):
        config.write_bytes(content)
    else:
        config.write_text(yaml.safe_dump(content, sort_keys=False))
    # the hardware examples open real buses when run, the rig's config a rig's address: run their
    # simulated devices instead
    backend = ["--backend", "sim"] if "hardware" in name.name or name.name.startswith("rig_") else []
    code = main(["validate", str(config), *backend])
    err = capsys.readouterr().err
    assert code in (0, 2), (what, code, err)
    if code == 0:
        code = main(["run", str(config), "--out", str(tmp / "run"), "--no-progress", "--no-plots",
                     "--set", "duration_s=0.02", *backend])
        err = capsys.readouterr().err
        assert code in (0, 2, 3), (what, code, err)
    assert "Traceback" not in err, (what, err)
    if code == 2:
        assert err.strip(), what  # a refusal says why
