"""Results directories: where a run, a report or a study writes, and the rules that keep results safe.

- A directory that already holds results is never written into: the tools refuse it unless told
  ``--force``, and ``--force`` replaces only a previous result of the same kind (a run's directory
  holds ``config.resolved.yaml``), emptied first, so that two runs' files never mix. A directory
  that holds anything else is refused even then: ``--force`` must never delete a user's files.
- Before a run, the telemetry it will write is estimated; a run that cannot fit on the disk is
  refused, naming both figures, and one above ``LARGE_TELEMETRY_BYTES`` is announced.
- ``teleop report`` checks that a recorded ``telemetry.csv`` is whole (no partial last row, as many
  rows as the run recorded) before its metrics replace the run's own.

Every refusal is a ``ResultsError`` whose message names the option or file and the rule.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from pathlib import Path

#: telemetry above this size is announced before the run starts
LARGE_TELEMETRY_BYTES = 1_000_000_000
#: the most bytes one telemetry value takes in the CSV (a full-precision double: ``-1.2345678901234567e-300,``)
BYTES_PER_VALUE = 25
#: the file a run writes first, which marks its directory as a run's
RUN_MARKER = "config.resolved.yaml"


class ResultsError(Exception):
    """A results directory or file the tools refuse; the message says which and why."""


def prepare_output_dir(out: Path, *, option: str, force: bool, marker: str, what: str) -> None:
    """Make ``out`` an empty, writable directory for a new result, or raise ``ResultsError``.

    ``marker``: the file that marks a previous result of this kind (``--force`` replaces only such a
    directory); ``what``: how to call that result in messages ("run", "study", "report").
    """
    if out.exists() and not out.is_dir():
        raise ResultsError(f"{option} {out}: is a file, not a directory")
    if out.is_dir():
        try:
            contents = sorted(p.name for p in out.iterdir())
        except OSError as exc:
            raise ResultsError(f"{option} {out}: cannot read the directory: {exc.strerror or exc}") from None
        if contents:
            listed = ", ".join(contents[:4]) + (", ..." if len(contents) > 4 else "")
            if not force:
                raise ResultsError(f"{option} {out}: already holds files ({listed}); a {what} never overwrites "
                                   f"results: pass --force to replace that {what}, or give another directory with --out")
            if marker not in contents:
                raise ResultsError(f"{option} {out}: holds files that are not a {what}'s ({listed}; no {marker}); "
                                   f"--force replaces only a previous {what}: give another directory with --out")
            try:
                shutil.rmtree(out)
            except OSError as exc:
                raise ResultsError(f"{option} {out}: cannot remove the previous {what}: {exc.strerror or exc}") from None
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass  # as root, os.access says yes to a read-only file system: only a real write tells
    except OSError as exc:
        raise ResultsError(f"{option} {out}: cannot write there: {exc.strerror or exc}") from None


def telemetry_bytes(rows: int, columns: int) -> int:
    """An upper bound on the size of a telemetry CSV of ``rows`` rows and ``columns`` columns."""
    return (rows + 1) * columns * BYTES_PER_VALUE


def check_disk_space(out: Path, needed_bytes: int, what: str) -> str | None:
    """Refuse (``ResultsError``) a result that cannot fit on ``out``'s file system; return a
    warning for one above ``LARGE_TELEMETRY_BYTES``, else None."""
    free = shutil.disk_usage(out).free
    if needed_bytes > free:
        raise ResultsError(f"{what} needs up to {_size(needed_bytes)}, and {out} has {_size(free)} free: shorten "
                           "duration_s, record every Nth cycle (telemetry.decimation) or turn telemetry off "
                           "(telemetry.enabled: false)")
    if needed_bytes > LARGE_TELEMETRY_BYTES:
        return f"{what} will take up to {_size(needed_bytes)} ({_size(free)} free on {out})"
    return None


def _size(n_bytes: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if n_bytes < 1000 or unit == "TB":
            return f"{n_bytes:.0f} {unit}" if unit == "B" else f"{n_bytes:.1f} {unit}"
        n_bytes /= 1000
    raise AssertionError  # unreachable


def check_telemetry(path: Path, expected_rows: int | None) -> tuple[str | None, int]:
    """(what is wrong with a recorded telemetry CSV, or None if it is whole; how many whole rows it has).

    ``expected_rows``: how many rows the run wrote (its ``metrics.json``'s ``telemetry_rows``), if known.
    """
    size = path.stat().st_size
    with path.open("rb") as fh:
        header = fh.readline()
        if not header.endswith(b"\n"):
            return "has no complete header line", 0
        columns = header.count(b",") + 1
        rows = 0
        tail = b""
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            rows += chunk.count(b"\n")
            tail = (tail + chunk)[-65536:]
    if size > len(header) and not tail.endswith(b"\n"):
        return "ends in a partial row (the run stopped while writing it)", rows
    if rows == 0:
        return "has a header and no rows", 0
    last = tail.rstrip(b"\n").rsplit(b"\n", 1)[-1]
    if last.count(b",") + 1 != columns:
        return f"its last row has {last.count(b',') + 1} fields for {columns} columns", rows - 1
    if expected_rows is not None and rows != expected_rows:
        return f"has {rows} rows, and the run wrote {expected_rows}", rows
    return None, rows


def expected_rows(cycles: int, decimation: int) -> int:
    """Rows a run of ``cycles`` cycles records when it keeps every ``decimation``-th (cycles 0, N, 2N, ...)."""
    return math.ceil(cycles / decimation) if cycles > 0 else 0


def same_path(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return a.resolve() == b.resolve()
