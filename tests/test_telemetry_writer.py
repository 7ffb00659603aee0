"""The telemetry file's writer (teleop.telemetry.TelemetryWriter): its thread runs below the control
loop (where the cores are all busy, the loop and a rig beside it go first and the formatting
waits), is warmed up before the loop, and writes every row it is given, as it was."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teleop.telemetry import WRITER_NICE, TelemetryWriter


def nice_of(thread_id: int) -> int:
    """A thread's nice value, from Linux's /proc: the 19th field of its stat line."""
    with open(f"/proc/self/task/{thread_id}/stat") as stat:
        return int(stat.read().rsplit(")", 1)[1].split()[16])


def test_the_writer_thread_runs_at_writer_nice_and_the_loops_thread_is_left_as_it_was(tmp_path: Path) -> None:
    loop_nice = nice_of(threading.get_native_id())
    seen: list[tuple[int, int]] = []  # (the writing thread, its nice), from the thread that wrote each block

    def on_block(rows) -> None:
        me = threading.get_native_id()
        seen.append((me, nice_of(me)))

    writer = TelemetryWriter(tmp_path / "t.csv", ["time_s", "x"], block_rows=16, on_block=on_block)
    try:
        for k in range(40):
            writer.append((k * 1e-3, float(k)))
    finally:
        writer.close()
    assert len(seen) == 3  # two full blocks and the rest
    assert {thread for thread, _ in seen} != {threading.get_native_id()}
    assert all(nice == min(19, loop_nice + WRITER_NICE) for _, nice in seen), seen
    assert nice_of(threading.get_native_id()) == loop_nice
    assert (tmp_path / "t.csv").read_text().count("\n") == 41


def test_the_writer_is_warmed_up_before_the_loop_and_the_warm_up_leaves_no_row(tmp_path: Path) -> None:
    """polars' first write does once-only work holding the GIL: the writer's thread does it before
    the constructor returns (before the loop's first cycle), to its scratch file only."""
    path = tmp_path / "t.csv"
    writer = TelemetryWriter(path, ["time_s", "x"], block_rows=16)
    try:
        assert path.with_name("t.csv.part").exists()  # the warm-up wrote its row there, not here
        assert path.read_text() == "time_s,x\n"
        for k in range(20):
            writer.append((k * 1e-3, k + 0.5))
    finally:
        writer.close()
    lines = path.read_text().splitlines()
    assert lines[0] == "time_s,x" and len(lines) == 21
    assert lines[1] == "0.0,0.5" and lines[-1] == "0.019,19.5"
    assert not path.with_name("t.csv.part").exists()


finite_or_nan = st.floats(allow_infinity=False, width=64)


@settings(max_examples=40, deadline=None)
@given(rows=st.lists(st.tuples(finite_or_nan, finite_or_nan, finite_or_nan), max_size=60),
       flush_after=st.sets(st.integers(0, 60)), block_rows=st.integers(1, 17))
def test_every_row_appended_is_in_the_file_as_it_was_whatever_the_blocks_and_flushes(
        tmp_path_factory: pytest.TempPathFactory, rows: list[tuple[float, float, float]],
        flush_after: set[int], block_rows: int) -> None:
    """The blocks handed to the writer's thread are each their own memory: a row packed after a
    block was handed over (at a full block or a flush) never lands in it, and none is lost."""
    path = tmp_path_factory.mktemp("telemetry") / "t.csv"
    blocks: list[np.ndarray] = []
    writer = TelemetryWriter(path, ["a", "b", "c"], block_rows=block_rows,
                             on_block=lambda block: blocks.append(block.copy()))
    try:
        for k, row in enumerate(rows):
            writer.append(row)
            if k in flush_after:
                writer.flush()
    finally:
        writer.close()
    expected = np.array(rows, dtype=np.float64).reshape(len(rows), 3)
    written = pl.read_csv(path, schema={"a": pl.Float64, "b": pl.Float64, "c": pl.Float64}).to_numpy()
    assert written.shape == expected.shape
    assert np.array_equal(written, expected, equal_nan=True)
    handed = np.concatenate(blocks) if blocks else np.empty((0, 3))
    assert np.array_equal(handed, expected, equal_nan=True)
    assert writer.rows_written == len(rows)
