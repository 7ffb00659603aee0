"""The metrics over a telemetry table given block after block (:class:`MetricsAccumulator`).

:func:`~teleop.analysis.metrics.metrics_of_blocks` takes the metrics from a telemetry table given
in blocks (a file's, :func:`~teleop.analysis.loading.telemetry_blocks`, or one kept in memory), in
memory that does not grow with the run: the whole-run metrics are sums and extremes over the
blocks (:class:`MetricsAccumulator`, which :func:`~teleop.analysis.metrics.compute_metrics` runs
over one block), and only the firm-contact
window's rows are kept. The operator's force at the heart frequency, over a span of many contacts,
is summed block after block at the only frequencies it reads
(:func:`_streamed_sinusoid_amplitude`, :class:`~teleop.analysis.spectral._BandSpectrum`).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np

from teleop.analysis.compensation import analyze_spectra
from teleop.analysis.contact import _contact_mask, sample_period
from teleop.analysis.spectral import _MIN_SAMPLES, _band_peak, _BandSpectrum, _fill_gaps, _heart_band


#: a telemetry table's blocks (:func:`~teleop.analysis.loading.telemetry_blocks` of a file, or
#: ``teleop.telemetry.MemoryTelemetryWriter.blocks``): ``blocks(columns, n_rows, first_row)``, the
#: rows ``first_row`` up to ``n_rows`` (None: the end) in blocks of
#: :func:`~teleop.analysis.loading.block_rows` rows
Blocks = Callable[[Sequence[str], Optional[int], int], Iterator[dict[str, np.ndarray]]]


def _streamed_sinusoid_amplitude(blocks: Blocks, name: str, start: int, stop: int,
                                 frequency_hz: float, period: float, n_rows: int | None) -> float:
    """``fh_heart_amplitude_n`` of rows ``start..stop-1`` of a telemetry table's column ``name``
    (:func:`_span_amplitude`), in memory that does not grow with the span: :class:`_BandSpectrum`.

    The sample period (the median step of ``time_s`` over the span) is known only after a pass,
    and the frequencies to evaluate depend on it: the pass assumes ``period`` (the whole file's)
    and is repeated with the span's own if that differs. A span with a missing (NaN) value is
    read into memory, for :func:`_fill_gaps`.
    """
    n = stop - start
    last = stop if n_rows is None else min(stop, n_rows)
    dt = period
    while True:
        steps = _Steps()
        spectrum = (_BandSpectrum(n, dt, *_heart_band(n, dt, frequency_hz), detrend=True)
                    if n >= _MIN_SAMPLES and math.isfinite(dt) and dt > 0 else None)
        for block in blocks([name, "time_s"], last, start):
            if not np.isfinite(block[name]).all():
                parts = list(blocks([name, "time_s"], last, start))
                return _span_amplitude(np.concatenate([p[name] for p in parts]),
                                       np.concatenate([p["time_s"] for p in parts]), frequency_hz)
            steps.add(block["time_s"])
            if spectrum is not None:
                spectrum.add(block[name])
        if not math.isfinite(steps.median) or steps.median == dt:
            return spectrum.peak()[1] if spectrum is not None and math.isfinite(steps.median) else math.nan
        dt = steps.median  # one more pass, at the span's own sample period



def _nanmean_abs(x: np.ndarray) -> float:
    x = np.abs(np.asarray(x, dtype=np.float64))
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else math.nan


def _nanmax(x: np.ndarray | None) -> float:
    if x is None:
        return math.nan
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(x.max()) if x.size else math.nan


def _span_amplitude(fh: np.ndarray, time: np.ndarray, frequency_hz: float) -> float:
    """``fh_heart_amplitude_n`` over an in-memory span (see :func:`compute_metrics`)."""
    span = _fill_gaps(fh)
    span_period = sample_period(time)
    if span is None or span.size < _MIN_SAMPLES or not (math.isfinite(span_period) and span_period > 0):
        return math.nan
    return _band_peak(span, span_period, *_heart_band(span.size, span_period, frequency_hz), detrend=True)[1]


@dataclass
class _ContactRun:
    """One run of ``contact == 1``: rows ``start..stop-1`` and their first and last ``time_s``."""

    start: int
    stop: int
    first_time_s: float
    last_time_s: float = math.nan
    #: sum and count of the finite ``|x_s - k_f x_m|`` over the run (for the no-contact MAE)
    gap_sum: float = 0.0
    gap_count: int = 0

    def duration(self, period: float) -> float:
        """Last time - first time + one sample period (:func:`_run_duration`)."""
        return self.last_time_s - self.first_time_s + (period if math.isfinite(period) else 0.0)

    def length(self, period: float) -> float:
        """What :func:`firm_contact_interval` compares runs by (sample counts if time is not finite)."""
        duration = self.duration(period)
        if math.isfinite(duration):
            return duration
        return float(self.stop - self.start) * (period if math.isfinite(period) and period > 0 else 1.0)


@dataclass
class _SpectraAhead:
    """The firm-contact spectra of ``run``, taken when it ended (``MetricsAccumulator.spectra_ahead``)."""

    run: _ContactRun
    columns: list[str]
    heart: tuple[float | None, float | None]
    window: dict[str, np.ndarray]
    spectra: Any


class _Steps:
    """The steps of ``time_s`` seen so far, one count per distinct step (a recording's steps take a
    handful of values), for their median: :func:`sample_period` over blocks."""

    def __init__(self) -> None:
        self._counts: Counter[float] = Counter()
        self._last_s = math.nan  # the previous block's last time (its step to the next block's first)

    def add(self, time: np.ndarray) -> None:
        if time.size:
            steps = np.diff(time, prepend=self._last_s)
            values, counts = np.unique(steps[np.isfinite(steps)], return_counts=True)
            self._counts.update(dict(zip(values.tolist(), counts.tolist())))
            self._last_s = float(time[-1])

    @property
    def median(self) -> float:
        """np.median of the steps (NaN without any)."""
        total = sum(self._counts.values())
        if not total:
            return math.nan
        lower, seen = math.nan, 0
        for step in sorted(self._counts):
            count = self._counts[step]
            if math.isnan(lower) and seen + count > (total - 1) // 2:
                lower = step
            if seen + count > total // 2:
                return float(step) if total % 2 else float(np.mean(np.array([lower, step])))
            seen += count
        raise AssertionError  # unreachable: the counts add up to total


class _SumAbs:
    """Sum and count of the finite ``|x|`` seen: a NaN-skipping mean over blocks."""

    def __init__(self) -> None:
        self.total, self.count = 0.0, 0

    def add(self, values: np.ndarray) -> None:
        a = np.abs(values)
        a = a[np.isfinite(a)]
        self.total += float(a.sum())
        self.count += int(a.size)

    def mean(self) -> float:
        return self.total / self.count if self.count else math.nan


class MetricsAccumulator:
    """:func:`compute_metrics` over a telemetry table given block after block (consecutive rows).

    ``add`` takes each block (``{column: float64 array}``, the columns of :attr:`columns`);
    ``finish`` returns the metrics. Kept between blocks: sums, extremes, the time steps seen (a
    count per distinct step, for the median sample period: a recording's steps take a handful of
    values), the contact runs (a few numbers each), and the rows of the longest contact run so far
    (the firm-contact window the spectra are taken over), as in :func:`firm_contact_interval`.
    """

    def __init__(self, names: Any, force_scale: float, axis: str = "x") -> None:
        present = set(names)
        self.kf = float(force_scale)
        self.axis = axis
        self.slave_position, self.master_position = f"slave_position_{axis}_m", f"master_position_{axis}_m"
        self.hand_force, self.tissue_force = f"hand_force_{axis}_n", f"tissue_force_{axis}_n"
        self.has_true_force = "truth_tissue_force_n" in present
        tracking = [f"{robot}_{part}_{axis}_m" for robot in ("master", "slave") for part in ("error", "reference", "position")]
        wanted = ["time_s", "cycle", "contact", self.slave_position, self.master_position, self.hand_force,
                  self.tissue_force, "heart_position_m", "truth_heart_position_m", "truth_tissue_force_n", *tracking]
        #: the columns ``add`` reads (those of ``names`` the metrics use)
        self.columns = [name for name in dict.fromkeys(wanted) if name in present]
        #: the columns kept for the firm-contact window
        self.window_columns = [name for name in ("time_s", self.slave_position, self.master_position, self.hand_force,
                                                 self.tissue_force, "heart_position_m", "truth_heart_position_m")
                               if name in present]
        self.rows = 0
        self._finite = dict.fromkeys(self.columns, False)  # any finite value yet (else column() is None)
        self._steps = _Steps()
        self.runs: list[_ContactRun] = []
        self._open: _ContactRun | None = None  # the run still in contact at the end of the last block
        self._open_rows: list[dict[str, np.ndarray]] = []
        self._best: _ContactRun | None = None  # the longest run so far, and its rows
        self._best_rows: list[dict[str, np.ndarray]] = []
        self._touching: tuple[int, int] | None = None  # first and last row in contact
        self._outside_gap = _SumAbs()  # |x_s - k_f x_m| out of contact
        self._tracking = {name: _SumAbs() for name in ("master_error", "slave_error", "master_difference",
                                                       "slave_difference")}
        self._max = dict.fromkeys((self.hand_force, self.tissue_force, "truth_tissue_force_n"), math.nan)
        self._cycles: list[tuple[float, float]] = []  # (cycle, time) of the first and last row with both finite
        self._cycle_rows = 0
        self._final_time_s = math.nan
        self._heart_ahead: tuple[float | None, float | None] | None = None  # spectra_ahead's
        self._ahead: _SpectraAhead | None = None

    @property
    def period(self) -> float:
        """The median step of ``time_s`` so far (:func:`sample_period`)."""
        return self._steps.median

    def add(self, block: Mapping[str, np.ndarray]) -> None:
        time = block["time_s"]
        n = int(time.size)
        if n == 0:
            return
        base = self.rows
        for name in self.columns:
            if not self._finite[name] and np.isfinite(block[name]).any():
                self._finite[name] = True
        self._steps.add(time)
        self._final_time_s = float(time[-1])

        xs, xm = block.get(self.slave_position), block.get(self.master_position)
        gap = np.abs(xs - self.kf * xm) if xs is not None and xm is not None else None
        mask = _contact_mask(block["contact"]) if "contact" in block else np.zeros(n, dtype=bool)
        if gap is not None:
            self._outside_gap.add(gap[~mask])
        self._contact(block, mask, gap, base)

        for robot in ("master", "slave"):
            error = block.get(f"{robot}_error_{self.axis}_m")
            if error is not None:
                self._tracking[f"{robot}_error"].add(error)
            reference, position = block.get(f"{robot}_reference_{self.axis}_m"), block.get(f"{robot}_position_{self.axis}_m")
            if reference is not None and position is not None:
                self._tracking[f"{robot}_difference"].add(reference - position)
        for name in self._max:
            if name in block:
                top = _nanmax(block[name])
                if not math.isnan(top) and not top <= self._max[name]:
                    self._max[name] = top
        cycle = block.get("cycle")
        if cycle is not None:
            ok = np.flatnonzero(np.isfinite(cycle) & np.isfinite(time))
            if ok.size:
                first, last = (float(cycle[ok[0]]), float(time[ok[0]])), (float(cycle[ok[-1]]), float(time[ok[-1]]))
                self._cycles = [self._cycles[0] if self._cycles else first, last]
                self._cycle_rows += int(ok.size)
        self.rows += n

    def _contact(self, block: Mapping[str, np.ndarray], mask: np.ndarray, gap: np.ndarray | None, base: int) -> None:
        """Follow the contact runs through ``block`` (rows ``base..``), keeping the longest one's rows."""
        touching = np.flatnonzero(mask)
        if touching.size:
            first = self._touching[0] if self._touching is not None else base + int(touching[0])
            self._touching = (first, base + int(touching[-1]))
        edges = np.diff(mask.astype(np.int8), prepend=np.int8(self._open is not None))
        starts, stops = np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist()
        n = mask.size
        if self._open is not None:  # the run the previous block ended in
            stop = stops.pop(0) if stops else n
            if stop > 0:
                self._extend(block, 0, stop, gap, base)
            if stop < n:
                self._close()
        for start in starts:
            stop = stops.pop(0) if stops else n
            self._open, self._open_rows = _ContactRun(base + start, base + start, float(block["time_s"][start])), []
            self._extend(block, start, stop, gap, base)
            if stop < n:
                self._close()

    def _extend(self, block: Mapping[str, np.ndarray], start: int, stop: int, gap: np.ndarray | None,
                base: int) -> None:
        """The open run goes on over the block's rows ``start..stop-1``."""
        run = self._open
        assert run is not None
        run.stop, run.last_time_s = base + stop, float(block["time_s"][stop - 1])
        if gap is not None:
            part = gap[start:stop]
            part = part[np.isfinite(part)]
            run.gap_sum += float(part.sum())
            run.gap_count += int(part.size)
        # copies: a view would keep the whole block alive
        self._open_rows.append({name: block[name][start:stop].copy() for name in self.window_columns})

    def _close(self) -> None:
        """The open run has ended: keep it, and its rows if it is the longest so far."""
        run = self._open
        assert run is not None
        self.runs.append(run)
        period = self.period
        unit = period if math.isfinite(period) and period > 0 else 1.0
        if self._best is None or run.length(period) > self._best.length(period) + 1e-6 * unit:
            self._best, self._best_rows = run, self._open_rows
            self._take_spectra_ahead()
        self._open, self._open_rows = None, []

    def _firm(self) -> _ContactRun | None:
        """The firm-contact run, as :func:`firm_contact_interval` picks it (with the final period)."""
        period = self.period
        unit = period if math.isfinite(period) and period > 0 else 1.0
        best: _ContactRun | None = None
        for run in self.runs:
            if best is None or run.length(period) > best.length(period) + 1e-6 * unit:
                best = run
        return best

    def _heart_name(self) -> str | None:
        """The heart's column the contact metrics read (the measured one, else the true one)."""
        return next((name for name in ("heart_position_m", "truth_heart_position_m") if self._column(name)), None)

    def _window_columns(self, heart_name: str | None) -> list[str]:
        return [name for name in self.window_columns
                if name not in ("heart_position_m", "truth_heart_position_m") or name == heart_name]

    def _best_window(self, columns: list[str]) -> dict[str, np.ndarray]:
        """The rows of the longest contact run so far."""
        return {name: np.concatenate([part[name] for part in self._best_rows]) for name in columns}

    def spectra_ahead(self, heart_frequency_rad_s: float | None, heart_amplitude_m: float | None) -> None:
        """Take the firm-contact spectra of every contact run that is the longest so far when it
        ends, so that :meth:`finish` finds them ready if it is the firm one (``RecordedMetrics``:
        on the telemetry writer's thread, while the loop runs; the same computation on the same
        rows, so the same bits, and :meth:`finish` takes them only if the run, its columns and
        the heart are still those)."""
        self._heart_ahead = (heart_frequency_rad_s, heart_amplitude_m)

    def _take_spectra_ahead(self) -> None:
        run = self._best
        if self._heart_ahead is None or run is None:
            return
        # the run's rows joined once, and kept so (not a second copy beside their parts), a column
        # at a time, each column's parts let go as it is joined: joined all at once, the parts and
        # the whole were held together, twice the window (11 MB for a 19 s contact at 10 kHz)
        parts = self._best_rows
        whole = {name: np.concatenate([part.pop(name) for part in parts]) for name in self.window_columns}
        self._best_rows = [whole]
        columns = self._window_columns(self._heart_name())
        window = {name: whole[name] for name in columns}
        spectra = analyze_spectra(window, self.kf, self.axis, *self._heart_ahead, interval=(0, run.stop - run.start),
                                  cross_checks=False)
        self._ahead = _SpectraAhead(run, columns, self._heart_ahead, window, spectra)

    def _column(self, name: str) -> bool:
        """Whether ``column(table, name)`` would be an array (present, and not all NaN)."""
        return self._finite.get(name, False) or (name in self._finite and self.rows == 0)

    def finish(self, heart_frequency_rad_s: float | None, heart_amplitude_m: float | None, wall_s: float | None,
               rows: Callable[[int, int, list[str]], dict[str, np.ndarray]],
               span_amplitude: Callable[[int, int, float], float]) -> dict[str, float | int]:
        """The metrics (:func:`compute_metrics`). ``rows(start, stop, columns)``: those rows of the
        table (called only if the streaming choice of the longest run was not the final one);
        ``span_amplitude(start, stop, f_hz)``: ``fh_heart_amplitude_n`` over rows ``start..stop-1``
        when they are more than the firm window."""
        nan = math.nan
        self._heart_ahead = None  # what is not ready now is taken below
        if self._open is not None:
            self._close()
        kf = self.kf
        period = self.period
        firm = self._firm()
        start, stop = (firm.start, firm.stop) if firm is not None else (0, 0)
        has_contact = stop > start
        heart_name = self._heart_name()
        window_columns = self._window_columns(heart_name)
        ahead = self._ahead
        self._ahead = None
        if ahead is not None and ahead.run is firm and ahead.columns == window_columns and ahead.heart == (
                heart_frequency_rad_s, heart_amplitude_m):
            window, spec = ahead.window, ahead.spectra  # taken when the run ended, from the same rows
        else:
            if firm is None:
                window = {name: np.empty(0) for name in window_columns}
            elif firm is self._best:
                window = self._best_window(window_columns)
            else:  # a run judged longest before the final sample period was known was not: read the firm one
                window = rows(start, stop, window_columns)
            spec = analyze_spectra(window, kf, self.axis, heart_frequency_rad_s, heart_amplitude_m,
                                   interval=(0, stop - start), cross_checks=False)
        self._best_rows = []

        xs = window.get(self.slave_position) if self._column(self.slave_position) else None
        xm = window.get(self.master_position) if self._column(self.master_position) else None
        fh = window.get(self.hand_force) if self._column(self.hand_force) else None
        fe = window.get(self.tissue_force) if self._column(self.tissue_force) else None
        force_mae = _nanmean_abs(kf * fh - fe) if has_contact and fh is not None and fe is not None else nan
        outside = self._outside_gap.total, self._outside_gap.count
        for run in self.runs:
            if run is not firm:
                outside = outside[0] + run.gap_sum, outside[1] + run.gap_count
        noncontact = (outside[0] / outside[1] if outside[1] else nan) if (
            xs is not None and xm is not None and self.rows > stop - start) else nan
        contact_mae = nan
        if has_contact and xs is not None and xm is not None and heart_name is not None:
            h = window[heart_name]
            finite = np.flatnonzero(np.isfinite(h))
            if finite.size:
                contact_mae = _nanmean_abs(xs - (kf * xm + (h - h[finite[0]])))

        fh_heart = nan
        if self._column(self.hand_force) and self._touching is not None and math.isfinite(spec.heart_frequency_hz):
            first, last = self._touching
            if first == last:
                fh_heart = nan  # one sample in contact: no sample period
            elif start <= first and last < stop:
                fh_heart = _span_amplitude(window[self.hand_force][first - start:last + 1 - start],
                                           window["time_s"][first - start:last + 1 - start], spec.heart_frequency_hz)
            else:
                fh_heart = span_amplitude(first, last + 1, spec.heart_frequency_hz)

        def tracking(robot: str) -> float:
            if self._column(f"{robot}_error_{self.axis}_m"):
                return self._tracking[f"{robot}_error"].mean()
            if self._column(f"{robot}_reference_{self.axis}_m") and self._column(f"{robot}_position_{self.axis}_m"):
                return self._tracking[f"{robot}_difference"].mean()
            return nan

        n = self.rows
        if self._column("cycle") and self._cycles:
            (cycle_first, time_first), (cycle_last, time_last) = self._cycles
            cycles: int = int(cycle_last) + 1
            control_dt = ((time_last - time_first) / (cycle_last - cycle_first)
                          if self._cycle_rows >= 2 and cycle_last != cycle_first else period)
        else:
            cycles, control_dt = n, period
        sim_time = cycles * control_dt if math.isfinite(control_dt) else (self._final_time_s if n else nan)
        metrics: dict[str, float | int] = {
            "hfcs_m": spec.hfcs_m,
            "hfcs_ratio": spec.hfcs_ratio,
            "lfcs_m": spec.lfcs_m,
            "lfcs_ratio": spec.lfcs_ratio,
            "force_mae_n": force_mae,
            "master_tracking_mae_m": tracking("master"),
            "slave_tracking_mae_m": tracking("slave"),
            "noncontact_mae_m": noncontact,
            "contact_mae_m": contact_mae,
            "contact_episodes": len(self.runs),
            "firm_contact_start_s": firm.first_time_s if firm is not None else nan,
            "firm_contact_s": firm.duration(period) if firm is not None else 0.0,
            "fh_heart_amplitude_n": float(fh_heart),
            "max_fh_n": self._max[self.hand_force],
            "max_fe_n": self._max[self.tissue_force],
            "cycles": int(cycles),
            "sim_time_s": float(sim_time),
            "wall_s": float(wall_s) if wall_s is not None else nan,
        }
        if self.has_true_force:
            metrics["max_true_fe_n"] = self._max["truth_tissue_force_n"]
        return {k: (int(v) if isinstance(v, (int, np.integer)) and not isinstance(v, bool)
                    else float(v)) for k, v in metrics.items()}
