"""The metrics of a run taken as its telemetry is written (teleop.analysis.RecordedMetrics, handed
every block by the writer's thread) against the metrics read back from the file it wrote
(teleop.analysis.metrics_of_file): the same to the last bit, whatever the writer's and the
reader's block sizes; ``teleop run`` takes them so, without reading its file back, and reads the
file only when not every row reached them."""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teleop import analysis, cli
from teleop.telemetry import TelemetryWriter
from test_analysis import KF, synthetic_run
from test_telemetry_memory import BASE, GIVEN, record

def assert_same_bits(a: dict[str, float | int], b: dict[str, float | int]) -> None:
    assert list(a) == list(b)
    for key, value in a.items():
        assert struct.pack("d", value) == struct.pack("d", b[key]) or (math.isnan(value) and math.isnan(b[key])), key


def recorded_and_read(table: dict[str, np.ndarray], path: Path, writer_rows: int,
                      columns: list[str] | None = None) -> tuple[dict[str, float | int], dict[str, float | int]]:
    """(the metrics taken as the rows were written, those of the file read back)."""
    names = list(table) if columns is None else columns
    recorded = analysis.RecordedMetrics(names, KF, "x", GIVEN["heart_frequency_rad_s"], GIVEN["heart_amplitude_m"])
    record(TelemetryWriter(path, names, writer_rows, recorded.add_rows), table)
    assert recorded.complete(len(table["time_s"]))
    return recorded.finish(path, GIVEN["wall_s"]), analysis.metrics_of_file(path, KF, **GIVEN)


@pytest.mark.parametrize("block_bytes, writer_rows", [(1 << 24, 4096), (1 << 16, 4096), (3000, 7), (1 << 16, 100_000)])
def test_the_recorded_metrics_are_the_files_to_the_last_bit(tmp_path: Path, block_bytes: int, writer_rows: int,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """The synthetic run (a firm contact and shorter contacts around it: the operator's force over
    first to last contact is read again, from the file), in one block and in many."""
    monkeypatch.setattr(analysis.loading, "BLOCK_BYTES", block_bytes)
    recorded, from_file = recorded_and_read(synthetic_run(n_seconds=20.0), tmp_path / "telemetry.csv", writer_rows)
    assert from_file["contact_episodes"] >= 2 and math.isfinite(from_file["fh_heart_amplitude_n"])
    assert_same_bits(recorded, from_file)


@settings(max_examples=40, deadline=None)
@given(n=st.integers(0, 3000), writer_rows=st.integers(1, 700), block_bytes=st.integers(8, 1 << 15),
       contacts=st.integers(0, 6), seed=st.integers(0, 2**32 - 1))
def test_whatever_the_sizes_and_the_contacts(tmp_path_factory: pytest.TempPathFactory, n: int, writer_rows: int,
                                             block_bytes: int, contacts: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    contact = np.zeros(n)
    for start in rng.integers(0, max(n, 1), contacts):
        contact[start:start + int(rng.integers(1, 400))] = 1.0
    table = {"time_s": np.arange(n) * 1e-3, "cycle": np.arange(n, dtype=float), "contact": contact,
             "hand_force_x_n": rng.normal(0, 1, n) + np.sin(np.arange(n) * 0.05),
             "tissue_force_x_n": rng.normal(0, 1, n), "slave_position_x_m": rng.normal(0, 1e-3, n),
             "master_position_x_m": rng.normal(0, 1e-3, n), "heart_position_m": np.cos(np.arange(n) * 0.05)}
    table["hand_force_x_n"][rng.integers(0, max(n, 1), min(n, 3))] = np.nan  # a gap or three
    original = analysis.loading.BLOCK_BYTES
    try:
        analysis.loading.BLOCK_BYTES = block_bytes
        recorded, from_file = recorded_and_read(table, tmp_path_factory.mktemp("sizes") / "telemetry.csv",
                                                writer_rows)
    finally:
        analysis.loading.BLOCK_BYTES = original
    assert_same_bits(recorded, from_file)


def test_the_firm_contacts_spectra_are_taken_when_it_ends(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """While the rows are recorded: finish() then computes none (the synthetic run's firm contact
    ends before the run does), and its metrics are still the file's, bit for bit."""
    from teleop.analysis import streaming

    calls: list[int] = []
    real = streaming.analyze_spectra

    def counted(window: dict[str, np.ndarray], *args: object, **kwargs: object) -> object:
        calls.append(len(window["time_s"]))
        return real(window, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(streaming, "analyze_spectra", counted)
    table = synthetic_run(n_seconds=20.0)
    path = tmp_path / "telemetry.csv"
    recorded = analysis.RecordedMetrics(list(table), KF, "x", GIVEN["heart_frequency_rad_s"], GIVEN["heart_amplitude_m"])
    record(TelemetryWriter(path, list(table), 4096, recorded.add_rows), table)
    assert recorded.complete(len(table["time_s"]))
    taken = len(calls)
    assert taken >= 1  # one per contact run that was the longest so far when it ended
    metrics = recorded.finish(path, GIVEN["wall_s"])
    assert len(calls) == taken
    from_file = analysis.metrics_of_file(path, KF, **GIVEN)
    assert_same_bits(metrics, from_file)
    assert calls[-1] == round(from_file["firm_contact_s"] / (table["time_s"][1] - table["time_s"][0]))


def test_rows_of_another_width_fail_the_recorded_metrics_only(tmp_path: Path) -> None:
    recorded = analysis.RecordedMetrics(["time_s", "x"], KF)
    recorded.add_rows(np.zeros((4, 3)))
    assert recorded.failed
    recorded.add_rows(np.zeros((4, 2)))  # ignored once failed
    assert not recorded.complete(0)
    with pytest.raises(RuntimeError, match="from the file"):
        recorded.finish(tmp_path / "telemetry.csv")
    with pytest.raises(ValueError, match="time_s"):
        analysis.RecordedMetrics(["cycle"], KF)


def _run(out: Path) -> cli.RunOutcome:
    from teleop.config import load_config

    out.mkdir()
    return cli.execute_run(load_config(BASE), out, "test", progress=False, plots=False)


def test_a_run_does_not_read_its_telemetry_back(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """execute_run's metrics are taken as the file is written, and are those `teleop report` reads
    from the file; when the recorded metrics fail, the run reads its file instead."""
    reads: list[Path] = []
    real = analysis.metrics_of_file

    def counted(path: Path, *args: object, **kwargs: object) -> dict[str, float | int]:
        reads.append(Path(path))
        return real(path, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(analysis, "metrics_of_file", counted)
    run = _run(tmp_path / "run")
    assert run.exit_code == cli.EXIT_OK and run.metrics is not None and reads == []
    assert run.metrics["telemetry_rows"] == 5000
    assert cli.main(["report", str(tmp_path / "run"), "--no-plots"]) == cli.EXIT_OK
    assert reads == [tmp_path / "run" / "telemetry.csv"]
    reported = analysis.metrics_from_json(json.loads((tmp_path / "run" / "metrics.json").read_text()))
    numbers = [k for k, v in run.metrics.items() if isinstance(v, (int, float)) and not isinstance(v, bool)]
    assert {"cycles", "master_tracking_mae_m", "max_fe_n", "max_true_fe_n"} <= set(numbers)
    for key in numbers:
        a, b = run.metrics[key], reported[key]
        assert a == b or (math.isnan(a) and math.isnan(b)), key

    def broken(self: analysis.RecordedMetrics, rows: np.ndarray) -> None:
        raise ArithmeticError("a bug in the recorded metrics")

    monkeypatch.setattr(analysis.RecordedMetrics, "_add", broken)
    fallback = _run(tmp_path / "fallback")
    assert fallback.exit_code == cli.EXIT_OK and fallback.metrics is not None
    assert reads[-1] == tmp_path / "fallback" / "telemetry.csv"
    assert fallback.metrics["master_tracking_mae_m"] == run.metrics["master_tracking_mae_m"]
