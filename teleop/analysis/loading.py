"""Reading telemetry, a CSV file or an MCAP recording (``teleop.mcap_io``): whole
(:func:`load_telemetry`) or block after block (:func:`telemetry_blocks`, in memory that does not
grow with the file)."""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

#: Bytes of a telemetry file parsed at a time by :func:`telemetry_blocks` (about 45 000 rows of
#: the paper's 22 columns): memory for one block, whatever the file's length.
BLOCK_BYTES = 1 << 24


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
    """A telemetry CSV file block after block: ``{column: float64 array}`` of consecutive rows.

    Rows ``first_row`` up to ``n_rows`` (None: the end), about ``block_bytes`` of the file at a
    time (default :data:`BLOCK_BYTES`), read as :func:`load_telemetry` reads them (the same parser, the same values);
    ``columns``: only those (the others are not converted). Memory: one block, whatever the
    file's length; the rows before ``first_row`` are counted, not parsed.
    """
    import polars as pl

    if os.fspath(path).endswith(".mcap"):
        yield from _mcap().mcap_blocks(path, columns, n_rows, first_row)
        return
    names = telemetry_header(path)
    wanted = names if columns is None else [name for name in names if name in set(columns)]
    positions = [names.index(name) for name in wanted]  # a header-less read selects by position
    schema = dict.fromkeys(names, pl.Float64)
    block_bytes = BLOCK_BYTES if block_bytes is None else block_bytes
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
                yield {name: frame.get_column(name).to_numpy().astype(np.float64, copy=False) for name in wanted}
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
