"""MCAP recordings (``telemetry.format: mcap``): the recorder process, and reading one back.

A recording holds the live view's channels (``teleop.live``: ``/teleop/master``, ``/teleop/slave``,
``/teleop/forces``, ``/teleop/contact``, ``/teleop/safety``, ``/sim/truth``, the fault log
``/teleop/faults`` as ``foxglove.Log``) at the recorded rate, one JSON message per channel per
recorded cycle, each message's log time the run's time (``time_s``) in nanoseconds, in
zstd-compressed chunks written by foxglove-sdk's MCAP writer. A metadata record ``teleop`` keeps
the telemetry's column order, so that :func:`load_mcap` gives back the table ``telemetry.csv``
would have held, value for value (a non-finite value is ``null`` in JSON, read back as NaN).

Why a process of its own (``python -m teleop.mcap_io record PATH``, started by
``teleop.telemetry.McapTelemetryWriter``, fed each block of raw doubles through a pipe): the
SDK logs one message per call, about a microsecond of Python and Rust each with the GIL held, and
a 10 kHz run makes six messages a cycle. In the loop's process that would hold the GIL longer than
the cycle itself; in its own process it runs on the other core and the loop's process only
writes the blocks to a pipe (without the GIL). The recorder ignores SIGINT and SIGTERM and
finishes the file when its input ends, so that a run stopped or killed still leaves a readable
recording, short of at most the block in flight and the chunk being filled.
"""

from __future__ import annotations

import io
import json
import os
import signal
import struct
import sys
from collections.abc import Iterator, Sequence
from typing import Any, BinaryIO

import numpy as np

from teleop.live import FAULT_TOPIC, KEY_COLUMNS, LOG_SCHEMA, SAFETY_STATE_NAMES, Group, channel_groups

#: the metadata record that keeps the column order
METADATA_NAME = "teleop"
#: a record on the recorder's pipe: one byte of kind, a little-endian uint64 of length, the payload.
#: kinds: H (the header: JSON of columns and force_scale, first), R (a block of rows, float64), F (a
#: fault: JSON of time_s and the foxglove.Log payload)
RECORD_HEAD = struct.Struct("<cQ")
#: messages per channel parsed at once when reading (bounds the memory of the raw JSON)
_PARSE_BATCH = 1 << 16


def send(pipe: BinaryIO, kind: bytes, payload: bytes | bytearray) -> None:
    """One record to the recorder (``RECORD_HEAD``)."""
    pipe.write(RECORD_HEAD.pack(kind, len(payload)))
    pipe.write(payload)


# -- writing: the recorder process -------------------------------------------------------------

def record(path: str, stream: BinaryIO) -> int:
    """Write the recording at ``path`` from the records on ``stream`` until it ends; 0 when it
    ended between records, 1 when inside one (that record is lost, the file still finished)."""
    import foxglove
    import polars as pl
    from foxglove.mcap import MCAPCompression, MCAPWriteOptions

    kind, header = _read_record(stream)
    if kind != b"H" or header is None:
        print(f"{path}: the recorder got no header", file=sys.stderr)
        return 1
    spec = json.loads(header)
    columns: list[str] = spec["columns"]
    force_scale = float(spec["force_scale"])
    groups = channel_groups(columns)
    width = len(columns)
    context = foxglove.Context()
    options = MCAPWriteOptions(compression=MCAPCompression.Zstd, profile="", compression_threads=0)
    writer = foxglove.open_mcap(path, allow_overwrite=True, context=context, writer_options=options)
    try:
        writer.write_metadata(METADATA_NAME, {"columns": json.dumps(columns), "force_scale": repr(force_scale)})
        channels = [foxglove.Channel(g.topic, schema=g.json_schema(), context=context).base for g in groups]
        log_channel = foxglove.Channel(FAULT_TOPIC, schema=LOG_SCHEMA, context=context).base
        selections = [_selection(g, force_scale) for g in groups]
        while True:
            kind, payload = _read_record(stream)
            if kind is None:
                return 0
            if payload is None:
                print(f"{path}: the recorder's input ended inside a record: its rows are lost", file=sys.stderr)
                return 1
            if kind == b"F":
                fault = json.loads(payload)
                log_channel.log(fault["log"].encode(), fault["time_ns"])
                continue
            rows = len(payload) // (8 * width)
            block = np.frombuffer(payload, dtype=np.float64).reshape(rows, width)
            frame = pl.DataFrame(block, schema=columns, orient="row")
            times = (frame.get_column("time_s") * 1e9).round().cast(pl.Int64).to_list()
            lines = []
            for selection in selections:
                out = io.BytesIO()
                frame.select(selection).write_ndjson(out)
                lines.append(out.getvalue().split(b"\n"))
            # row after row, every channel's message of a row together: in log-time order
            logs = [channel.log for channel in channels]
            for i, at in enumerate(times):
                for log, payloads in zip(logs, lines):
                    log(payloads[i], at)
    finally:
        writer.close()


def _selection(group: Group, force_scale: float) -> list[Any]:
    """The polars expressions of one group's message, field by field (``RowEncoder.encode``'s)."""
    import polars as pl

    selection: list[Any] = [pl.col(name) for name in (*KEY_COLUMNS, *group.columns)]
    selection += [(pl.col(column) * force_scale).alias(name) for name, column in group.scaled]
    if "safety_state" in group.columns:
        state = pl.col("safety_state")
        name = pl.when(state == 0).then(pl.lit(SAFETY_STATE_NAMES[0]))
        for code in sorted(SAFETY_STATE_NAMES)[1:]:
            name = name.when(state == code).then(pl.lit(SAFETY_STATE_NAMES[code]))
        selection.append(name.otherwise(pl.lit("unknown")).alias("safety_state_name"))
    return selection


def _read_record(stream: BinaryIO) -> tuple[bytes | None, bytes | None]:
    """The next record: (None, None) at the end of the input, (kind, None) if it ends inside one."""
    head = _read_exactly(stream, RECORD_HEAD.size)
    if not head:
        return None, None
    if len(head) < RECORD_HEAD.size:
        return b"?", None
    kind, length = RECORD_HEAD.unpack(head)
    payload = _read_exactly(stream, length)
    return (kind, payload) if len(payload) == length else (kind, None)


def _read_exactly(stream: BinaryIO, size: int) -> bytes:
    parts, left = [], size
    while left:
        part = stream.read(left)
        if not part:
            break
        parts.append(part)
        left -= len(part)
    return b"".join(parts)


# -- reading -----------------------------------------------------------------------------------

def mcap_header(path: str | os.PathLike[str]) -> list[str]:
    """The telemetry columns of a recording (its ``teleop`` metadata), as ``telemetry_header``."""
    from mcap.records import Metadata

    for record_ in _records(path):
        if isinstance(record_, Metadata) and record_.name == METADATA_NAME:
            return list(json.loads(record_.metadata["columns"]))
    raise ValueError(f"{os.fspath(path)}: no {METADATA_NAME!r} metadata record: not a teleop recording")


def load_mcap(path: str | os.PathLike[str], n_rows: int | None = None) -> dict[str, np.ndarray]:
    """A recording as ``{column: float64 array}``, rows in cycle order, the columns as
    ``telemetry.csv`` has them (``teleop.analysis.load_telemetry``'s table)."""
    import polars as pl
    from mcap.records import Channel, Message, Metadata

    columns: list[str] | None = None
    groups: dict[str, Group] = {}
    by_channel: dict[int, str] = {}
    pending: dict[str, list[bytes]] = {}
    parsed: dict[str, list[Any]] = {}

    def parse(topic: str) -> None:
        payloads = pending[topic]
        if payloads:
            fields = [*KEY_COLUMNS, *groups[topic].columns]
            frame = pl.read_ndjson(io.BytesIO(b"\n".join(payloads)), schema=dict.fromkeys(fields, pl.Float64))
            parsed[topic].append(frame.select(fields))
            pending[topic] = []

    for record_ in _records(path):
        if isinstance(record_, Metadata) and record_.name == METADATA_NAME:
            columns = list(json.loads(record_.metadata["columns"]))
            groups = {g.topic: g for g in channel_groups(columns)}
        elif isinstance(record_, Channel) and record_.topic in groups:
            by_channel[record_.id] = record_.topic
            pending.setdefault(record_.topic, [])
            parsed.setdefault(record_.topic, [])
        elif isinstance(record_, Message) and record_.channel_id in by_channel:
            topic = by_channel[record_.channel_id]
            pending[topic].append(record_.data)
            if len(pending[topic]) >= _PARSE_BATCH:
                parse(topic)
    if columns is None:
        raise ValueError(f"{os.fspath(path)}: no {METADATA_NAME!r} metadata record: not a teleop recording")
    for topic in list(pending):
        parse(topic)
    table: Any = None
    for topic in groups:
        frame = pl.concat(parsed[topic]) if parsed.get(topic) else pl.DataFrame(
            schema=dict.fromkeys([*KEY_COLUMNS, *groups[topic].columns], pl.Float64))
        table = frame if table is None else table.join(frame.drop("time_s"), on="cycle", how="full", coalesce=True)
    table = table.sort("cycle")
    if n_rows is not None:
        table = table.head(n_rows)
    return {name: table.get_column(name).to_numpy().astype(np.float64, copy=False) for name in columns}


def mcap_blocks(path: str | os.PathLike[str], columns: Sequence[str] | None = None, n_rows: int | None = None,
                first_row: int = 0, block_rows: int = 1 << 16) -> Iterator[dict[str, np.ndarray]]:
    """``teleop.analysis.telemetry_blocks`` of a recording: rows ``first_row`` up to ``n_rows``,
    ``block_rows`` at a time. The recording is read whole first (its channels are separate
    streams to be joined), so memory grows with the run, unlike a CSV's blocks."""
    table = load_mcap(path, n_rows)
    wanted = [name for name in table if columns is None or name in set(columns)]
    total = len(table["time_s"])
    for start in range(first_row, total, block_rows):
        yield {name: table[name][start:start + block_rows] for name in wanted}


def _records(path: str | os.PathLike[str]) -> Iterator[Any]:
    """Every record of the file, chunks decompressed; a file cut short (a crash) ends at its last
    whole chunk."""
    from mcap.exceptions import McapError
    from mcap.stream_reader import StreamReader

    with open(path, "rb") as fh:
        try:
            yield from StreamReader(fh).records
        except (McapError, EOFError, struct.error):
            return


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2 or args[0] != "record":
        print("usage: python -m teleop.mcap_io record PATH  (records from standard input)", file=sys.stderr)
        return 2
    # The run's process handles the signals and closes the pipe; the recorder then finishes the file.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    return record(args[1], sys.stdin.buffer)


if __name__ == "__main__":
    sys.exit(main())
