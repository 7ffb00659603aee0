"""Tests of teleop.analysis (metrics, spectral estimator), teleop.paper and teleop.plots."""

from __future__ import annotations

import json
import math
import os
import sys

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from teleop import analysis, paper, plots  # noqa: E402
from teleop.analysis import (  # noqa: E402
    analyze_spectra,
    compute_metrics,
    contact_episodes,
    firm_contact_interval,
    load_telemetry,
    metrics_from_json,
    metrics_to_json,
    naive_fft_amplitude,
    sinusoid_amplitude,
    sinusoid_amplitude_lsq,
)

# --------------------------------------------------------------------------------------------
# Spectral estimator
# --------------------------------------------------------------------------------------------


def _sine(n: int, dt: float, f: float, amp: float, phase: float, offset: float = 0.0):
    return offset + amp * np.cos(2 * np.pi * f * np.arange(n) * dt + phase)


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(min_value=256, max_value=20_000),
    bins=st.integers(min_value=8, max_value=150),
    amp=st.floats(min_value=1e-4, max_value=10.0),
    phase=st.floats(min_value=0.0, max_value=2 * math.pi),
    offset=st.floats(min_value=-0.01, max_value=0.01),
    dt=st.sampled_from([1e-4, 1e-3, 1e-2]),
)
def test_mid_bin_sinusoid_recovered_within_half_percent(n, bins, amp, phase, offset, dt):
    """A component exactly between two FFT bins: ours < 0.5% off, a raw Hamming FFT > 5% off.

    At least 8 cycles in the window, and at least 8 bins below Nyquist (a real sinusoid's
    negative-frequency image is then >= 16 bins away).
    """
    assume(bins + 8 <= n // 2)
    f = (bins + 0.5) / (n * dt)
    x = _sine(n, dt, f, amp, phase, offset * amp)
    est = sinusoid_amplitude(x, dt, f)
    assert abs(est / amp - 1.0) < 0.005
    est_detrended = sinusoid_amplitude(x, dt, f, detrend=True)
    assert abs(est_detrended / amp - 1.0) < 0.005
    naive = naive_fft_amplitude(x, dt, f)
    assert abs(naive / amp - 1.0) > 0.05  # scalloping: ~18% low
    assert abs(naive / amp - 1.0) > abs(est / amp - 1.0) + 0.05


@settings(max_examples=80, deadline=None)
@given(
    n=st.integers(min_value=256, max_value=30_000),
    cycles=st.floats(min_value=8.0, max_value=200.0),
    amp=st.floats(min_value=1e-4, max_value=10.0),
    phase=st.floats(min_value=0.0, max_value=2 * math.pi),
    detrend=st.booleans(),
)
def test_arbitrary_length_and_frequency_within_half_percent(n, cycles, amp, phase, detrend):
    assume(cycles + 8 <= n / 2)  # at least 8 raw bins below Nyquist
    dt = 1e-3
    f = cycles / (n * dt)
    x = _sine(n, dt, f, amp, phase, 0.3 * amp)
    est = sinusoid_amplitude(x, dt, f, detrend=detrend)
    assert abs(est / amp - 1.0) < 0.005
    # The least-squares cross-check at the known frequency is exact for a pure sinusoid.
    assert sinusoid_amplitude_lsq(x, dt, f) == pytest.approx(amp, rel=1e-9)


def test_residual_scalloping_is_negligible_on_a_long_window():
    """Across a whole bin of offsets the interpolated, padded peak loses < 0.001%."""
    n, dt = 40_000, 1e-3
    worst = 0.0
    for frac in np.linspace(0.0, 1.0, 11):
        f = (1500 + frac) / (n * dt)
        worst = max(worst, abs(sinusoid_amplitude(_sine(n, dt, f, 1.0, 0.3), dt, f) - 1.0))
    assert worst < 1e-5


def test_peak_frequency_is_interpolated():
    n, dt = 5000, 1e-3
    f = 23.37 / (n * dt)
    x = _sine(n, dt, f, 2.0, 1.0)
    assert analysis.dominant_frequency(x, dt) == pytest.approx(f, rel=1e-4)


def test_spectral_peak_fills_nan_gaps_and_rejects_mostly_nan():
    n, dt = 8000, 1e-3
    f = 20.5 / (n * dt)
    x = _sine(n, dt, f, 1.0, 0.0)
    x[1000:1010] = np.nan
    assert sinusoid_amplitude(x, dt, f) == pytest.approx(1.0, rel=5e-3)
    x[: n * 3 // 4] = np.nan
    assert math.isnan(sinusoid_amplitude(x, dt, f))


# --------------------------------------------------------------------------------------------
# Contact periods
# --------------------------------------------------------------------------------------------


def test_firm_contact_interval_examples():
    t = np.arange(12) * 0.1
    c = np.array([0, 1, 1, 0, 1, 1, 1, 1, 0, 1, 0, 0], float)
    assert firm_contact_interval(c, t) == (4, 8)
    assert contact_episodes(c) == 3
    assert firm_contact_interval(np.zeros(5), np.arange(5.0)) == (0, 0)
    assert contact_episodes(np.zeros(5)) == 0
    assert firm_contact_interval(np.ones(5), np.arange(5.0)) == (0, 5)
    assert contact_episodes(np.ones(5)) == 1  # in contact from the first sample: one episode
    # Ties go to the earlier run; NaN counts as not in contact.
    assert firm_contact_interval([1, 1, 0, 1, 1], np.arange(5.0)) == (0, 2)
    assert firm_contact_interval([1, np.nan, 1, 1, 0], np.arange(5.0)) == (2, 4)
    # Longest by duration, not by sample count (irregular timestamps).
    t2 = np.array([0, 1, 2, 3, 3.1, 3.2, 3.3, 3.4, 3.5])
    assert firm_contact_interval([1, 1, 1, 0, 1, 1, 1, 1, 0], t2) == (0, 3)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(min_value=0, max_value=1), min_size=1, max_size=60))
def test_firm_contact_interval_matches_brute_force(bits):
    c = np.array(bits, float)
    t = np.arange(c.size) * 1e-3
    start, stop = firm_contact_interval(c, t)
    runs, i = [], 0
    while i < len(bits):
        if bits[i]:
            j = i
            while j < len(bits) and bits[j]:
                j += 1
            runs.append((i, j))
            i = j
        else:
            i += 1
    if not runs:
        assert (start, stop) == (0, 0)
    else:
        longest = max(b - a for a, b in runs)
        assert stop - start == longest
        assert (start, stop) == next(r for r in runs if r[1] - r[0] == longest)
        assert all(bits[start:stop]) and (start == 0 or not bits[start - 1])
        assert stop == len(bits) or not bits[stop]
    assert contact_episodes(c) == len(runs)


# --------------------------------------------------------------------------------------------
# Metrics on a synthetic run with known answers
# --------------------------------------------------------------------------------------------

KF = 0.63
DT = 1e-3
W_HEART = 7.5  # rad/s
FIRM = (10.0, 32.0)
FLICKERS = ((9.0, 9.2), (9.5, 9.7), (33.0, 33.3))


def synthetic_run(n_seconds: float = 40.0, dt: float = DT, *, heart: bool = True,
                  truth: bool = True, seed: int = 0) -> dict[str, np.ndarray]:
    """A run built so that every metric has a known value.

    In firm contact the slave follows 0.95 of the heart's motion plus 1.09 k_f x_m (the paper's
    ratios, roughly); outside it x_s = k_f x_m + 1e-4. Forces: f_e = k_f f_h - 0.1 in firm contact.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(int(round(n_seconds / dt))) * dt
    n = t.size
    h = 0.005 - 0.005 * np.cos(W_HEART * t)
    xm = 0.006 * (1 - np.cos(0.05 * np.pi * t)) + 0.001 * np.sin(0.9 * t)
    scale = n_seconds / 40.0  # shorter runs: the same contact pattern, compressed
    contact = np.zeros(n)
    for a, b in (FIRM, *FLICKERS):
        contact[(t >= a * scale - 1e-9) & (t < b * scale - 1e-9)] = 1.0
    firm = (t >= FIRM[0] * scale - 1e-9) & (t < FIRM[1] * scale - 1e-9)
    i0 = int(np.flatnonzero(firm)[0])
    xs = KF * xm + 1e-4
    xs[firm] = 1.09 * KF * xm[firm] + 0.95 * (h[firm] - h[i0]) + (1e-4 - 0.09 * KF * xm[i0])
    fh = 2.0 + 1.5 * np.sin(0.3 * t) + rng.normal(0, 0.05, n)
    fe = np.where(firm, KF * fh - 0.1, 0.0)
    m_err = 1e-9 * (-1.0) ** np.arange(n)
    s_err = 3e-8 * np.cos(2 * np.pi * 3.1 * t)
    table = {
        "time_s": t,
        "cycle": np.arange(n, dtype=float),
        "contact": contact,
        "impedance_blend": contact.copy(),
        "master_position_x_m": xm,
        "master_reference_x_m": xm + m_err,
        "master_error_x_m": m_err,
        "master_velocity_x_m_s": np.gradient(xm, dt),
        "master_effort_x": np.zeros(n),
        "slave_position_x_m": xs,
        "slave_reference_x_m": xs + s_err,
        "slave_error_x_m": s_err,
        "slave_velocity_x_m_s": np.gradient(xs, dt),
        "slave_effort_x": np.zeros(n),
        "hand_force_x_n": fh,
        "tissue_force_x_n": fe,
    }
    if heart:
        table["heart_position_m"] = h
    if truth:
        table["truth_heart_position_m"] = h
        table["truth_tissue_force_n"] = np.where(firm, KF * fh - 0.1 + 0.02, 0.0)
        table["truth_tissue_deformation_m"] = np.zeros(n)
        table["truth_hand_force_n"] = fh
    return table


@pytest.fixture(scope="module")
def run():
    return synthetic_run()


@pytest.fixture(scope="module")
def metrics(run):
    return compute_metrics(run, KF, wall_s=1.25)


def test_metric_keys_and_types(metrics):
    assert list(metrics) == list(analysis.METRIC_KEYS) + ["max_true_fe_n"]
    for key, value in metrics.items():
        assert type(value) is (int if key in ("contact_episodes", "cycles") else float), key


def test_the_operator_force_at_the_heart_frequency_is_measured_over_the_touching_phase():
    """A 0.3 N heartbeat in f_h while in contact (first to last contact sample) reads 0.3 N; the
    synthetic run's f_h has none (its slow sine and noise only)."""
    quiet = analysis.compute_metrics(synthetic_run(), KF)
    assert quiet["fh_heart_amplitude_n"] < 0.01
    table = synthetic_run()
    touching = np.flatnonzero(table["contact"] > 0.5)
    span = slice(touching[0], touching[-1] + 1)
    table["hand_force_x_n"] = table["hand_force_x_n"].copy()
    table["hand_force_x_n"][span] += 0.3 * np.sin(W_HEART * table["time_s"][span])
    assert analysis.compute_metrics(table, KF)["fh_heart_amplitude_n"] == pytest.approx(0.3, rel=0.03)


def test_metrics_known_answers(run, metrics):
    t = run["time_s"]
    firm = (t >= FIRM[0] - 1e-9) & (t < FIRM[1] - 1e-9)
    assert metrics["hfcs_ratio"] == pytest.approx(0.95, rel=0.01)
    assert metrics["hfcs_m"] == pytest.approx(0.95 * 0.005, rel=0.01)
    assert metrics["lfcs_ratio"] == pytest.approx(1.09, rel=0.01)
    assert metrics["force_mae_n"] == pytest.approx(0.1, rel=1e-9)
    assert metrics["master_tracking_mae_m"] == pytest.approx(1e-9, rel=1e-9)
    assert metrics["slave_tracking_mae_m"] == pytest.approx(np.mean(np.abs(run["slave_error_x_m"])))
    assert metrics["noncontact_mae_m"] == pytest.approx(1e-4, rel=1e-6)
    xs, xm, h = run["slave_position_x_m"], run["master_position_x_m"], run["heart_position_m"]
    i0 = int(np.flatnonzero(firm)[0])
    expected = np.mean(np.abs(xs[firm] - (KF * xm[firm] + h[firm] - h[i0])))
    assert metrics["contact_mae_m"] == pytest.approx(expected, rel=1e-9)
    assert metrics["contact_episodes"] == 4
    assert metrics["firm_contact_start_s"] == pytest.approx(FIRM[0])
    assert metrics["firm_contact_s"] == pytest.approx(FIRM[1] - FIRM[0], abs=2 * DT)
    assert metrics["max_fh_n"] == pytest.approx(run["hand_force_x_n"].max())
    assert metrics["max_fe_n"] == pytest.approx(run["tissue_force_x_n"].max())
    assert metrics["max_true_fe_n"] == pytest.approx(run["truth_tissue_force_n"].max())
    assert metrics["cycles"] == t.size
    assert metrics["sim_time_s"] == pytest.approx(40.0)
    assert metrics["wall_s"] == 1.25


def test_heart_frequency_detected_and_given_agree(run, metrics):
    spec = analyze_spectra(run, KF)
    assert spec.heart_frequency_hz == pytest.approx(W_HEART / (2 * np.pi), rel=1e-3)
    assert spec.heart_frequency_source == "heart_position_m"
    assert spec.heart_amplitude_m == pytest.approx(0.005, rel=5e-3)
    assert spec.hfcs_lsq_m == pytest.approx(spec.hfcs_m, rel=0.01)  # the cross-check agrees
    assert spec.lfcs_frequency_hz < 0.5 * spec.heart_frequency_hz
    given_w = compute_metrics(run, KF, heart_frequency_rad_s=W_HEART, wall_s=1.25)
    for key in ("hfcs_m", "hfcs_ratio", "lfcs_m", "lfcs_ratio"):
        assert given_w[key] == pytest.approx(metrics[key], rel=2e-3)


def test_without_heart_position_uses_given_amplitude():
    table = synthetic_run(heart=False, truth=False)
    m = compute_metrics(table, KF, heart_frequency_rad_s=W_HEART, heart_amplitude_m=0.005)
    assert m["hfcs_ratio"] == pytest.approx(0.95, rel=0.01)
    assert math.isnan(m["contact_mae_m"]) and math.isnan(m["wall_s"])
    assert "max_true_fe_n" not in m
    # No heart frequency either: the slave's dominant peak in the heart-rate band.
    m2 = compute_metrics(table, KF, heart_amplitude_m=0.005)
    assert m2["hfcs_ratio"] == pytest.approx(0.95, rel=0.01)
    # The tracker's column present but all NaN (hardware without one) counts as absent.
    table["heart_position_m"] = np.full(table["time_s"].size, np.nan)
    m3 = compute_metrics(table, KF, heart_frequency_rad_s=W_HEART, heart_amplitude_m=0.005)
    assert m3["hfcs_ratio"] == pytest.approx(m["hfcs_ratio"])


def test_heart_tracker_dropouts_are_tolerated(run, metrics):
    table = dict(run)
    h = run["heart_position_m"].copy()
    h[15_000:15_040] = np.nan
    h[20_000] = np.nan
    table["heart_position_m"] = h
    m = compute_metrics(table, KF, wall_s=1.25)
    assert m["hfcs_ratio"] == pytest.approx(metrics["hfcs_ratio"], rel=2e-3)
    assert math.isfinite(m["contact_mae_m"])


def test_decimated_telemetry_counts_control_cycles():
    table = synthetic_run(n_seconds=20.0)
    dec = {k: v[::10] for k, v in table.items()}  # recorded every 10th cycle
    m = compute_metrics(dec, KF)
    assert m["cycles"] == int(table["cycle"][::10][-1]) + 1
    assert m["sim_time_s"] == pytest.approx(m["cycles"] * DT)


def test_no_contact_gives_nan_and_strict_json():
    table = synthetic_run(n_seconds=10.0)
    table["contact"] = np.zeros_like(table["contact"])
    m = compute_metrics(table, KF)
    for key in ("hfcs_m", "hfcs_ratio", "lfcs_m", "lfcs_ratio", "force_mae_n", "contact_mae_m",
                "firm_contact_start_s"):
        assert math.isnan(m[key]), key
    assert m["contact_episodes"] == 0 and m["firm_contact_s"] == 0.0
    assert math.isfinite(m["noncontact_mae_m"])  # the whole run is "no contact"
    js = metrics_to_json(m)
    text = json.dumps(js, allow_nan=False)
    back = json.loads(text)
    assert back["hfcs_m"] is None and back["cycles"] == m["cycles"]
    assert math.isnan(metrics_from_json(back)["hfcs_m"])


def test_metrics_json_roundtrip(metrics, tmp_path):
    path = tmp_path / "metrics.json"
    analysis.write_metrics_json(metrics, path)
    back = json.loads(path.read_text())
    assert set(back) == set(metrics)
    assert back["cycles"] == metrics["cycles"]
    assert back["hfcs_ratio"] == pytest.approx(metrics["hfcs_ratio"])


def test_load_telemetry_roundtrip_with_nan(tmp_path):
    table = synthetic_run(n_seconds=2.0)
    names = list(table)
    data = np.column_stack([table[k] for k in names])
    data[5, names.index("heart_position_m")] = np.nan
    path = tmp_path / "telemetry.csv"
    with open(path, "w") as fh:
        fh.write(",".join(names) + "\n")
        for i, row in enumerate(data):
            cells = ["NaN" if math.isnan(v) else repr(float(v)) for v in row]
            if i == 7:
                cells[names.index("heart_position_m")] = ""  # empty field
            fh.write(",".join(cells) + "\n")
    loaded = load_telemetry(path)
    assert list(loaded) == names
    h = loaded["heart_position_m"]
    assert np.isnan(h[5]) and np.isnan(h[7])
    ok = np.isfinite(data[:, names.index("heart_position_m")])
    ok[7] = False
    np.testing.assert_array_equal(h[ok], table["heart_position_m"][ok])
    np.testing.assert_array_equal(loaded["time_s"], table["time_s"])
    assert loaded["cycle"].dtype == np.float64
    m1 = compute_metrics(loaded, KF)
    assert m1["cycles"] == table["time_s"].size


# --------------------------------------------------------------------------------------------
# Paper table
# --------------------------------------------------------------------------------------------


def test_paper_values_and_keys():
    keys = set(analysis.METRIC_KEYS)
    for scenario, values in paper.PAPER_RESULTS.items():
        extra = set(values) - keys
        assert extra <= {"heart_amplitude_m", "scaled_master_amplitude_m"}, scenario
        assert values["hfcs_m"] / values["heart_amplitude_m"] == pytest.approx(
            values["hfcs_ratio"], abs=0.025)
        assert values["lfcs_m"] / values["scaled_master_amplitude_m"] == pytest.approx(
            values["lfcs_ratio"], abs=0.01)
    assert paper.PAPER_RESULTS["sim_mva"]["hfcs_m"] == pytest.approx(4.67e-3)
    assert paper.PAPER_RESULTS["sim_stc"]["contact_mae_m"] == pytest.approx(1.17e-3)
    assert paper.PAPER_RESULTS["exp_stc"]["force_mae_n"] == pytest.approx(0.36)


def test_comparison_table_contains_paper_values(metrics):
    text = paper.comparison_table(metrics, "sim_mva")
    lines = text.splitlines()
    assert lines[0].startswith("| metric | this run | paper")
    for needle in ("4.67 mm", "5 mm", "93.4 %", "3.92 mm", "3.58 mm", "109.0 %", "0.12 N",
                   "8.250e-10 m", "2.760e-08 m", "2.640e-04 m", "1.73 mm"):
        assert needle in text, needle
    assert all(line.count("|") == 5 for line in lines)
    # From JSON (None for undefined), and for an unknown scenario / a config path.
    js = metrics_to_json({**metrics, "contact_mae_m": float("nan")})
    assert "—" in paper.comparison_table(js, "configs/sim_stc.yaml")
    assert "7.75 mm" in paper.comparison_table(js, "configs/sim_stc.yaml")
    assert "| paper |" in paper.comparison_table(metrics, None)
    assert "0.33 N" in paper.comparison_table(metrics, "exp_mva")


def test_check_replication(metrics):
    results = paper.check_replication(metrics, "sim_mva")
    assert {name for name, _, _ in results} >= {"hfcs_ratio", "force_mae_n", "max_fe_n"}
    assert dict((n, ok) for n, ok, _ in results)["hfcs_ratio"] is True
    assert paper.check_replication(metrics, "exp_mva") == []


# --------------------------------------------------------------------------------------------
# Plots
# --------------------------------------------------------------------------------------------

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_plots_write_png(run, tmp_path):
    p = plots.plot_positions(run, KF, "x", tmp_path / "positions.png")
    f = plots.plot_forces(run, KF, "x", tmp_path / "forces.png")
    for path in (p, f):
        data = open(path, "rb").read()
        assert data.startswith(PNG_MAGIC) and len(data) > 10_000


def test_plots_of_400k_rows_draw_at_most_max_points_per_line(tmp_path):
    """What keeps plotting a long run cheap (its speed is not asserted: the machines are shared):
    no line of either figure carries more than MAX_POINTS points, and both still save."""
    big = synthetic_run(dt=1e-4)  # 400k rows, the paper's 10 kHz x 40 s
    assert big["time_s"].size == 400_000
    for figure in (plots.positions_figure(big, KF, "x"), plots.forces_figure(big, KF, "x")):
        lines = [line for ax in figure.axes for line in ax.get_lines()]
        assert lines and all(len(line.get_xdata()) <= plots.MAX_POINTS for line in lines)
        assert max(len(line.get_xdata()) for line in lines) > plots.MAX_POINTS // 2  # decimated, not dropped
    for fn, name in ((plots.plot_positions, "p.png"), (plots.plot_forces, "f.png")):
        fn(big, KF, "x", tmp_path / name)
        assert os.path.getsize(tmp_path / name) > 10_000


def test_plots_without_contact_or_heart(tmp_path):
    table = synthetic_run(n_seconds=5.0, heart=False, truth=False)
    table["contact"] = np.zeros_like(table["contact"])
    assert os.path.getsize(plots.plot_positions(table, 1.0, "x", tmp_path / "p.png")) > 0
    assert os.path.getsize(plots.plot_forces(table, 1.0, "x", tmp_path / "f.png")) > 0
