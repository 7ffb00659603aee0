"""The telemetry file's writer thread (teleop.telemetry.TelemetryWriter) runs below the control loop:
where the cores are all busy, the loop (and a rig beside it) go first and the formatting waits."""

from __future__ import annotations

import threading
from pathlib import Path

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
