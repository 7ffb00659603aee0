"""The wall-clock figures of metrics.json: missed deadlines, lateness quantiles, the CAN frame round
trip; bounded in memory (drivers.histogram), null on the lockstep clock. No wall-clock time is
asserted: only what holds on any machine."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import drivers.can.bus as bus_module
from drivers.can.bus import BusConfig, CanPort
from drivers.histogram import Histogram
from teleop.cli import main
from teleop.config import load_config
from teleop.loop import MARKS, PARTS
from teleop.service import READS_BEFORE_THE_LOOP, WALL_CLOCK_METRICS, RunResult, Service

ROOT = Path(__file__).resolve().parents[1]
VCAN = ROOT / "configs" / "vcan_mva.yaml"
MVA = ROOT / "configs" / "sim_mva.yaml"


# -- the histogram ---------------------------------------------------------------------------------
durations = st.lists(st.floats(min_value=0.0, max_value=200.0, allow_nan=False), min_size=1, max_size=300)


@settings(max_examples=100, deadline=None)
@given(durations, st.floats(min_value=0.0, max_value=1.0))
def test_a_quantile_is_never_below_the_true_one_and_within_its_resolution_above(values, q):
    h = Histogram()
    for v in values:
        h.add(v)
    true = sorted(values)[max(1, math.ceil(q * len(values))) - 1]
    got = h.quantile(q)
    assert got >= true * (1 - 1e-12)
    # within 1 % of itself between lowest_s and highest_s; below lowest_s, at most lowest_s; past highest_s, the max
    assert got <= max(true * (1 + h.relative), h.lowest_s * (1 + h.relative)) or got == h.max_s
    assert h.count == len(values) and h.max_s == max(values)


@settings(max_examples=50, deadline=None)
@given(durations, durations)
def test_merged_histograms_count_as_one_of_all_values(a, b):
    ha, hb, both = Histogram(), Histogram(), Histogram()
    for v in a:
        ha.add(v)
        both.add(v)
    for v in b:
        hb.add(v)
        both.add(v)
    merged = Histogram.merged([ha, hb])
    assert merged is not None
    assert merged.counts == both.counts and merged.count == both.count and merged.max_s == both.max_s


def test_the_histogram_does_not_grow_with_the_values_it_counts():
    h = Histogram()
    size = len(h.counts)
    for k in range(100_000):
        h.add(k * 1e-6)
    assert len(h.counts) == size and h.count == 100_000
    assert Histogram().quantile(0.5) != Histogram().quantile(0.5)  # NaN when empty
    with pytest.raises(ValueError, match="lowest_s < highest_s"):
        Histogram(lowest_s=1.0, highest_s=0.5)


# -- the round trip, as a CAN port measures it -------------------------------------------------------
def test_the_port_counts_each_cycles_round_trip_at_the_next_sync(monkeypatch):
    clock = iter([10.0, 10.0003, 10.001, 10.0016, 10.002, 10.003])
    monkeypatch.setattr(bus_module.time, "perf_counter", lambda: next(clock))
    port = CanPort.open(BusConfig(interface="virtual", channel="round_trip_test"), "test")
    try:
        port.count_sync()   # 10.0: SYNC 1 sent
        port.answered()     # 10.0003: its last reply
        port.count_sync()   # 10.001: SYNC 2; cycle 1 counted: 0.3 ms
        port.answered()     # 10.0016
        port.count_sync()   # 10.002: SYNC 3; cycle 2 counted: 0.6 ms
        port.count_sync()   # 10.003: SYNC 4; cycle 3 had no answer: not counted
    finally:
        port.close()
    assert port.sync_count == 4
    assert port.round_trip.count == 2
    assert port.round_trip.max_s == pytest.approx(0.0006)
    assert port.round_trip.quantile(0.5) == pytest.approx(0.0003, rel=0.011)


# -- runs ------------------------------------------------------------------------------------------
def _check_wall_figures(figures: dict, bus: bool) -> None:
    assert set(figures) == set(WALL_CLOCK_METRICS)
    assert 0.0 <= figures["missed_deadlines"] <= 1.0
    assert 0.0 <= figures["lateness_p50"] <= figures["lateness_p99"] <= figures["lateness_max"]
    if bus:
        assert 0.0 < figures["frame_round_trip_p50_s"] <= figures["frame_round_trip_p99_s"]
    else:
        assert figures["frame_round_trip_p50_s"] is None and figures["frame_round_trip_p99_s"] is None


def test_a_wall_clock_run_over_the_virtual_bus_has_every_figure():
    service = Service(load_config(VCAN, ["duration_s=0.2", "clock=wall"]))
    with service:
        result = service.run(None)
    assert result.lateness is not None and result.lateness.count == result.cycles == 200
    # the SYNCs of the exchanges before the first cycle count too; the last cycle's counts at no SYNC
    assert result.round_trip is not None and 190 <= result.round_trip.count <= 200 + READS_BEFORE_THE_LOOP
    _check_wall_figures(result.wall_clock_metrics(0.001), bus=True)


def test_a_wall_clock_run_without_a_bus_has_no_round_trip():
    service = Service(load_config(MVA, ["duration_s=0.005", "clock=wall"]))
    with service:
        result = service.run(None)
    _check_wall_figures(result.wall_clock_metrics(1e-4), bus=False)


def test_a_lockstep_run_has_none_of_them():
    service = Service(load_config(VCAN, ["duration_s=0.05"]))
    with service:
        result = service.run(None)
    assert result.lateness is None and result.round_trip is None
    assert result.wall_clock_metrics(0.001) == dict.fromkeys(WALL_CLOCK_METRICS)


def test_the_late_cycles_are_the_missed_deadlines():
    """A cycle that starts more than a period late is a missed deadline; lateness is in periods."""
    lateness = Histogram()
    for late_s in [0.0] * 6 + [0.5e-3, 1.5e-3, 3e-3, 0.2e-3]:
        lateness.add(late_s)
    figures = RunResult(10, 0.01, 0.01, late_cycles=2, lateness=lateness).wall_clock_metrics(1e-3)
    assert figures["missed_deadlines"] == 0.2
    assert figures["lateness_max"] == pytest.approx(3.0)
    assert figures["lateness_p50"] < 2e-4  # the 5th smallest of ten: 0 (its bin's edge: 0.1 us)
    assert figures["lateness_p99"] == pytest.approx(3.0)


def test_teleop_run_writes_them_to_metrics_json_and_report_keeps_them(tmp_path):
    out = tmp_path / "run"
    status = main(["run", str(VCAN), "--out", str(out), "--no-progress", "--no-plots",
                   "--set", "duration_s=0.3", "--set", "clock=wall"])
    assert status in (0, 3)  # a latched fault on a stalled machine still writes the metrics
    metrics = json.loads((out / "metrics.json").read_text())
    _check_wall_figures({key: metrics[key] for key in WALL_CLOCK_METRICS}, bus=True)
    assert main(["report", str(out), "--no-plots"]) == 0
    again = json.loads((out / "metrics.json").read_text())
    assert {key: again[key] for key in WALL_CLOCK_METRICS} == {key: metrics[key] for key in WALL_CLOCK_METRICS}


def test_a_lockstep_run_writes_them_as_null(tmp_path):
    out = tmp_path / "run"
    assert main(["run", str(VCAN), "--out", str(out), "--no-progress", "--no-plots", "--set", "duration_s=0.1"]) in (0, 3)
    metrics = json.loads((out / "metrics.json").read_text())
    assert all(metrics[key] is None for key in WALL_CLOCK_METRICS)


# -- the per-part profile (the benchmark's) -----------------------------------------------------------
def test_the_profile_times_every_part_of_every_cycle_in_order():
    service = Service(load_config(VCAN, ["duration_s=0.02", "clock=wall"]))
    cycles = 20
    service.profile = [0.0] * (MARKS * cycles)
    with service:
        service.run(None)
    assert len(PARTS) == MARKS - 2
    for k in range(cycles):
        row = service.profile[k * MARKS:(k + 1) * MARKS]
        clock, lateness_s = row[:-1], row[-1]
        assert all(a <= b for a, b in zip(clock, clock[1:])), f"cycle {k}: {row}"
        assert clock[0] > 0.0 and lateness_s >= 0.0
        if k:
            assert clock[0] >= service.profile[k * MARKS - 2]  # after the cycle before


def test_a_profile_too_short_for_the_run_is_refused():
    service = Service(load_config(MVA, ["duration_s=0.001"]))
    service.profile = [0.0] * (MARKS * 10 - 1)
    with service, pytest.raises(ValueError, match=f"{MARKS * 10} floats needed for 10 cycles"):
        service.run(None)
