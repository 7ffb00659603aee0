"""Reading telemetry, a CSV file or an MCAP recording (``teleop.mcap_io``): whole
(:func:`load_telemetry`) or block after block (:func:`telemetry_blocks`, in memory that does not
grow with the file).

The blocks are cut by rows, not by bytes: :func:`block_rows` rows each, counted from the first row
read, whatever the source (:func:`row_blocks`). The metrics' sums are taken block by block
(``teleop.analysis.streaming``), so where the blocks are cut sets their last bits: cut by rows, a
CSV file, an MCAP recording and telemetry kept in memory (``teleop.telemetry.MemoryTelemetryWriter``:
a sweep's point) give the same blocks of the same values, hence the same metrics to the last bit
(the CSV holds each value at full precision, which reads back exactly)."""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator, Sequence
from typing import Any

import numpy as np

#: The size of a block of :func:`telemetry_blocks`, as float64 values of every column (about
#: 95 000 rows of the paper's 22 columns; :func:`block_rows`), and of the pieces of a CSV file read
#: at a time: memory for a block or two, whatever the file's length.
BLOCK_BYTES = 1 << 24

#: The most of a CSV file's text parsed at a time (:func:`telemetry_blocks`; the blocks it gives
#: are cut by rows all the same). A piece's text, its copies and the parser's buffers take several
#: times its size: 16 MB pieces cost 70-80 MB more at the peak than 1 MB ones, for the same time.
CSV_PIECE_BYTES = 1 << 20


def block_rows(width: int, block_bytes: int | None = None) -> int:
    """Rows of a block of a table of ``width`` columns (all of the source's, not only those read):
    ``block_bytes`` (default :data:`BLOCK_BYTES`, read at the call) of float64 values, at least one row."""
    return max(1, (BLOCK_BYTES if block_bytes is None else block_bytes) // (8 * max(1, width)))


def row_blocks(parts: Iterable[tuple[int, dict[str, np.ndarray]]], rows: int) -> Iterator[dict[str, np.ndarray]]:
    """Consecutive rows given in ``parts`` (``(row count, {column: array})``, of any sizes), as blocks
    of ``rows`` rows (the last one fewer), each column a C-contiguous float64 array: the same
    blocks, to the last bit, whatever the parts were (numpy sums a strided array in another order)."""
    pending: list[dict[str, np.ndarray]] = []
    have = 0
    names: list[str] | None = None
    for count, part in parts:
        if count <= 0:
            continue
        names = list(part) if names is None else names
        pending.append(part)
        have += count
        if have >= rows:
            joined = _joined(pending, names)
            full = have - have % rows
            for start in range(0, full, rows):
                yield {name: joined[name][start:start + rows] for name in names}
            pending = [{name: joined[name][full:] for name in names}] if have > full else []
            have -= full
    if have and names is not None:
        yield _joined(pending, names)


def _joined(parts: list[dict[str, np.ndarray]], names: list[str]) -> dict[str, np.ndarray]:
    if len(parts) == 1:
        return {name: np.ascontiguousarray(parts[0][name], dtype=np.float64) for name in names}
    return {name: np.concatenate([part[name] for part in parts]).astype(np.float64, copy=False) for name in names}


def load_telemetry(path: str | os.PathLike[str], n_rows: int | None = None) -> dict[str, np.ndarray]:
    """Read a telemetry CSV file into ``{column name: float64 array}``.

    The first line holds the column names; every other line one recorded control cycle. Every
    column is returned as ``float64`` (``cycle`` and ``contact`` included; they are exact in
    float64). ``NaN``/``nan``, ``inf`` and empty fields are read as NaN (empty) or the IEEE value.
    Uses polars' multithreaded CSV reader (400k rows x 30 columns in well under a second); falls
    back to numpy if polars is not installed. ``n_rows``: read only the first rows (the whole
    ones of a truncated recording, ``teleop report --out``).
    """
    path = os.fspath(path)
    if path.endswith(".mcap"):  # an MCAP recording (telemetry.format: mcap)
        return _mcap().load_mcap(path, n_rows)
    names = telemetry_header(path)
    try:
        import polars as pl
    except ImportError:  # pragma: no cover - polars is a declared dependency
        data = np.genfromtxt(path, delimiter=",", skip_header=1, dtype=np.float64, max_rows=n_rows,
                             missing_values=("", "NaN", "nan"), filling_values=np.nan)
        data = np.atleast_2d(data) if data.size else np.empty((0, len(names)))
        return {name: np.ascontiguousarray(data[:, i]) for i, name in enumerate(names)}
    # A fixed all-Float64 schema: no type inference (a column that is empty for its first rows
    # would otherwise be inferred as text). Empty fields are nulls, which to_numpy() makes NaN.
    frame = pl.read_csv(path, has_header=True, schema=dict.fromkeys(names, pl.Float64), n_rows=n_rows)
    return {name: frame.get_column(name).to_numpy().astype(np.float64, copy=False)
            for name in names}


def telemetry_header(path: str | os.PathLike[str]) -> list[str]:
    """The column names of a telemetry CSV file (its first line); ``ValueError`` if it has none or
    names a column twice."""
    path = os.fspath(path)
    if path.endswith(".mcap"):
        return _mcap().mcap_header(path)
    with open(path, encoding="utf-8", newline="") as fh:
        header = fh.readline().strip().lstrip("\ufeff")
    if not header:
        raise ValueError(f"{path}: empty telemetry file (no header line)")
    names = [name.strip() for name in header.split(",")]
    if len(set(names)) != len(names):
        raise ValueError(f"{path}: duplicate column names in the header")
    return names


def telemetry_blocks(path: str | os.PathLike[str], columns: Sequence[str] | None = None,
                     n_rows: int | None = None, first_row: int = 0,
                     block_bytes: int | None = None) -> Iterator[dict[str, np.ndarray]]:
    """A telemetry file block after block: ``{column: float64 array}`` of consecutive rows.

    Rows ``first_row`` up to ``n_rows`` (None: the end), :func:`block_rows` at a time (``block_bytes``:
    their size, default :data:`BLOCK_BYTES`), read as :func:`load_telemetry` reads them (the same
    parser, the same values); ``columns``: only those (the others are not converted). Memory: a block
    or two, whatever the file's length; the rows before ``first_row`` are counted, not parsed.
    """
    names = telemetry_header(path)
    rows = block_rows(len(names), block_bytes)
    parts: Iterator[tuple[int, dict[str, np.ndarray]]]
    if os.fspath(path).endswith(".mcap"):
        parts = ((_rows_of(part), part) for part in _mcap().mcap_blocks(path, columns, n_rows, first_row, block_rows=rows))
    else:
        parts = _csv_parts(path, names, columns, n_rows, first_row, block_bytes)
    yield from row_blocks(parts, rows)


def _rows_of(part: dict[str, np.ndarray]) -> int:
    """Rows of a block (none without columns)."""
    return len(next(iter(part.values()))) if part else 0


def _csv_parts(path: str | os.PathLike[str], names: list[str], columns: Sequence[str] | None,
               n_rows: int | None, first_row: int,
               block_bytes: int | None) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
    """The rows of a CSV file, parsed a piece of ``block_bytes`` (at most :data:`CSV_PIECE_BYTES`)
    of the file at a time (whole lines)."""
    import polars as pl

    wanted = names if columns is None else [name for name in names if name in set(columns)]
    positions = [names.index(name) for name in wanted]  # a header-less read selects by position
    schema = dict.fromkeys(names, pl.Float64)
    block_bytes = min(BLOCK_BYTES if block_bytes is None else block_bytes, CSV_PIECE_BYTES)
    skip = first_row
    left = None if n_rows is None else max(0, n_rows - first_row)
    with open(path, "rb") as fh:
        fh.readline()
        tail = b""
        while left is None or left > 0:
            chunk = fh.read(block_bytes)
            data = tail + chunk
            if chunk:  # whole lines only; the rest waits for the next chunk
                cut = data.rfind(b"\n") + 1
                data, tail = data[:cut], data[cut:]
            if skip and data:
                lines = _line_count(data)
                if skip >= lines:
                    skip -= lines
                    data = b""
                else:
                    data, skip = data[_after_line(data, skip):], 0
            if left is not None and data and _line_count(data) > left:
                data = data[:_after_line(data, left)]
            if data and not data.isspace():
                frame = pl.read_csv(data, has_header=False, schema=schema, columns=positions)
                if left is not None:
                    left -= frame.height
                yield frame.height, {name: frame.get_column(name).to_numpy().astype(np.float64, copy=False)
                                     for name in wanted}
            if not chunk:
                return


def _mcap() -> Any:
    """teleop.mcap_io, the reader of MCAP recordings (imported only for one)."""
    from teleop import mcap_io

    return mcap_io


def _line_count(data: bytes) -> int:
    """Lines in ``data``, a last one without its newline included."""
    return data.count(b"\n") + (0 if data.endswith(b"\n") else 1)


def _after_line(data: bytes, lines: int) -> int:
    """The offset in ``data`` just after its first ``lines`` lines."""
    at = -1
    for _ in range(lines):
        at = data.index(b"\n", at + 1)
    return at + 1
