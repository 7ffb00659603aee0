"""The records a run's process sends to a helper process of its own through a pipe: the MCAP
recorder (``teleop.mcap_io``) and the live view's server (``teleop.live``).

A record is one byte of kind, a little-endian uint64 of length, then the payload. Kinds:
``H`` the header, first (JSON: ``columns``, ``force_scale``); ``R`` a block of telemetry rows, raw
float64 in column order; ``F`` a latched safety fault (JSON: ``time_ns`` and ``log``, the
foxglove.Log payload of ``teleop.live.fault_log``). The pipe's writes release the GIL, so the
run's process pays only for copying the bytes; the encoding happens on the other side.
"""

from __future__ import annotations

import json
import struct
from typing import IO, BinaryIO

RECORD_HEAD = struct.Struct("<cQ")
HEADER, ROWS, FAULT = b"H", b"R", b"F"


def send(pipe: IO[bytes], kind: bytes, payload: bytes | bytearray | memoryview) -> None:
    """One record to the pipe (not flushed)."""
    pipe.write(RECORD_HEAD.pack(kind, len(payload)))
    pipe.write(payload)


def header(columns: list[str], force_scale: float) -> bytes:
    return json.dumps({"columns": columns, "force_scale": force_scale}).encode()


def read_record(stream: BinaryIO) -> tuple[bytes | None, bytes | None]:
    """The next record: ``(None, None)`` at the end of the input, ``(kind, None)`` if it ends inside one."""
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
