"""MCAP recordings (``telemetry.format: mcap``): the recorder process, and reading one back.

A recording holds the live view's channels (``teleop.live``: ``/teleop/master``, ``/teleop/slave``,
``/teleop/forces``, ``/teleop/contact``, ``/teleop/safety``, ``/sim/truth``, the fault log
``/teleop/faults`` as ``foxglove.Log``) at the recorded rate, one JSON message per channel per
recorded cycle, each message's log time the run's time (``time_s``) in nanoseconds, in
zstd-compressed chunks written by foxglove-sdk's MCAP writer. A metadata record ``teleop`` keeps
the telemetry's column order, so that :func:`load_mcap` gives back the table ``telemetry.csv``
would have held, value for value (a non-finite value is ``null`` in JSON, read back as NaN).

Why a process of its own (``python -m teleop.mcap_io record PATH``, started by
``teleop.telemetry.McapTelemetryWriter``, fed each block of raw doubles through a pipe: ``teleop.pipe_records``):
the SDK logs one message per call, about a microsecond of Python and Rust each with the GIL held, and
a 10 kHz run makes six messages a cycle. In the loop's process that would hold the GIL longer than
the cycle itself; in its own process it runs on the other core and the loop's process only
writes the blocks to a pipe (without the GIL). The recorder ignores SIGINT and SIGTERM and
finishes the file when its input ends, so that a run stopped or killed still leaves a readable
recording, short of at most the block in flight and the chunk being filled.
"""

from __future__ import annotations

import functools
import io
import json
import os
import signal
import struct
import sys
from collections.abc import Iterator, Sequence
from typing import Any, BinaryIO

import numpy as np

from teleop.live import KEY_COLUMNS, Group, RecordPublisher, channel_groups
from teleop.pipe_records import HEADER, read_record

#: the metadata record that keeps the column order
METADATA_NAME = "teleop"
#: messages per channel parsed at once when reading (bounds the memory of the raw JSON)
_PARSE_BATCH = 1 << 16


# -- writing: the recorder process -------------------------------------------------------------

def record(path: str, stream: BinaryIO) -> int:
    """Write the recording at ``path`` from the records on ``stream`` until it ends; 0 when it
    ended between records, 1 when inside one (that record is lost, the file still finished)."""
    import foxglove
    from foxglove.mcap import MCAPCompression, MCAPWriteOptions

    kind, header = read_record(stream)
    if kind != HEADER or header is None:
        print(f"{path}: the recorder got no header", file=sys.stderr)
        return 1
    context = foxglove.Context()
    # zstd level 1 in this thread: a third less CPU than the default level for 5 % more bytes
    options = MCAPWriteOptions(compression=MCAPCompression.Zstd, profile="", compression_threads=0, compression_level=1)
    writer = foxglove.open_mcap(path, allow_overwrite=True, context=context, writer_options=options)
    try:
        spec = json.loads(header)  # the metadata first: a reader maps the channels by it
        writer.write_metadata(METADATA_NAME, {"columns": json.dumps(spec["columns"]),
                                              "force_scale": repr(float(spec["force_scale"]))})
        publisher = RecordPublisher(header, context)
        while True:
            kind, payload = read_record(stream)
            if kind is None:
                return 0
            if payload is None:
                print(f"{path}: the recorder's input ended inside a record: its rows are lost", file=sys.stderr)
                return 1
            publisher.publish(kind, payload)
    finally:
        writer.close()


# -- reading -----------------------------------------------------------------------------------
#
# The ``mcap`` package's readers parse each message record, and each entry of the message indexes,
# with a few Python calls per field: about 25 us a message, a minute for the 2.4 million messages
# of the paper's 40 s run. So the walk below frames the records itself (MCAP's framing: the magic,
# then records of an opcode byte, a uint64 length and the body; a Message's body a uint16 channel
# id, uint32 sequence, uint64 log and publish times, then the payload) and cuts each channel's
# payloads out of a chunk at the offsets its message index gives, with numpy, as one block of
# newline-separated JSON for polars. The package parses the rest: a chunk's fields and its
# decompression, the channel and metadata records. tests/test_mcap.py checks the result against
# the package's own reader.

_MAGIC = b"\x89MCAP0\r\n"
_RECORD = struct.Struct("<BQ")  # opcode, length
_MESSAGE_HEAD = 22  # channel id (2), sequence (4), log time (8), publish time (8)
_INDEX_HEAD = struct.Struct("<HI")  # a message index: channel id, bytes of (log time, offset) pairs
_CHANNEL_ID = struct.Struct("<H")
_NEWLINE = ord("\n")


def _walk(data: bytes, start: int) -> Iterator[tuple[int, int, int]]:
    """``(opcode, body start, body end)`` of each whole record of ``data`` from ``start``."""
    at, size, head = start, len(data), _RECORD.size
    while at + head <= size:
        opcode, length = _RECORD.unpack_from(data, at)
        body = at + head
        if body + length > size:
            return  # cut short (a crash): the records before it stand
        yield opcode, body, body + length
        at = body + length


def _indexed_payloads(chunk: np.ndarray, offsets: np.ndarray) -> bytes:
    """The payloads of the messages at ``offsets`` of a decompressed ``chunk``, each after a newline."""
    lengths = chunk[(offsets + 1)[:, None] + np.arange(8)].copy().view("<u8").ravel().astype(np.int64)
    begins = offsets + _RECORD.size + _MESSAGE_HEAD - 1  # each payload from the byte before it, made the newline
    sizes = offsets + _RECORD.size + lengths - begins
    placed = np.cumsum(sizes) - sizes  # where each lands in the result
    picked = chunk[np.arange(int(sizes.sum())) + np.repeat(begins - placed, sizes)]
    picked[placed] = _NEWLINE
    return picked.tobytes()


def _contents(path: str | os.PathLike[str]) -> Iterator[tuple[str, Any]]:
    """The file's ``("metadata", Metadata)``, ``("channel", Channel)`` and ``("messages", (channel
    id, newline-separated payloads, count))`` records, chunks decompressed, in file order; a file cut
    short ends at its last whole chunk."""
    from mcap.data_stream import ReadDataStream
    from mcap.exceptions import McapError
    from mcap.opcode import Opcode
    from mcap.records import Channel, Chunk, Metadata
    from mcap.stream_reader import get_chunk_data_stream

    def read(kind: Any, data: bytes, body: int, end: int) -> Any:
        return kind.read(ReadDataStream(io.BytesIO(data[body:end])))

    def unindexed(inner: bytes) -> Iterator[tuple[str, Any]]:  # a chunk without its indexes: record by record
        for kind, start, stop in _walk(inner, 0):
            if kind == Opcode.CHANNEL:
                yield "channel", read(Channel, inner, start, stop)
            elif kind == Opcode.MESSAGE:
                yield "messages", (_CHANNEL_ID.unpack_from(inner, start)[0], b"\n" + inner[start + _MESSAGE_HEAD:stop], 1)

    with open(path, "rb") as fh:
        data = fh.read()
    if not data.startswith(_MAGIC):
        raise ValueError(f"{os.fspath(path)}: not an MCAP file (no magic)")
    inner: bytes | None = None  # the latest chunk, decompressed
    indexed = True  # whether its messages came through its indexes
    channels: set[int] = set()  # the ids of the channel records yielded
    for opcode, body, end in _walk(data, len(_MAGIC)):
        if opcode == Opcode.MESSAGE_INDEX and inner is not None:
            channel_id, size = _INDEX_HEAD.unpack_from(data, body)
            if channel_id not in channels:  # a channel new in this chunk: its record is in the chunk
                for kind, start, stop in _walk(inner, 0):
                    if kind == Opcode.CHANNEL:
                        channel = read(Channel, inner, start, stop)
                        if channel.id not in channels:
                            channels.add(channel.id)
                            yield "channel", channel
            entries = np.frombuffer(data, dtype="<u8", count=size // 8, offset=body + _INDEX_HEAD.size)
            if entries.size:
                yield "messages", (channel_id, _indexed_payloads(np.frombuffer(inner, np.uint8),
                                                                 entries[1::2].astype(np.int64)), entries.size // 2)
            indexed = True
            continue
        if not indexed and inner is not None:
            yield from unindexed(inner)
        indexed = True
        if opcode == Opcode.METADATA:
            yield "metadata", read(Metadata, data, body, end)
        elif opcode == Opcode.CHANNEL:
            channel = read(Channel, data, body, end)
            channels.add(channel.id)
            yield "channel", channel
        elif opcode == Opcode.CHUNK:
            try:
                stream, length = get_chunk_data_stream(read(Chunk, data, body, end))
                inner = stream.read(length)
            except (McapError, ValueError, struct.error, EOFError):  # a damaged chunk: a crash's last one
                return
            indexed = False
        elif opcode == Opcode.FOOTER:
            return
    if not indexed and inner is not None:
        yield from unindexed(inner)


def mcap_header(path: str | os.PathLike[str]) -> list[str]:
    """The telemetry columns of a recording (its ``teleop`` metadata), as ``telemetry_header``."""
    for kind, item in _contents(path):
        if kind == "metadata" and item.name == METADATA_NAME:
            return list(json.loads(item.metadata["columns"]))
    raise ValueError(f"{os.fspath(path)}: no {METADATA_NAME!r} metadata record: not a teleop recording")


def load_mcap(path: str | os.PathLike[str], n_rows: int | None = None) -> dict[str, np.ndarray]:
    """A recording as ``{column: float64 array}``, rows in cycle order, the columns as
    ``telemetry.csv`` has them (``teleop.analysis.load_telemetry``'s table). The latest table read
    is kept (read-only arrays), since ``teleop report`` reads a recording several times over (its
    check, the metrics' passes, the plots): a file changed since is read again."""
    stat = os.stat(path)
    table = _load_cached(os.path.abspath(path), stat.st_mtime_ns, stat.st_size)
    return {name: values[:n_rows] for name, values in table.items()}


@functools.lru_cache(maxsize=1)
def _load_cached(path: str, mtime_ns: int, size: int) -> dict[str, np.ndarray]:
    table = _load(path)
    for values in table.values():
        values.flags.writeable = False
    return table


def _load(path: str) -> dict[str, np.ndarray]:
    import polars as pl

    columns: list[str] | None = None
    groups: dict[str, Group] = {}
    by_channel: dict[int, str] = {}
    pending: dict[str, list[bytes]] = {}
    counts: dict[str, int] = {}
    parsed: dict[str, list[Any]] = {}

    def parse(topic: str) -> None:
        if pending[topic]:
            fields = [*KEY_COLUMNS, *groups[topic].columns]
            frame = pl.read_ndjson(io.BytesIO(b"".join(pending[topic]).lstrip(b"\n")),
                                   schema=dict.fromkeys(fields, pl.Float64))
            parsed[topic].append(frame.select(fields))
            pending[topic], counts[topic] = [], 0

    for kind, item in _contents(path):
        if kind == "messages":
            topic = by_channel.get(item[0])
            if topic is not None:
                pending[topic].append(item[1])
                counts[topic] += item[2]
                if counts[topic] >= _PARSE_BATCH:
                    parse(topic)
        elif kind == "metadata" and item.name == METADATA_NAME:
            columns = list(json.loads(item.metadata["columns"]))
            groups = {g.topic: g for g in channel_groups(columns)}
        elif kind == "channel" and item.topic in groups and item.id not in by_channel:
            by_channel[item.id] = item.topic
            pending.setdefault(item.topic, [])
            counts.setdefault(item.topic, 0)
            parsed.setdefault(item.topic, [])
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
    return {name: table.get_column(name).to_numpy().astype(np.float64, copy=True) for name in columns}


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
