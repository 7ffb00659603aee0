"""The metrics of a telemetry file taken in blocks (teleop.analysis.metrics_of_file): the same as
those of the whole table in memory, in memory that does not grow with the file; the band spectrum
they use against the FFT; and the wall-clock loop's fixed-size lateness histogram."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tracemalloc
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from teleop import analysis
from test_analysis import KF, W_HEART, synthetic_run

REPO = Path(__file__).resolve().parents[1]
GIVEN = {"heart_frequency_rad_s": W_HEART, "heart_amplitude_m": 0.005, "wall_s": 1.5}


def write_csv(table: dict[str, np.ndarray], path: Path) -> Path:
    """As the telemetry writer writes it (teleop.telemetry): full precision, NaN as ``NaN``."""
    pl.DataFrame(table).write_csv(path, float_precision=None, null_value="NaN")
    return path


def assert_same_metrics(a: dict, b: dict, rel: float = 1e-9) -> None:
    assert list(a) == list(b)
    for key in a:
        x, y = a[key], b[key]
        if isinstance(x, float) and math.isnan(x):
            assert math.isnan(y), key
        else:
            assert y == pytest.approx(x, rel=rel, abs=1e-300), key


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> tuple[dict[str, np.ndarray], Path]:
    """The synthetic run (a firm contact and shorter contacts around it) and its CSV."""
    table = synthetic_run(n_seconds=20.0)
    return table, write_csv(table, tmp_path_factory.mktemp("run") / "telemetry.csv")


def test_blocks_read_the_values_the_whole_file_read_gives(recorded):
    table, path = recorded
    whole = analysis.load_telemetry(path)
    blocks = list(analysis.telemetry_blocks(path, block_bytes=1 << 14))
    assert len(blocks) > 10
    for name in whole:
        np.testing.assert_array_equal(np.concatenate([b[name] for b in blocks]), whole[name])
    np.testing.assert_array_equal(whole["hand_force_x_n"], table["hand_force_x_n"])  # exact round trip
    # a window of rows, only some columns: the same rows, the others not read
    part = list(analysis.telemetry_blocks(path, ["contact", "time_s"], n_rows=5000, first_row=1234, block_bytes=4096))
    assert set(part[0]) == {"time_s", "contact"}
    np.testing.assert_array_equal(np.concatenate([b["time_s"] for b in part]), whole["time_s"][1234:5000])


def test_a_last_row_without_its_newline_is_read(tmp_path):
    path = tmp_path / "telemetry.csv"
    path.write_text("time_s,contact\n0.0,0\n0.1,1\n0.2,NaN")
    blocks = list(analysis.telemetry_blocks(path, block_bytes=8))
    np.testing.assert_array_equal(np.concatenate([b["time_s"] for b in blocks]), [0.0, 0.1, 0.2])
    assert math.isnan(blocks[-1]["contact"][-1])


# blocks from a few rows to many thousand (each a block boundary somewhere else in the contacts);
# smaller blocks only cost time (every block is parsed on its own)
@settings(max_examples=12, deadline=None)
@given(block_bytes=st.integers(min_value=2048, max_value=1 << 17))
@example(block_bytes=2048)
def test_file_metrics_in_any_blocks_equal_the_whole_tables(recorded, block_bytes):
    """Several contacts: the firm window is kept from the blocks, and the operator's force at the
    heart frequency (first to last contact, more than the window) is streamed in a second pass."""
    table, path = recorded
    expected = analysis.compute_metrics(analysis.load_telemetry(path), KF, **GIVEN)
    assert expected["contact_episodes"] >= 2
    original = analysis.loading.BLOCK_BYTES
    try:
        analysis.loading.BLOCK_BYTES = block_bytes
        got = analysis.metrics_of_file(path, KF, **GIVEN)
    finally:
        analysis.loading.BLOCK_BYTES = original
    assert_same_metrics(expected, got)


@pytest.mark.parametrize("variant", ["no contact", "nan gaps", "decimated", "no heart frequency", "truncated",
                                     "one contact", "no error columns"])
def test_file_metrics_equal_the_whole_tables_in_the_edge_cases(tmp_path, variant):
    table = synthetic_run(n_seconds=12.0)
    given = dict(GIVEN)
    n_rows = None
    if variant == "no contact":
        table["contact"] = np.zeros_like(table["contact"])
    elif variant == "nan gaps":  # gaps in the force the operator feels (read into memory) and elsewhere
        for name in ("hand_force_x_n", "slave_position_x_m", "time_s", "heart_position_m"):
            table[name] = table[name].copy()
            table[name][3000:3040] = np.nan
    elif variant == "decimated":
        table = {name: values[::7] for name, values in table.items()}
    elif variant == "no heart frequency":
        given = {"wall_s": 2.0}
    elif variant == "truncated":
        n_rows = 23456
    elif variant == "one contact":
        contact = np.zeros_like(table["contact"])
        contact[2000:9000] = 1.0
        table["contact"] = contact
    elif variant == "no error columns":
        del table["master_error_x_m"], table["slave_error_x_m"], table["heart_position_m"]
    path = write_csv(table, tmp_path / "telemetry.csv")
    expected = analysis.compute_metrics(analysis.load_telemetry(path, n_rows=n_rows), KF, **given)
    got = analysis.metrics_of_file(path, KF, n_rows=n_rows, **given)
    assert_same_metrics(expected, got)
    if variant == "no contact":
        assert got["contact_episodes"] == 0 and got["firm_contact_s"] == 0.0 and math.isnan(got["hfcs_m"])
    else:
        assert math.isfinite(got["hfcs_ratio"]) and math.isfinite(got["fh_heart_amplitude_n"])


def test_the_whole_table_metrics_keep_their_known_values():
    """compute_metrics (now the accumulator over one block) against values of the FFT estimator
    before it, on the synthetic run (tests/test_analysis.py checks them against the construction)."""
    table = synthetic_run()
    metrics = analysis.compute_metrics(table, KF, **GIVEN)
    spectra = analysis.analyze_spectra(table, KF, heart_frequency_rad_s=W_HEART)
    start, stop = analysis.firm_contact_interval(table["contact"], table["time_s"])
    xs = table["slave_position_x_m"][start:stop]
    period = analysis.sample_period(table["time_s"][start:stop])
    fft_hfcs = analysis.sinusoid_amplitude(xs, period, W_HEART / (2 * math.pi), detrend=True)
    fft_lfcs = analysis.low_frequency_amplitude(xs, period, 0.5 * W_HEART / (2 * math.pi))[1]
    assert metrics["hfcs_m"] == pytest.approx(fft_hfcs, rel=1e-10)
    assert metrics["lfcs_m"] == pytest.approx(fft_lfcs, rel=1e-10)
    assert spectra.hfcs_m == metrics["hfcs_m"] and math.isfinite(spectra.hfcs_lsq_m)


@settings(max_examples=60, deadline=None)
@given(n=st.integers(min_value=16, max_value=6000), cycles=st.floats(min_value=0.5, max_value=40.0),
       detrend=st.booleans(), blocks=st.integers(min_value=1, max_value=7), seed=st.integers(0, 2**16),
       low=st.booleans())
def test_the_band_spectrum_is_the_ffts_in_its_band(n, cycles, detrend, blocks, seed, low):
    """Given whole or block after block, the band's peak is spectral_peak's over the FFT."""
    rng = np.random.default_rng(seed)
    dt = 1e-3
    f = cycles / (n * dt)
    t = np.arange(n) * dt
    x = 0.3 + 2.0 * t + np.sin(2 * np.pi * f * t + rng.uniform(0, 6)) + 0.1 * rng.standard_normal(n)
    lo, hi = analysis._low_band(n, dt, 0.5 * f) if low else analysis._heart_band(n, dt, f)
    expected = analysis.spectral_peak(x, dt, lo, hi, detrend=detrend)
    whole = analysis._band_peak(x, dt, lo, hi, detrend=detrend)
    streamed = analysis._BandSpectrum(n, dt, lo, hi, detrend=detrend)
    for part in np.array_split(x, blocks):
        streamed.add(part)
    for got in (whole, streamed.peak()):
        if math.isnan(expected[1]):
            assert math.isnan(got[1])
        else:
            assert got[1] == pytest.approx(expected[1], rel=1e-8, abs=1e-12)
            assert got[0] == pytest.approx(expected[0], rel=1e-8, abs=1e-12)


def test_memory_does_not_grow_with_the_length_of_the_file(tmp_path, monkeypatch):
    """The same contact pattern repeated 1x and 6x: the peak of what numpy and Python allocate
    while the metrics are taken grows by far less than the file does (blocks of 256 kB, so that
    even the shorter file is many blocks long)."""
    monkeypatch.setattr(analysis.loading, "BLOCK_BYTES", 1 << 18)
    def recording(repeats: int) -> Path:
        one = synthetic_run(n_seconds=8.0)
        n = one["time_s"].size
        table = {name: np.tile(values, repeats) for name, values in one.items()}
        table["time_s"] = np.arange(n * repeats) * (one["time_s"][1] - one["time_s"][0])
        table["cycle"] = np.arange(n * repeats, dtype=float)
        return write_csv(table, tmp_path / f"telemetry_{repeats}.csv")

    peaks = []
    for repeats in (1, 6):
        path = recording(repeats)
        tracemalloc.start()
        metrics = analysis.metrics_of_file(path, KF, **GIVEN)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
        assert metrics["contact_episodes"] >= repeats
    whole_table_bytes = 8 * 22 * synthetic_run(n_seconds=8.0)["time_s"].size * 6
    assert peaks[1] < 1.3 * peaks[0], peaks
    assert peaks[1] < 0.5 * whole_table_bytes, (peaks, whole_table_bytes)


def test_teleop_report_recomputes_the_runs_metrics_without_plots(tmp_path):
    """A run's metrics (from the file, in blocks) are those teleop report recomputes, and those of
    the table in memory."""
    out = tmp_path / "run"
    run = [sys.executable, "-m", "teleop.cli", "run", str(REPO / "configs/sim_mva.yaml"), "--set", "duration_s=12",
           "--no-plots", "--no-progress", "--out", str(out)]
    subprocess.run(run, check=True, capture_output=True, timeout=600, cwd=REPO)
    recorded = json.loads((out / "metrics.json").read_text())
    assert recorded["contact_episodes"] >= 1 and recorded["cycles"] == 120000
    report = [sys.executable, "-m", "teleop.cli", "report", str(out), "--no-plots", "--out", str(tmp_path / "report")]
    subprocess.run(report, check=True, capture_output=True, timeout=600, cwd=REPO)
    assert json.loads((tmp_path / "report" / "metrics.json").read_text()) == recorded
    in_memory = analysis.compute_metrics(analysis.load_telemetry(out / "telemetry.csv"), 0.63,
                                         heart_frequency_rad_s=7.5, heart_amplitude_m=0.005,
                                         wall_s=recorded["wall_s"])
    assert_same_metrics(in_memory, analysis.metrics_from_json({k: recorded[k] for k in in_memory}))
