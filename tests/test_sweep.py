"""teleop sweep without a cluster: the sweep file and its points, the results table, the analytic
figures and the maps. (tests/test_sweep_dask.py runs sweeps on Dask.)"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from teleop.cli import main
from teleop.config import load_config
from teleop.stability import pid_pole_radius
from teleop.sweep import maps
from teleop.sweep.spec import load_sweep, plan_points, point_identity
from teleop.sweep.table import ResultsTable

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "tests" / "fixtures" / "sweep_base.yaml"
PHANTOM = ((1.0, 5.716, 9.201e4), (3.329e-6, 0.001226, 1.536, 0.0, 0.0))


def write_sweep(tmp_path: Path, **spec: object) -> Path:
    path = tmp_path / "sweep.yaml"
    path.write_text(yaml.safe_dump({"base": str(BASE), **spec}, sort_keys=False))
    return path


@pytest.mark.parametrize("spec, field, rule", [
    ({"grid": {"world.heart.no_such_key": [1.0]}}, "grid.world.heart.no_such_key", "no configuration has this dotted path"),
    ({"grid": {"controller.force_scale": ["strong"]}}, "grid.controller.force_scale", "'strong': Input should be a valid number"),
    ({"grid": {}}, "grid", "is empty"),
    ({"grid": {"controller.force_scale": []}}, "grid", "controller.force_scale has no values"),
    ({"grid": {"controller.force_scale": [0.5]}, "colour": "red"}, "colour", "unknown key"),
    ({"random": {"n": 3, "ranges": {"controller.force_scale": {"low": 1.0, "high": 0.5}}}}, "random.ranges", "must be below"),
    ({"set": {"controller.nope": 1}, "grid": {"controller.force_scale": [0.5]}}, "set.controller.nope", "dotted path"),
    ({"grid": {"controller.force_scale": [0.5]}, "random": {"n": 2, "ranges": {"seed": {"low": 0, "high": 1}}}},
     "<root>", "exactly one design"),
])
def test_a_bad_sweep_file_is_one_message_naming_the_file_and_field(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], spec: dict, field: str, rule: str) -> None:
    path = write_sweep(tmp_path, **spec)
    assert main(["sweep", str(path), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"{path} is invalid" in err and field in err and rule in err, err
    assert "Traceback" not in err
    assert not (tmp_path / "out").exists()  # nothing ran, nothing was written


def test_a_malformed_scheduler_address_is_one_message_naming_the_option(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_sweep(tmp_path, grid={"controller.force_scale": [0.63]})
    assert main(["sweep", str(path), "--out", str(tmp_path / "out"), "--no-progress",
                 "--scheduler", "not-an-address"]) == 2
    err = capsys.readouterr().err
    assert "--scheduler 'not-an-address': no Dask scheduler there" in err and "Traceback" not in err, err


def test_a_grid_is_every_combination_with_every_seed_and_identities_tell_them_apart(tmp_path: Path) -> None:
    path = write_sweep(tmp_path, grid={"controller.force_scale": [0.5, 0.63], "world.heart.amplitude_m": [0.004, 0.005,
                                                                                                         0.006]},
                       seeds=2)
    sweep = load_sweep(path)
    points = plan_points(sweep)
    assert sweep.seeds == (1, 2)  # the base's seed and the next
    assert len(points) == 2 * 3 * 2 and all(p.refused is None for p in points)
    assert len({p.point_id for p in points}) == len(points)
    first = points[0]
    assert first.values == {"controller.force_scale": 0.5, "world.heart.amplitude_m": 0.004} and first.seed == 1
    # the identity is the resolved configuration's and seed's: the same as `teleop run --set ... --seed`
    plain = load_config(BASE, ["controller.force_scale=0.5", "world.heart.amplitude_m=0.004", "seed=1"])
    assert point_identity(plain, 1) == first.point_id
    assert plan_points(load_sweep(path))[0].point_id == first.point_id  # stable across loads


def test_a_random_design_is_reproducible_from_its_seed_and_stays_in_its_ranges(tmp_path: Path) -> None:
    ranges = {"controller.force_scale": {"low": 0.4, "high": 0.9},
              "world.noise.variance_n2": {"low": 1e-4, "high": 1e-2, "log": True}}
    a = load_sweep(write_sweep(tmp_path, random={"n": 40, "seed": 3, "ranges": ranges}))
    b = load_sweep(write_sweep(tmp_path, random={"n": 40, "seed": 3, "ranges": ranges}))
    c = load_sweep(write_sweep(tmp_path, random={"n": 40, "seed": 4, "ranges": ranges}))
    assert a.designs == b.designs and a.designs != c.designs
    scale = np.array([d["controller.force_scale"] for d in a.designs])
    noise = np.array([d["world.noise.variance_n2"] for d in a.designs])
    assert scale.min() >= 0.4 and scale.max() <= 0.9
    assert noise.min() >= 1e-4 and noise.max() <= 1e-2
    # log-uniform: as many points per decade
    assert abs(int((noise < 1e-3).sum()) - 20) <= 8


def test_a_point_the_checks_refuse_is_planned_as_refused_with_their_message(tmp_path: Path) -> None:
    points = plan_points(load_sweep(write_sweep(tmp_path, grid={"controller.rate_hz": [5000, 10000]})))
    refused, runs = points
    assert refused.refused is not None and "makes the master loop unstable" in refused.refused
    assert runs.refused is None
    assert refused.analytic[maps.RADIUS] > 1.0 > runs.analytic[maps.RADIUS]


def test_the_analytic_figures_are_the_stability_check_and_the_linear_hfcs_prediction() -> None:
    raw = yaml.safe_load((ROOT / "configs" / "sim_mva.yaml").read_text())
    figures = maps.analytic(raw)
    assert figures[maps.RADIUS] == pytest.approx(pid_pole_radius(*PHANTOM, 125, 9.21, 0.0103, 10000), rel=1e-12)
    assert figures[maps.RADIUS] < 1.0
    s = 7.5j  # Table 3: Z_e (0.25 kg, 4.5 Ns/m, 200 N/m); Z_s2 from k 10 N/m, wn 50 rad/s, zeta 0.7
    m_s2 = 10 / 50**2
    z_e, z_s2 = 0.25 * s**2 + 4.5 * s + 200, m_s2 * s**2 + 2 * 0.7 * math.sqrt(m_s2 * 10) * s + 10
    assert figures[maps.PREDICTED_HFCS] == pytest.approx(abs(z_e / (z_s2 + z_e)), rel=1e-12)


rows = st.lists(st.fixed_dictionaries(
    {"point_id": st.uuids().map(str), "seed": st.integers(0, 2**32 - 1),
     "status": st.sampled_from(["ok", "refused", "failed", "safety"]), "message": st.text(max_size=20)},
    optional={"hfcs_ratio": st.floats(allow_nan=True), "cycles": st.integers(0, 10**9),
              "controller.force_scale": st.floats(0.1, 1.0)}), min_size=1, max_size=6)


@settings(max_examples=50, deadline=None)
@given(batches=st.lists(rows, min_size=1, max_size=4))
def test_the_table_keeps_every_row_appended_whatever_columns_each_has(tmp_path_factory: pytest.TempPathFactory,
                                                                      batches: list[list[dict]]) -> None:
    directory = tmp_path_factory.mktemp("table")
    table = ResultsTable(directory)
    for batch in batches:
        table.append(batch)
    expected = [row for batch in batches for row in batch]
    read = ResultsTable(directory).frame  # what is on disk, as a resumed sweep reads it
    assert read.height == len(expected)
    assert read["point_id"].to_list() == [row["point_id"] for row in expected]
    for name in ("hfcs_ratio", "cycles"):
        if name in read.columns:
            got = read[name].to_list()
            for row, value in zip(expected, got):
                want = row.get(name)
                assert (value is None and want is None) or value == want or (
                    isinstance(want, float) and math.isnan(want) and math.isnan(value))
    assert not list(directory.glob(".*.tmp"))  # every write replaced the table whole


def test_maps_and_the_markdown_aggregate_seeds_and_mark_refused_points(tmp_path: Path) -> None:
    frame = pl.DataFrame({
        "a": [1.0, 1.0, 2.0, 2.0, 1.0, 1.0, 2.0, 2.0], "b": [10.0] * 4 + [20.0] * 4,
        "seed": [1, 2] * 4, "status": ["ok", "ok", "ok", "safety", "refused", "refused", "ok", "ok"],
        "hfcs_ratio": [0.9, 1.1, 0.5, 7.0, None, None, 0.8, 0.8],
        "point_id": [str(i) for i in range(8)],
    })
    [entry] = [p for p in maps.aggregate(frame, ["a", "b"], "hfcs_ratio") if p["a"] == 1.0 and p["b"] == 10.0]
    assert entry["mean"] == pytest.approx(1.0) and entry["std"] == pytest.approx(np.std([0.9, 1.1], ddof=1))
    [safety] = [p for p in maps.aggregate(frame, ["a", "b"], "hfcs_ratio") if p["a"] == 2.0 and p["b"] == 10.0]
    assert safety["values"] == [0.5]  # only ok runs are averaged
    images = maps.write_maps(frame, ["a", "b"], ["hfcs_ratio"], tmp_path)
    assert images == [tmp_path / "map_hfcs_ratio.png"] and images[0].stat().st_size > 10_000
    text = maps.markdown(frame, ["a", "b"], ["hfcs_ratio"], title="t", bands={"hfcs_ratio": (0.85, 1.10)}, images=images)
    assert "| b \\ a | 1 | 2 |" in text and "| 20 | refused | 0.8 ± 0 |" in text and "| 10 | 1 ± 0.14 | 0.5 |" in text
    assert "held in 2 of 8 runs" in text and "| 1 | 4 | 50 % |" in text  # the ok runs at 0.9 and 1.1; 0.5 and 0.8 are out, 7.0 was no ok run
