"""MCAP recordings (telemetry.format: mcap, teleop.mcap_io): read back with the ``mcap`` package's
own reader, a recording equals the CSV of the same run value for value; ``teleop report`` gives
the same metrics from either; a latched fault is a foxglove.Log message; a run killed mid-way
still leaves a readable recording of what it had handed on."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader

from teleop import cli, live, mcap_io
from teleop.analysis import load_telemetry, metrics_of_file

ROOT = Path(__file__).resolve().parents[1]
#: half a second of the paper's simulation with the slave sensor failing at 0.3 s: the supervisor
#: latches a fault (exit 3), so the recording has a fault log message too
RUN = [str(ROOT / "configs/sim_mva.yaml"), "--no-progress", "--set", "duration_s=0.5", "--set", "seed=7",
       "--set", "faults=[{kind: nan, device: slave_sensor, at_s: 0.3}]"]


@pytest.fixture(scope="module")
def both(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The same run twice: telemetry.csv and telemetry.mcap."""
    root = tmp_path_factory.mktemp("runs")
    dirs = {}
    for fmt in ("csv", "mcap"):
        out = root / fmt
        code = cli.main(["run", *RUN, "--no-plots", "--out", str(out), "--set", f"telemetry.format={fmt}"])
        assert code == cli.EXIT_SAFETY_FAULT  # the injected fault, latched in both
        dirs[fmt] = out
    return dirs


def _messages(path: Path) -> list[tuple[Any, Any, Any]]:
    with open(path, "rb") as fh:
        return list(make_reader(fh).iter_messages())


def test_recording_read_by_the_mcap_package_equals_the_csv(both: dict[str, Path]) -> None:
    table = load_telemetry(both["csv"] / "telemetry.csv")
    recording = both["mcap"] / "telemetry.mcap"
    assert not (both["mcap"] / "telemetry.csv").exists()
    groups = {g.topic: g for g in live.channel_groups(list(table))}
    row_of = {int(c): i for i, c in enumerate(table["cycle"])}
    k_f = 0.63  # sim_mva's force_scale (scenario 1)
    seen: dict[str, set[int]] = {topic: set() for topic in groups}
    for schema, channel, message in _messages(recording):
        if channel.topic == live.FAULT_TOPIC:
            continue
        assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
        group = groups[channel.topic]
        data = json.loads(message.data)
        i = row_of[int(data["cycle"])]
        assert message.log_time == live.time_ns(table["time_s"][i])  # the run's time, in ns
        for field in (*live.KEY_COLUMNS, *group.columns):
            value = data[field]
            assert (value is None and not math.isfinite(table[field][i])) or value == table[field][i], field
        for field, column in group.scaled:
            assert (data[field] is None and not math.isfinite(table[column][i])) or data[field] == k_f * table[column][i]
        seen[channel.topic].add(i)
    assert all(rows == set(range(len(table["cycle"]))) for rows in seen.values())  # every row on every channel
    assert np.isnan(table["tissue_force_x_n"]).any()  # the NaN fault is in the values compared


def test_recording_is_zstd_chunks_and_loads_as_the_csv_table(both: dict[str, Path]) -> None:
    recording = both["mcap"] / "telemetry.mcap"
    with open(recording, "rb") as fh:
        chunks = [r for r in StreamReader(fh, emit_chunks=True).records if isinstance(r, Chunk)]
    assert chunks and {c.compression for c in chunks} == {"zstd"}
    csv = load_telemetry(both["csv"] / "telemetry.csv")
    mcap = load_telemetry(recording)  # teleop.analysis dispatches by suffix
    assert list(mcap) == list(csv)
    for name in csv:
        assert np.array_equal(mcap[name], csv[name], equal_nan=True), name
    blocks = list(mcap_io.mcap_blocks(recording, ["time_s"], first_row=10, block_rows=100))
    assert np.array_equal(np.concatenate([b["time_s"] for b in blocks]), csv["time_s"][10:])


def test_a_latched_fault_is_a_foxglove_log_message(both: dict[str, Path]) -> None:
    logs = [(s, m) for s, c, m in _messages(both["mcap"] / "telemetry.mcap") if c.topic == live.FAULT_TOPIC]
    faults = json.loads((both["mcap"] / "safety.json").read_text())["faults"]
    assert len(logs) == len(faults) >= 1
    schema, message = logs[0]
    assert schema.name == "foxglove.Log"
    log = json.loads(message.data)
    assert log["level"] == live.LOG_LEVEL_ERROR and faults[0]["kind"] in log["message"]
    assert message.log_time == live.time_ns(faults[0]["time_s"])
    assert log["timestamp"]["sec"] * 10**9 + log["timestamp"]["nsec"] == message.log_time


def test_report_gives_the_same_metrics_from_either(both: dict[str, Path], tmp_path: Path) -> None:
    reports = {}
    for fmt, run_dir in both.items():
        out = tmp_path / fmt
        assert cli.main(["report", str(run_dir), "--out", str(out), "--no-plots"]) == 0
        reports[fmt] = json.loads((out / "metrics.json").read_text())
    reports["csv"].pop("wall_s"), reports["mcap"].pop("wall_s")  # the two runs' own clocks
    assert reports["csv"] == reports["mcap"]
    assert reports["mcap"]["telemetry_rows"] == 5000
    direct = metrics_of_file(both["mcap"] / "telemetry.mcap", 0.63)
    assert direct["cycles"] == 5000


def test_a_killed_run_leaves_a_readable_recording(tmp_path: Path) -> None:
    out = tmp_path / "killed"
    args = [sys.executable, "-m", "teleop.cli", "run", "configs/exp_mva.yaml", "--no-progress", "--no-plots",
            "--out", str(out), "--set", "clock=wall", "--set", "duration_s=30", "--set", "telemetry.format=mcap",
            "--set", "telemetry.block_rows=256"]
    run = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    recording = out / "telemetry.mcap"
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and (not recording.exists() or recording.stat().st_size < 20_000):
            time.sleep(0.1)  # until the recorder has finished a chunk
        assert recording.exists() and recording.stat().st_size >= 20_000
    finally:
        os.kill(run.pid, signal.SIGKILL)  # no cleanup of any kind in the run's process
        run.wait(timeout=30)
    deadline = time.monotonic() + 60  # the recorder sees its input end and finishes the file
    while time.monotonic() < deadline and not recording.read_bytes().endswith(b"\x89MCAP0\r\n"[:8]):
        time.sleep(0.1)
    table = mcap_io.load_mcap(recording)
    rows = len(table["cycle"])
    assert rows >= 256 and rows % 256 == 0  # whole blocks: at most the block in flight is lost
    assert np.array_equal(table["cycle"], np.arange(rows))
    assert np.allclose(table["time_s"], table["cycle"] * 1e-3, rtol=0, atol=1e-12)


def test_a_recording_cut_anywhere_reads_as_a_prefix_of_the_run(both: dict[str, Path], tmp_path: Path) -> None:
    from mcap.opcode import Opcode

    data = (both["mcap"] / "telemetry.mcap").read_bytes()
    csv = load_telemetry(both["csv"] / "telemetry.csv")
    first_chunk_end = next(end for op, _, end in mcap_io._walk(data, 8) if op == Opcode.CHUNK)
    # just after the first chunk (its message indexes not yet written: read record by record),
    # and at arbitrary places (inside a record, between records)
    cuts = [first_chunk_end, *(int(len(data) * f) for f in (0.1, 0.35, 0.6, 0.85, 0.999))]
    longest = 0
    for cut in cuts:
        part = tmp_path / f"cut{cut}.mcap"
        part.write_bytes(data[:cut])
        table = mcap_io.load_mcap(part)
        rows = len(table["cycle"])
        assert np.array_equal(table["cycle"], np.arange(rows))
        for name in csv:  # each value the run's own, or missing where its channel's message was cut off
            got, want = table[name], csv[name][:rows]
            assert np.all((got == want) | np.isnan(got) | (np.isnan(got) & np.isnan(want))), name
        longest = max(longest, rows)
    assert 0 < mcap_io.load_mcap(tmp_path / f"cut{first_chunk_end}.mcap")["cycle"].size < len(csv["cycle"])
    assert longest > len(csv["cycle"]) // 2
