"""Telemetry: every signal of the cycle, to a CSV file that common robotics tools open (or an MCAP
recording, ``McapTelemetryWriter``, below).

Format (``telemetry.csv``): one header line of column names (units in the names, SI), then one
row per recorded cycle, comma-separated, floats at full precision, ``NaN`` for missing values.
PlotJuggler ("Load CSV", time column ``time_s``), pandas/polars, MATLAB and spreadsheets read it
as is. The columns are listed in the README.

Speed and safety: the control loop packs each row's values as doubles into a preallocated buffer
(``struct``, the cheapest conversion of Python floats there is, and the row's float objects can be
freed at once). Every ``block_rows`` rows the buffer is handed to a writer thread, which views it as
an array and has polars format it into a scratch file beside the CSV (``telemetry.csv.part``), which
it then appends to the CSV with one ``copy_file_range``. Both run in native code without the GIL, so
formatting overlaps the loop on the second core. Handing polars the open Python file instead made it
call the file's ``write`` with the GIL held for each piece: the control loop waited for the GIL up
to 4 ms at each block (a missed deadline on the wall clock) and lockstep ran a third slower. A
crash loses at most the block being filled and the one being appended. The writer's thread also
hands each block it has written to ``on_block`` (``teleop run``: ``teleop.analysis.RecordedMetrics``,
so that the run's metrics need not read the file back).

A sweep's point keeps no telemetry, only its metrics (``teleop sweep`` without ``--keep-telemetry``):
``MemoryTelemetryWriter`` keeps the blocks as they are, doubles, and hands them to the metrics
(``teleop.analysis.metrics_of_blocks``) with no file, no formatting and no parse: CPU that a file
costs beside the loop (on a second core, which the other workers of a sweep need).
"""

from __future__ import annotations

import io
import os
import queue
import shutil
import struct
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from teleop import pipe_records


class TelemetryWriter:
    #: whether the blocks are written by a thread of their own (False: kept at once, by the loop's)
    threaded = True

    def __init__(self, path: Path, columns: list[str], block_rows: int = 4096,
                 on_block: Callable[[np.ndarray], None] | None = None) -> None:
        self.path = Path(path)
        self.columns = list(columns)
        self.block_rows = block_rows
        #: called with each block written, ``(rows, columns)`` doubles, on the thread that wrote it
        #: (``teleop.analysis.RecordedMetrics.add_rows``: the metrics without reading the file back)
        self.on_block = on_block
        self.rows_written = 0
        self._width = len(self.columns)
        self._pack_row = struct.Struct(f"{self._width}d").pack_into
        self._row_bytes = 8 * self._width
        self._block_bytes = block_rows * self._row_bytes
        self._buffer = self._new_buffer()  # the block being filled, row after row
        self._filled = 0  # bytes of it filled
        self._queue: queue.Queue[tuple[int, np.ndarray] | None] = queue.Queue(maxsize=64)
        self._error: BaseException | None = None
        self._closed = False
        self._open()
        self._thread: threading.Thread | None = None
        if self.threaded:
            self._ready = threading.Event()
            self._thread = threading.Thread(target=self._write_blocks, name="telemetry-writer", daemon=True)
            self._thread.start()
            self._ready.wait()  # warmed up (_warm_up): the loop, which starts next, is not kept waiting

    def append(self, row: list[float] | tuple[float, ...]) -> None:
        """Record ``row``, one value per column (the values are copied: ``row`` may be reused)."""
        filled = self._filled
        try:
            self._pack_row(self._buffer, filled, *row)
        except struct.error as exc:
            raise ValueError(f"telemetry row of {len(row)} values for {self._width} columns: {exc}") from exc
        filled += self._row_bytes
        self._filled = filled
        if filled >= self._block_bytes:
            self.flush()

    def flush(self) -> None:
        """Hand the rows gathered so far to the writer thread."""
        if self._error is not None:
            raise RuntimeError(f"telemetry writer failed: {self._error}") from self._error
        filled = self._filled
        if filled:
            block = self._buffer[:filled]  # the rows of a partial block only
            self._buffer = self._new_buffer()
            self._filled = 0
            rows = filled // self._row_bytes
            if self._thread is None:
                self._keep_block(rows, block)
            else:
                self._queue.put((rows, block))

    def _new_buffer(self) -> np.ndarray:
        # not bytearray(n): that zeroes the whole block at once (0.7 MB of sim_mva's 22 columns),
        # faulting its pages in, 1-2 ms here of the cycle that hands a block over (a late cycle
        # every 4 s at 1 kHz); np.empty leaves them to fault in one at a time as rows are packed
        return np.empty(self._block_bytes, dtype=np.uint8)

    def close(self) -> None:
        """Write everything still buffered and close the file. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self.flush()
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join()
        self._finish()
        if self._error is not None:
            raise RuntimeError(f"telemetry writer failed: {self._error}") from self._error

    def _write_blocks(self) -> None:
        _lower_this_threads_priority()
        try:
            self._warm_up()
        except BaseException as exc:  # surfaced to the loop at its first flush
            self._error = exc
        finally:
            self._ready.set()
        while True:
            item = self._queue.get()
            if item is None:
                return
            try:
                self._keep_block(*item)
            except BaseException as exc:  # surfaced to the loop at its next flush
                self._error = exc
                return

    def _keep_block(self, rows: int, data: np.ndarray) -> None:
        self._write_block(rows, data)
        self.rows_written += rows
        if self.on_block is not None:
            self.on_block(np.frombuffer(data, dtype=np.float64).reshape(rows, self._width))

    # -- the format: the CSV file here, telemetry.mcap in McapTelemetryWriter ------------------
    def _open(self) -> None:
        self._part_path = self.path.with_name(self.path.name + ".part")
        self._file = open(self.path, "wb")
        self._file.write((",".join(self.columns) + "\n").encode())
        self._file.flush()

    def _warm_up(self) -> None:
        """On the writer's thread, before the loop: a row written as a block is, to the scratch file
        only. polars' first write does once-only work holding the GIL (1.4 ms, while the loop waited
        for it at the first block) and starts its pools' threads, which inherit this one's nice."""
        self._format_to_part(np.zeros((1, self._width)))

    def _write_block(self, rows: int, data: np.ndarray) -> None:
        """The writer thread's work on one block (``rows`` rows of doubles)."""
        self._format_to_part(np.frombuffer(data, dtype=np.float64).reshape(rows, self._width))
        _append_file(self._part_path, self._file)

    def _format_to_part(self, block: np.ndarray) -> None:
        """``block``'s rows, formatted by polars into the scratch file (replacing what it held)."""
        # from columns, not rows: polars takes a row-major array apart holding the GIL, 3 ms a block
        # that the control loop waited for (a late cycle at every block on the wall clock); a
        # column-major copy is taken in a tenth of that
        frame = pl.DataFrame(np.ascontiguousarray(block.T), schema=self.columns, orient="col")
        frame.write_csv(self._part_path, include_header=False, float_precision=None, null_value="NaN")

    def _finish(self) -> None:
        self._file.close()
        self._part_path.unlink(missing_ok=True)

    def __enter__(self) -> TelemetryWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


#: how far below the control loop's priority (nice) the writer's thread runs: where the cores are all
#: busy (a rig beside the host on two cores), the loop and the rig go first and the formatting waits
WRITER_NICE = 10


def _lower_this_threads_priority() -> None:
    """Raise the calling thread's nice value by ``WRITER_NICE`` (Linux: each thread has its own;
    raising it needs no privilege). The threads polars starts for its first write (its pools, made
    on first use) inherit it: on two cores a CSV block's 4 ms of formatting on both pools' threads
    had delayed the control loop and the rig by a period or more. Where that is not possible,
    nothing changes."""
    try:
        thread = threading.get_native_id()
        nice = os.getpriority(os.PRIO_PROCESS, thread)
        os.setpriority(os.PRIO_PROCESS, thread, min(19, nice + WRITER_NICE))
    except (AttributeError, OSError):
        pass


class MemoryTelemetryWriter(TelemetryWriter):
    """The telemetry kept in memory (8 bytes a value), as the blocks of doubles the loop fills, for
    its metrics and nothing else: no file, no thread; ``path`` only names it. :meth:`blocks` gives
    them as ``teleop.analysis.telemetry_blocks`` gives a file's: the same rows in the same blocks of
    the same values (a CSV holds each double at full precision), so that
    ``teleop.analysis.metrics_of_blocks`` of it are the metrics of the file, to the last bit."""

    threaded = False

    def __init__(self, path: Path, columns: list[str], block_rows: int = 4096) -> None:
        self._blocks: list[np.ndarray] = []  # (rows, columns) each, in order
        super().__init__(path, columns, block_rows)

    def _open(self) -> None:
        pass

    def _write_block(self, rows: int, data: np.ndarray) -> None:
        self._blocks.append(np.frombuffer(data, dtype=np.float64).reshape(rows, self._width))

    def _finish(self) -> None:
        pass

    def blocks(self, columns: Sequence[str] | None = None, n_rows: int | None = None,
               first_row: int = 0) -> Iterator[dict[str, np.ndarray]]:
        """Rows ``first_row`` up to ``n_rows`` (None: all) of ``columns`` (None: all), in the blocks of
        ``teleop.analysis.telemetry_blocks`` (``teleop.analysis.block_rows`` rows each)."""
        from teleop.analysis import block_rows, row_blocks

        wanted = [(name, i) for i, name in enumerate(self.columns) if columns is None or name in set(columns)]
        stop = self.rows_written if n_rows is None else min(n_rows, self.rows_written)

        def parts() -> Iterator[tuple[int, dict[str, np.ndarray]]]:
            at = 0
            for block in self._blocks:
                start, end = max(first_row - at, 0), min(stop - at, len(block))
                if start < end:
                    yield end - start, {name: block[start:end, i] for name, i in wanted}
                at += len(block)

        return row_blocks(parts(), block_rows(self._width))

    def table(self, n_rows: int | None = None) -> dict[str, np.ndarray]:
        """The whole table (its first ``n_rows`` rows), ``{column: float64 array}``, as
        ``teleop.analysis.load_telemetry`` reads a file."""
        whole = (np.concatenate(self._blocks) if self._blocks else np.empty((0, self._width)))[:n_rows]
        return {name: np.ascontiguousarray(whole[:, i]) for i, name in enumerate(self.columns)}


def _append_file(source: Path, target: io.BufferedWriter) -> None:
    """Append the whole of ``source`` to ``target`` (flushed, at its end), in the kernel where it can."""
    with open(source, "rb") as src:
        size = os.fstat(src.fileno()).st_size
        copied = 0
        try:  # Linux; elsewhere, or on a file system without it, a buffered copy
            while copied < size:
                done = os.copy_file_range(src.fileno(), target.fileno(), size - copied)
                if done == 0:
                    break
                copied += done
        except (AttributeError, OSError):
            if copied:
                raise
        if copied < size:
            src.seek(copied)
            shutil.copyfileobj(src, target, 1 << 20)
            target.flush()


class McapTelemetryWriter(TelemetryWriter):
    """``telemetry.mcap`` (``telemetry.format: mcap``): the same blocks, handed by the writer thread
    to a recorder process (``teleop.mcap_io``) through a pipe, as raw doubles; the pipe's writes
    release the GIL, and the JSON encoding and the SDK's per-message calls run in that process,
    not in the loop's (``teleop.mcap_io`` says why). ``faults``: the supervisor's fault list, each
    new entry sent after the block it came with, and at close."""

    def __init__(self, path: Path, columns: list[str], block_rows: int = 4096, force_scale: float = 1.0,
                 faults: Sequence[Any] = (), on_block: Callable[[np.ndarray], None] | None = None) -> None:
        self.force_scale = force_scale
        self.faults = faults
        self._faults_sent = 0
        super().__init__(path, columns, block_rows, on_block)

    def _open(self) -> None:
        self._process = subprocess.Popen([sys.executable, "-m", "teleop.mcap_io", "record", str(self.path)],
                                         stdin=subprocess.PIPE)
        assert self._process.stdin is not None
        self._pipe = self._process.stdin
        pipe_records.send(self._pipe, pipe_records.HEADER, pipe_records.header(self.columns, self.force_scale))

    def _warm_up(self) -> None:
        """Nothing to warm up: the recorder's process formats the blocks, not this thread."""

    def _write_block(self, rows: int, data: np.ndarray) -> None:
        pipe_records.send(self._pipe, pipe_records.ROWS, data)
        self._send_faults()
        self._pipe.flush()

    def _send_faults(self) -> None:
        from teleop.live import send_new_faults

        self._faults_sent = send_new_faults(self._pipe, self.faults, self._faults_sent)

    def _finish(self) -> None:
        try:
            if self._error is None:
                self._send_faults()
            self._pipe.close()
        except OSError as exc:  # the recorder died: its exit status says more
            self._error = self._error or exc
        code = self._process.wait()
        if code != 0 and self._error is None:
            self._error = RuntimeError(f"the MCAP recorder of {self.path} exited with status {code}")
