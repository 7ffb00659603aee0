"""Telemetry kept in memory (teleop.telemetry.MemoryTelemetryWriter, a sweep's point) against the
same rows in a CSV file: the file reads back every double exactly, both give the same blocks
(cut by rows, teleop.analysis.row_blocks), and so the same metrics to the last bit; a run with
keep_telemetry=False writes no telemetry and has the metrics of one that does; a run too long to
keep in memory falls back to its file; a sweep point with a telemetry directory keeps it."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from teleop import analysis, cli
from teleop.telemetry import MemoryTelemetryWriter, TelemetryWriter
from test_analysis import KF, W_HEART, synthetic_run

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "tests" / "fixtures" / "sweep_base.yaml"
GIVEN = {"heart_frequency_rad_s": W_HEART, "heart_amplitude_m": 0.005, "wall_s": 1.5}


def bits(values: np.ndarray) -> np.ndarray:
    """The doubles as their 64-bit patterns, every NaN as one pattern (a NaN's payload is not data)."""
    values = np.asarray(values, dtype=np.float64)
    return np.where(np.isnan(values), np.nan, values).view(np.int64)


def record(writer: TelemetryWriter, table: dict[str, np.ndarray]) -> TelemetryWriter:
    """Append ``table``'s rows one by one, as the control loop does, and close the writer."""
    for row in np.column_stack([table[name] for name in writer.columns]).tolist():
        writer.append(row)
    writer.close()
    return writer


def both(table: dict[str, np.ndarray], directory: Path, block_rows: int = 4096) -> tuple[Path, MemoryTelemetryWriter]:
    """The same rows in a CSV file and in memory."""
    path = directory / "telemetry.csv"
    record(TelemetryWriter(path, list(table), block_rows), table)
    memory = record(MemoryTelemetryWriter(path.with_name("memory.csv"), list(table), block_rows), table)
    assert isinstance(memory, MemoryTelemetryWriter) and not path.with_name("memory.csv").exists()
    return path, memory


def assert_same_blocks(a: list[dict[str, np.ndarray]], b: list[dict[str, np.ndarray]]) -> None:
    assert [len(block["time_s"]) for block in a] == [len(block["time_s"]) for block in b]
    for x, y in zip(a, b):
        assert list(x) == list(y)
        for name in x:
            assert x[name].flags.c_contiguous and y[name].flags.c_contiguous
            np.testing.assert_array_equal(bits(x[name]), bits(y[name]), err_msg=name)


doubles = hnp.arrays(np.float64, st.integers(1, 300), elements=st.floats(allow_nan=True, allow_infinity=True,
                                                                          allow_subnormal=True, width=64))


@settings(max_examples=100, deadline=None)
@given(values=doubles)
def test_the_csv_reads_back_every_double_it_was_given(tmp_path_factory: pytest.TempPathFactory,
                                                      values: np.ndarray) -> None:
    """Extremes, subnormals, -0.0, infinities and NaN: the file's text is each double exactly (NaN
    as NaN)."""
    n = values.size
    table = {"time_s": np.arange(n, dtype=np.float64), "value": values, "negated": -values}
    path, memory = both(table, tmp_path_factory.mktemp("roundtrip"))
    read = analysis.load_telemetry(path)
    for name in table:
        np.testing.assert_array_equal(bits(read[name]), bits(table[name]), err_msg=name)
        np.testing.assert_array_equal(bits(memory.table()[name]), bits(table[name]), err_msg=name)
    numbers = ~np.isnan(values)  # a NaN is missing data: its sign and payload are not kept, nor read
    assert memory.rows_written == n and np.signbit(read["value"])[numbers].tolist() == np.signbit(values)[numbers].tolist()


@settings(max_examples=60, deadline=None)
@given(n=st.integers(0, 3000), writer_rows=st.integers(1, 700), block_bytes=st.integers(8, 1 << 15),
       first_row=st.integers(0, 3100), n_rows=st.one_of(st.none(), st.integers(0, 3100)),
       some=st.booleans())
def test_memory_gives_the_files_blocks_whatever_the_sizes(tmp_path_factory: pytest.TempPathFactory, n: int,
                                                          writer_rows: int, block_bytes: int, first_row: int,
                                                          n_rows: int | None, some: bool) -> None:
    """Any writer block size, any block size of the reader, any window of rows and of columns."""
    rng = np.random.default_rng(n)
    table = {"time_s": np.arange(n) * 1e-4, "contact": rng.integers(0, 2, n).astype(float),
             "hand_force_x_n": rng.normal(0, 1, n), "slave_position_x_m": rng.normal(0, 1e-3, n) ** 3}
    path, memory = both(table, tmp_path_factory.mktemp("blocks"), writer_rows)
    columns = ["time_s", "hand_force_x_n"] if some else None
    original = analysis.loading.BLOCK_BYTES
    try:
        analysis.loading.BLOCK_BYTES = block_bytes
        from_file = list(analysis.telemetry_blocks(path, columns, n_rows=n_rows, first_row=first_row))
        in_memory = list(memory.blocks(columns, n_rows, first_row))
    finally:
        analysis.loading.BLOCK_BYTES = original
    assert_same_blocks(from_file, in_memory)
    rows = analysis.block_rows(len(table), block_bytes)
    stop = n if n_rows is None else min(n, n_rows)
    expected = max(0, stop - first_row)
    assert sum(len(block["time_s"]) for block in in_memory) == expected
    assert all(len(block["time_s"]) == rows for block in in_memory[:-1])  # cut by rows, from the first row read
    if expected:
        np.testing.assert_array_equal(np.concatenate([b["time_s"] for b in in_memory]), table["time_s"][first_row:stop])


@settings(max_examples=100, deadline=None)
@given(sizes=st.lists(st.integers(0, 50), max_size=30), rows=st.integers(1, 60))
def test_row_blocks_are_the_same_however_the_rows_come(sizes: list[int], rows: int) -> None:
    total = sum(sizes)
    values = np.arange(total, dtype=np.float64) * 0.1
    strided = np.column_stack([values, -values])  # column views of row-major blocks: strided
    parts, at = [], 0
    for size in sizes:
        parts.append((size, {"a": strided[at:at + size, 0], "b": strided[at:at + size, 1]}))
        at += size
    blocks = list(analysis.row_blocks(parts, rows))
    whole = list(analysis.row_blocks([(total, {"a": values, "b": -values})], rows))
    assert [len(b["a"]) for b in blocks] == [len(b["a"]) for b in whole] == (
        [rows] * (total // rows) + ([total % rows] if total % rows else []))
    for x, y in zip(blocks, whole):
        assert x["a"].flags.c_contiguous and x["b"].flags.c_contiguous
        np.testing.assert_array_equal(x["a"], y["a"])
        np.testing.assert_array_equal(x["b"], y["b"])


@pytest.mark.parametrize("block_bytes", [1 << 24, 1 << 16, 3000])
def test_the_metrics_of_memory_are_the_files_to_the_last_bit(tmp_path: Path, block_bytes: int,
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """The synthetic run (a firm contact and shorter contacts around it): one block, and many
    (the operator's force over first to last contact is then a second pass over the blocks)."""
    table = synthetic_run(n_seconds=20.0)
    path, memory = both(table, tmp_path)
    monkeypatch.setattr(analysis.loading, "BLOCK_BYTES", block_bytes)
    from_file = analysis.metrics_of_file(path, KF, **GIVEN)
    in_memory = analysis.metrics_of_blocks(memory.columns, memory.blocks, KF, **GIVEN)
    assert from_file["contact_episodes"] >= 2 and math.isfinite(from_file["fh_heart_amplitude_n"])
    assert list(from_file) == list(in_memory)
    for key, value in from_file.items():
        assert struct.pack("d", value) == struct.pack("d", in_memory[key]) or (
            math.isnan(value) and math.isnan(in_memory[key])), key
    truncated = analysis.metrics_of_blocks(memory.columns, memory.blocks, KF, n_rows=12345, **GIVEN)
    assert truncated == analysis.metrics_of_file(path, KF, n_rows=12345, **GIVEN)
    assert truncated["cycles"] == 12345
    with pytest.raises(ValueError, match="time_s"):
        analysis.metrics_of_blocks(["cycle"], memory.blocks, KF)


def test_a_memory_writer_has_no_thread_and_refuses_a_row_of_the_wrong_width(tmp_path: Path) -> None:
    import threading

    before = {t.name for t in threading.enumerate()}
    memory = MemoryTelemetryWriter(tmp_path / "telemetry.csv", ["time_s", "x"], block_rows=3)
    assert "telemetry-writer" not in {t.name for t in threading.enumerate()} - before
    with pytest.raises(ValueError, match="3 values for 2 columns"):
        memory.append([0.0, 1.0, 2.0])
    for i in range(7):
        memory.append([i * 0.1, float(i)])
    assert memory.rows_written == 6  # two whole blocks handed over; the seventh row at close
    memory.close()
    memory.close()  # twice is safe
    assert memory.rows_written == 7 and memory.table()["x"].tolist() == [float(i) for i in range(7)]
    assert not any(tmp_path.iterdir())


def _run(out: Path, keep_telemetry: bool) -> cli.RunOutcome:
    from teleop.config import load_config

    loaded = load_config(BASE)
    out.mkdir()
    return cli.execute_run(loaded, out, "test", progress=False, plots=False, keep_telemetry=keep_telemetry)


def test_a_run_that_keeps_no_telemetry_writes_none_and_has_the_same_metrics(tmp_path: Path,
                                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    kept = _run(tmp_path / "kept", keep_telemetry=True)
    memory = _run(tmp_path / "memory", keep_telemetry=False)
    assert kept.exit_code == memory.exit_code == cli.EXIT_OK
    assert (tmp_path / "kept" / "telemetry.csv").exists() and not (tmp_path / "memory" / "telemetry.csv").exists()
    assert kept.metrics is not None and memory.metrics is not None
    numbers = {k for k, v in kept.metrics.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    assert {"cycles", "master_tracking_mae_m", "max_fe_n"} <= numbers
    for key in numbers - {"wall_s"}:
        a, b = kept.metrics[key], memory.metrics[key]
        assert a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b)), key
    assert memory.metrics["cycles"] == 5000 and memory.metrics["telemetry_rows"] == 5000
    # a run whose telemetry would not fit the memory allowed records to its file, as kept
    monkeypatch.setattr(cli, "MEMORY_TELEMETRY_BYTES", 1000)
    fallback = _run(tmp_path / "fallback", keep_telemetry=False)
    assert fallback.exit_code == cli.EXIT_OK and (tmp_path / "fallback" / "telemetry.csv").exists()
    assert fallback.metrics is not None and fallback.metrics["master_tracking_mae_m"] == kept.metrics["master_tracking_mae_m"]


def test_a_sweep_point_keeps_its_telemetry_directory_only_when_asked(tmp_path: Path) -> None:
    """run_point with a telemetry directory (--keep-telemetry) leaves the run's directory there,
    its CSV whole; without one, nothing is left; the metrics are the same."""
    from teleop.config import load_config
    from teleop.sweep.point import run_point
    from teleop.sweep.spec import point_identity

    loaded = load_config(BASE)
    point_id = point_identity(loaded, loaded.run.seed)
    kept = run_point(loaded.raw, point_id, str(tmp_path / "telemetry" / point_id))
    scratch = run_point(loaded.raw, point_id, None)
    assert kept["status"] == scratch["status"] == "ok"
    assert {k: v for k, v in kept.items() if k not in ("wall_s", "loop_wall_s")} == {
        k: v for k, v in scratch.items() if k not in ("wall_s", "loop_wall_s")}
    table = analysis.load_telemetry(tmp_path / "telemetry" / point_id / "telemetry.csv")
    assert table["cycle"].size == kept["cycles"] == 5000
    assert (tmp_path / "telemetry" / point_id / "metrics.json").exists()
