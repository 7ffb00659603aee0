"""``DIR/results.parquet``: one row per point and seed, appended as points finish.

Each append writes the whole table to a temporary file beside it and renames it over the table
(``os.replace``, atomic on POSIX): a sweep killed at any instant leaves the table of the last point
that finished, whole, never a torn file. Rewriting the table per point costs milliseconds at the
thousands of rows a sweep has (a point costs seconds), and keeps one file that any parquet reader
opens, rather than a directory of parts to merge. Columns: the varied dotted paths, ``seed``,
``status``, ``exit_code``, ``message``, every numeric metric, ``wall_s``, ``point_id``; rows of
different points may have different metric columns (a point with no contact has no ``hfcs_ratio``):
missing values are null.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import polars as pl

from teleop.results import ResultsError

TABLE = "results.parquet"
#: the columns every row has, first
LEADING = ("point_id", "seed", "status", "exit_code", "message")


def _cell(value: Any) -> Any:
    """A value as a parquet cell: numbers, text and booleans as they are, anything else as JSON."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return json.dumps(value, sort_keys=True)


class ResultsTable:
    def __init__(self, directory: Path) -> None:
        self.path = directory / TABLE
        self.frame = self._read() if self.path.exists() else pl.DataFrame()

    def _read(self) -> pl.DataFrame:
        try:
            frame = pl.read_parquet(self.path)
        except Exception as exc:  # noqa: BLE001 - polars raises several kinds for a file that is not parquet
            raise ResultsError(f"{self.path}: cannot be read as a sweep's results ({exc}); move it away to start afresh") from None
        if "point_id" not in frame.columns:
            raise ResultsError(f"{self.path}: has no point_id column: not a sweep's results")
        return frame

    @property
    def point_ids(self) -> set[str]:
        return set(self.frame["point_id"].to_list()) if self.frame.height else set()

    def append(self, rows: list[dict[str, Any]]) -> None:
        """Add rows and write the table (atomically) before returning."""
        if not rows:
            return
        new = pl.DataFrame([{key: _cell(value) for key, value in row.items()} for row in rows],
                           infer_schema_length=None)
        frame = pl.concat([self.frame, new], how="diagonal_relaxed") if self.frame.width else new
        leading = [c for c in LEADING if c in frame.columns]
        self.frame = frame.select(leading + [c for c in frame.columns if c not in leading])
        temporary = self.path.with_name(f".{TABLE}.{os.getpid()}.tmp")
        self.frame.write_parquet(temporary)
        os.replace(temporary, self.path)
