"""The paper's metrics (Cheng & Tavakoli, Table 4 / Table 5) of a telemetry table or file, and
their keys (:func:`metric_keys`, read off the dict :func:`compute_metrics` returns).

:func:`compute_metrics` returns plain Python ``float``/``int`` values with ``float('nan')`` where a
metric is undefined (no contact, no heart position, too short a window).
"""

from __future__ import annotations

import functools
import os
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np

from teleop.analysis.compensation import _columns
from teleop.analysis.loading import block_rows, telemetry_blocks, telemetry_header
from teleop.analysis.streaming import Blocks, MetricsAccumulator, _span_amplitude, _streamed_sinusoid_amplitude


def compute_metrics(table: Mapping[str, Any] | Any, force_scale: float, axis: str = "x",
                    heart_frequency_rad_s: float | None = None,
                    heart_amplitude_m: float | None = None,
                    wall_s: float | None = None) -> dict[str, float | int]:
    """The paper's metrics from a telemetry table (``{column: array}``, see :func:`load_telemetry`).

    ``force_scale`` is ``k_f``; ``axis`` the switched axis (the paper's simulation: ``"x"``).
    "Firm contact" is :func:`firm_contact_interval` of the ``contact`` column; "outside" is every
    other sample. Signals are the measured ones (``*_{axis}_*`` columns); means skip NaN samples.
    :func:`metrics_of_file` computes the same from a telemetry file in blocks (:func:`metrics_of_blocks`
    from any source of blocks), in memory that does not grow with the length of the run.

    ``hfcs_m``, ``hfcs_ratio``, ``lfcs_m``, ``lfcs_ratio``
        See :func:`analyze_spectra` (zero-padded, interpolated Hamming FFT over firm contact).
    ``force_mae_n``
        ``mean |k_f f_h - f_e|`` over firm contact (``hand_force``, ``tissue_force`` columns).
    ``master_tracking_mae_m``, ``slave_tracking_mae_m``
        ``mean |error column|`` over the whole run (``reference - position`` if the error column is
        missing). With decimated telemetry: over the recorded cycles.
    ``noncontact_mae_m``
        ``mean |x_s - k_f x_m|`` over the samples outside firm contact (in no contact the two
        impedance models are equal and driven by ``f_h`` and ``k_f f_h``, so ``x_s = k_f x_m`` is
        the objective; with ``k_f = 1`` this is Table 1's ``x_m = x_s``).
    ``contact_mae_m``
        ``mean |x_s - (k_f x_m + x_e)|`` over firm contact, with ``x_e = h(t) - h(t_0)``: the heart
        position relative to its value at the start of firm contact ``t_0``. The paper's objective
        ``x_s ~ k_f x_m + x_e`` is relative (``x_s - k_f x_m`` is ~0 when contact starts, whatever
        the heart's absolute position), so the heart's displacement since contact is what is added.
        ``h`` is ``heart_position_m``, else ``truth_heart_position_m``; NaN without either.
    ``contact_episodes``
        Number of 0->1 transitions of ``contact`` (:func:`contact_episodes`), an ``int``.
    ``firm_contact_start_s``, ``firm_contact_s``
        ``time_s`` at the start of firm contact (NaN without contact) and its duration (samples x
        sample period; 0.0 without contact).
    ``fh_heart_amplitude_n``
        What the operator feels of the heartbeat: :func:`sinusoid_amplitude` of ``f_h`` at the heart
        frequency (as found for HFCS), line removed, from the first to the last sample in contact
        (switching included: a scheme without motion compensation has no long firm contact). NaN
        without contact. Compare it between schemes, e.g. against
        ``--set controller.scheme=direct_force_reflection``.
    ``max_fh_n``, ``max_fe_n``
        Largest (signed) measured ``f_h`` and ``f_e`` over the whole run. ``max_true_fe_n``, only if
        the table has ``truth_tissue_force_n``: the same for the true tissue force.
    ``cycles``
        Control cycles run: last ``cycle`` index + 1 (an ``int``; number of rows if no ``cycle``).
    ``sim_time_s``
        Simulated time covered: ``cycles x`` control period, the period being
        ``(t_last - t_first) / (cycle_last - cycle_first)`` (robust to decimated telemetry).
    ``wall_s``
        As passed in (NaN if None).

    Values are Python ``float``/``int``; NaN where undefined. Use :func:`metrics_to_json` for JSON.
    """
    names = _columns(table)
    if "time_s" not in names:
        raise KeyError("time_s")
    accumulator = MetricsAccumulator(names, force_scale, axis)
    accumulator.add({name: np.asarray(table[name], dtype=np.float64) for name in accumulator.columns})

    def rows(start: int, stop: int, wanted: list[str]) -> dict[str, np.ndarray]:
        return {name: np.asarray(table[name], dtype=np.float64)[start:stop] for name in wanted}

    def span_amplitude(start: int, stop: int, frequency_hz: float) -> float:
        part = rows(start, stop, [accumulator.hand_force, "time_s"])
        return _span_amplitude(part[accumulator.hand_force], part["time_s"], frequency_hz)

    return accumulator.finish(heart_frequency_rad_s, heart_amplitude_m, wall_s, rows, span_amplitude)


def metrics_of_file(path: str | os.PathLike[str], force_scale: float, axis: str = "x",
                    heart_frequency_rad_s: float | None = None, heart_amplitude_m: float | None = None,
                    wall_s: float | None = None, n_rows: int | None = None) -> dict[str, float | int]:
    """:func:`compute_metrics` of a telemetry file (its first ``n_rows`` rows), read in blocks
    (:func:`metrics_of_blocks` of :func:`telemetry_blocks`)."""
    names = telemetry_header(path)
    if "time_s" not in names:
        raise ValueError(f"{os.fspath(path)}: no time_s column")

    def blocks(columns: Sequence[str], rows: int | None, first_row: int) -> Iterator[dict[str, np.ndarray]]:
        return telemetry_blocks(path, columns, n_rows=rows, first_row=first_row)

    return metrics_of_blocks(names, blocks, force_scale, axis, heart_frequency_rad_s, heart_amplitude_m, wall_s,
                             n_rows)


def metrics_of_blocks(names: Sequence[str], blocks: Blocks, force_scale: float, axis: str = "x",
                      heart_frequency_rad_s: float | None = None, heart_amplitude_m: float | None = None,
                      wall_s: float | None = None, n_rows: int | None = None) -> dict[str, float | int]:
    """:func:`compute_metrics` of a telemetry table of columns ``names`` given in blocks (its first
    ``n_rows`` rows): ``blocks(columns, n_rows, first_row)``, as :func:`telemetry_blocks` of a file
    gives them, or ``teleop.telemetry.MemoryTelemetryWriter.blocks`` of a run's telemetry kept in
    memory. The same blocks of the same values give the same metrics, to the last bit.

    Memory does not grow with the table's length: the whole-run metrics are sums and extremes
    taken block by block (:class:`MetricsAccumulator`), and only the firm-contact window's rows are
    kept for its spectra. The operator's force at the heart frequency, taken from the first to the
    last contact (which in a long run with many contacts spans most of it), is the same estimator
    evaluated only at the frequencies it reads (:func:`_streamed_sinusoid_amplitude`), in a second
    pass over the blocks when that span is more than the firm window. The values are those of
    :func:`compute_metrics` of the whole table, up to rounding (sums in another order).
    """
    if "time_s" not in names:
        raise ValueError("the telemetry has no time_s column")
    accumulator = MetricsAccumulator(names, force_scale, axis)
    for block in blocks(accumulator.columns, n_rows, 0):
        accumulator.add(block)
    return _finish(accumulator, blocks, heart_frequency_rad_s, heart_amplitude_m, wall_s, n_rows)


def _finish(accumulator: MetricsAccumulator, blocks: Blocks, heart_frequency_rad_s: float | None,
            heart_amplitude_m: float | None, wall_s: float | None, n_rows: int | None) -> dict[str, float | int]:
    """The metrics of the table ``accumulator`` was given every block of (its first ``n_rows``
    rows); ``blocks`` reads rows of it again where the metrics need them a second time."""

    def rows(start: int, stop: int, wanted: list[str]) -> dict[str, np.ndarray]:
        last = stop if n_rows is None else min(stop, n_rows)
        parts = list(blocks(wanted, last, start))
        return {name: np.concatenate([part[name] for part in parts]) if parts else np.empty(0) for name in wanted}

    def span_amplitude(start: int, stop: int, frequency_hz: float) -> float:
        return _streamed_sinusoid_amplitude(
            blocks, accumulator.hand_force, start, stop, frequency_hz, accumulator.period, n_rows)

    return accumulator.finish(heart_frequency_rad_s, heart_amplitude_m, wall_s, rows, span_amplitude)


class RecordedMetrics:
    """The metrics of a run's telemetry taken as its rows are recorded, so that ``teleop run`` need
    not read its file back: the telemetry writer's thread hands :meth:`add_rows` every block it has
    written (``teleop.telemetry.TelemetryWriter``, ``on_block``), and :meth:`finish` gives
    :func:`metrics_of_file` of that file, to the last bit: the rows are regrouped into the blocks
    :func:`telemetry_blocks` cuts (:func:`block_rows` rows each), and the file holds every double
    exactly. Memory does not grow with the run (:func:`metrics_of_blocks`; a block of rows is
    pending at most). The firm contact's spectra are taken when each longest contact run ends, on
    the writer's thread (``MetricsAccumulator.spectra_ahead``). Where the metrics read rows a second time (a firm-contact run chosen only
    with the final sample period, a span of several contacts), :meth:`finish` reads them from the
    file. A failure here only marks the metrics :attr:`failed`; the caller then takes them from
    the file (where the same failure is raised where it can be seen)."""

    def __init__(self, names: Sequence[str], force_scale: float, axis: str = "x",
                 heart_frequency_rad_s: float | None = None, heart_amplitude_m: float | None = None) -> None:
        if "time_s" not in names:
            raise ValueError("the telemetry has no time_s column")
        self.names = list(names)
        self.heart = (heart_frequency_rad_s, heart_amplitude_m)
        self.accumulator = MetricsAccumulator(self.names, force_scale, axis)
        # the firm contact's spectra, the longest part of the metrics, while the loop runs
        self.accumulator.spectra_ahead(*self.heart)
        self.rows = 0  # rows taken so far
        self.failed = False
        self._block_rows = block_rows(len(self.names))
        self._read = [(name, self.names.index(name)) for name in self.accumulator.columns]
        self._pending: list[np.ndarray] = []  # (rows, columns) each, fewer than a block in all
        self._pending_rows = 0

    def add_rows(self, rows: np.ndarray) -> None:
        """The next rows of the table, ``(rows, columns)`` float64 (kept until used: not to be reused)."""
        if self.failed:
            return
        try:
            if rows.ndim != 2 or rows.shape[1] != len(self.names):
                raise ValueError(f"rows of shape {rows.shape} for {len(self.names)} columns")
            self._pending.append(rows)
            self._pending_rows += len(rows)
            self.rows += len(rows)
            if self._pending_rows >= self._block_rows:
                joined = np.concatenate(self._pending)
                whole = len(joined) - len(joined) % self._block_rows
                for start in range(0, whole, self._block_rows):
                    self._add(joined[start:start + self._block_rows])
                self._pending = [joined[whole:].copy()] if whole < len(joined) else []  # not a view of all
                self._pending_rows = len(joined) - whole
        except Exception:  # noqa: BLE001 - the file has the rows: the caller reads them back
            self.failed = True
            self._pending = []

    def _add(self, rows: np.ndarray) -> None:
        self.accumulator.add({name: np.ascontiguousarray(rows[:, i]) for name, i in self._read})

    def complete(self, rows: int | None) -> bool:
        """Take the last rows (fewer than a block); whether the metrics have all ``rows`` rows the
        file has (the writer's ``rows_written``), none failed."""
        if not self.failed and self._pending_rows:
            try:
                self._add(np.concatenate(self._pending))
            except Exception:  # noqa: BLE001 - as in add_rows: the file is read instead
                self.failed = True
        self._pending, self._pending_rows = [], 0
        return not self.failed and self.rows == rows

    def finish(self, path: str | os.PathLike[str], wall_s: float | None = None) -> dict[str, float | int]:
        """:func:`metrics_of_file` of ``path``, the file the rows were written to (whole now), once
        :meth:`complete`."""
        if self.failed or self._pending_rows:
            raise RuntimeError("the recorded metrics failed or are not complete; read them from the file")

        def blocks(columns: Sequence[str], rows: int | None, first_row: int) -> Iterator[dict[str, np.ndarray]]:
            return telemetry_blocks(path, columns, n_rows=rows, first_row=first_row)

        return _finish(self.accumulator, blocks, *self.heart, wall_s, None)


@functools.lru_cache(maxsize=2)
def metric_keys(true_force: bool = False) -> tuple[str, ...]:
    """The keys of :func:`compute_metrics`, in order, read off the dict it returns (for an empty
    table), so that they cannot drift from the metrics: ``true_force`` for a table with
    ``truth_tissue_force_n`` (then ``max_true_fe_n`` is the last key)."""
    empty = {"time_s": np.empty(0), **({"truth_tissue_force_n": np.empty(0)} if true_force else {})}
    return tuple(compute_metrics(empty, 1.0))


#: The keys of :func:`compute_metrics` of a table without the simulator's ``truth_tissue_force_n``
#: (:func:`metric_keys`).
METRIC_KEYS: tuple[str, ...] = metric_keys()
