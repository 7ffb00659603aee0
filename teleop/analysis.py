"""The paper's metrics (Cheng & Tavakoli, Table 4 / Table 5), computed from recorded telemetry.

Input is the controller service's telemetry table: one row per recorded control cycle, columns as
documented in the README (``time_s``, ``cycle``, ``contact``, ``heart_position_m``,
``master_position_x_m``, ``slave_position_x_m``, ``hand_force_x_n``, ``tissue_force_x_n``, ...).
Every metric is computed from the *measured* signals the controller saw; the simulator's ``truth_*``
columns are used only where a measured signal does not exist (see each function).

Firm contact
    The paper computes its contact results over the "firm contact" period, "in which no switching
    occurred". Here that is the longest uninterrupted run of ``contact == 1``
    (:func:`firm_contact_interval`). Every other sample, including short contacts before and after
    it, counts as "non-contact" (the paper: "the rest periods were treated as non-contact case").

HFCS and LFCS (spectral amplitude estimation)
    The paper takes "an FFT with a Hamming window" of the slave position over firm contact and
    reads the amplitude of the heart-frequency component (HFCS) and of the low-frequency, operator
    component (LFCS). A plain Hamming FFT reads a sinusoid that falls between two FFT bins up to
    18.2% (1.74 dB) low (scalloping loss), and where the heart frequency falls depends on the window
    length, so the number moves with the length of the contact period. The estimator used here
    (:func:`amplitude_spectrum`, :func:`spectral_peak`) is:

    1. optionally remove a least-squares straight line (``detrend=True``), then remove the
       Hamming-weighted mean, so that the windowed spectrum is exactly zero at DC;
    2. multiply by a (symmetric) Hamming window ``w``;
    3. zero-pad to ``nfft`` = the next power of two >= 16 x the length (a frequency grid 16 to 32
       times finer than the raw FFT's ``1/T``);
    4. amplitude spectrum ``A(f) = 2 |X(f)| / sum(w)`` (a sinusoid of amplitude ``a`` exactly on a
       grid frequency reads ``a``);
    5. take the largest grid value in the search band and refine it by a parabola through it and its
       two neighbours (magnitude, not log-magnitude): the peak's value and frequency.

    Residual error, for a pure sinusoid: the grid is at most 1/32 of a raw bin away from the true
    frequency, where the Hamming main lobe is down 0.08% (vs 18.2% at 1/2 bin); the parabola removes
    almost all of that, leaving < 0.001% (measured over the whole bin offset range). The remaining
    error is leakage from other components through the Hamming side lobes (<= -43 dB, i.e. 0.7% of
    the other component's amplitude at worst, 0.43% 10 bins away, 0.18% 25 bins away), chiefly a
    real sinusoid's own negative-frequency image ``2 f T`` bins away (and, near Nyquist, its
    alias): with at least 8
    cycles in the window, and the frequency at least 8 raw bins below Nyquist, the total error is
    < 0.35% (tests/test_analysis.py checks < 0.5% for 8-200 cycles, any phase, any length); with 4
    cycles it is up to ~0.65%.
    :func:`sinusoid_amplitude_lsq`, a least-squares fit of a sinusoid at a known frequency plus a
    low-order polynomial, is exact for a sinusoid plus such a polynomial and serves as a
    cross-check (:func:`analyze_spectra` reports both).

Undefined values
    :func:`compute_metrics` returns plain Python ``float``/``int`` values with ``float('nan')``
    where a metric is undefined (no contact, no heart position, too short a window).
    :func:`metrics_to_json` replaces NaN/inf by ``None`` (JSON ``null``) so that the result is
    strict JSON; :func:`metrics_from_json` turns ``None`` back into NaN.

Recordings of any length
    :func:`metrics_of_file` takes the metrics from a telemetry file read in blocks
    (:func:`telemetry_blocks`), in memory that does not grow with the run: the whole-run metrics
    are sums and extremes over the blocks (:class:`MetricsAccumulator`, which
    :func:`compute_metrics` runs over one block), and only the firm-contact window's rows are kept.
    The spectra are evaluated only in the bands the metrics read (:class:`_BandSpectrum`: the
    zero-padded DFT at those grid frequencies, by a chirp convolution), which gives the FFT's
    values up to rounding at a fraction of a 16x zero-padded FFT's cost, and can be summed block
    after block (the operator's force at the heart frequency, over a span of many contacts).
"""

from __future__ import annotations

import functools
import json
import math
import os
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

__all__ = [
    "METRIC_KEYS",
    "PAD_FACTOR",
    "SpectralAnalysis",
    "analyze_spectra",
    "amplitude_spectrum",
    "compute_metrics",
    "contact_episodes",
    "contact_runs",
    "dominant_frequency",
    "firm_contact_interval",
    "MetricsAccumulator",
    "load_telemetry",
    "metrics_of_file",
    "telemetry_blocks",
    "telemetry_header",
    "low_frequency_amplitude",
    "json_value",
    "metrics_from_json",
    "metrics_to_json",
    "naive_fft_amplitude",
    "sample_period",
    "sinusoid_amplitude",
    "sinusoid_amplitude_lsq",
    "spectral_peak",
    "write_metrics_json",
]

#: The keys of :func:`compute_metrics`, in order (``max_true_fe_n`` is appended when the table has
#: ``truth_tissue_force_n``).
METRIC_KEYS: tuple[str, ...] = (
    "hfcs_m",
    "hfcs_ratio",
    "lfcs_m",
    "lfcs_ratio",
    "force_mae_n",
    "master_tracking_mae_m",
    "slave_tracking_mae_m",
    "noncontact_mae_m",
    "contact_mae_m",
    "contact_episodes",
    "firm_contact_start_s",
    "firm_contact_s",
    "fh_heart_amplitude_n",
    "max_fh_n",
    "max_fe_n",
    "cycles",
    "sim_time_s",
    "wall_s",
)

#: Minimum zero-padding factor of the spectral estimator (``nfft`` = next power of two >= this x n).
PAD_FACTOR = 16

#: Bytes of a telemetry file parsed at a time by :func:`telemetry_blocks` (about 45 000 rows of
#: the paper's 22 columns): memory for one block, whatever the file's length.
BLOCK_BYTES = 1 << 24

#: Fewest samples over which a spectral amplitude is computed at all (otherwise NaN).
_MIN_SAMPLES = 16

#: Physiological heart-rate band (Hz) searched when neither a heart frequency nor a heart position
#: is available: 30-240 bpm.
_HEART_BAND_HZ = (0.5, 4.0)


# --------------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# Contact periods
# --------------------------------------------------------------------------------------------


def _contact_mask(contact: Any) -> np.ndarray:
    """Boolean in-contact mask: ``contact >= 0.5``; NaN counts as not in contact."""
    c = np.asarray(contact, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return c >= 0.5


def contact_runs(contact: Any) -> list[tuple[int, int]]:
    """All runs of contact as ``[(start, stop), ...]`` index pairs, ``stop`` exclusive."""
    mask = _contact_mask(contact)
    if mask.size == 0:
        return []
    edges = np.diff(np.concatenate(([False], mask, [False])).astype(np.int8))
    starts = np.flatnonzero(edges == 1)
    stops = np.flatnonzero(edges == -1)
    return [(int(a), int(b)) for a, b in zip(starts, stops)]


def contact_episodes(contact: Any) -> int:
    """Number of contact episodes: 0->1 transitions of ``contact``.

    A run that is already in contact at its first sample counts as one episode too (as if the
    flag had been 0 before the recording started).
    """
    return len(contact_runs(contact))


def sample_period(time: np.ndarray) -> float:
    """Median spacing of ``time`` (NaN if fewer than two finite samples)."""
    t = np.asarray(time, dtype=np.float64)
    d = np.diff(t)
    d = d[np.isfinite(d)]
    return float(np.median(d)) if d.size else math.nan


def _run_duration(time: np.ndarray, start: int, stop: int, period: float) -> float:
    """Duration covered by samples ``start..stop-1``: last - first + one sample period."""
    if stop <= start:
        return 0.0
    span = float(time[stop - 1] - time[start])
    return span + (period if math.isfinite(period) else 0.0)


def firm_contact_interval(contact: Any, time: Any) -> tuple[int, int]:
    """The firm-contact period: the longest run of ``contact == 1`` without a switch.

    Returns ``(start_index, stop_index)`` with Python slice semantics (``stop`` exclusive), so
    ``x[start:stop]`` is the firm-contact part of any column. "Longest" is by duration
    (``time[stop-1] - time[start]``, plus one sample period); ties (within 1e-6 of a sample
    period) go to the earlier run. Samples with ``contact >= 0.5`` count as in contact, NaN as
    not. Returns ``(0, 0)`` (an empty interval) if the flag is never set.
    """
    t = np.asarray(time, dtype=np.float64)
    runs = contact_runs(contact)
    if len(t) != len(_contact_mask(contact)):
        raise ValueError("contact and time must have the same length")
    if not runs:
        return (0, 0)
    period = sample_period(t)
    unit = period if math.isfinite(period) and period > 0 else 1.0
    best, best_len = runs[0], -math.inf
    for start, stop in runs:
        length = _run_duration(t, start, stop, period)
        if not math.isfinite(length):  # non-finite timestamps: fall back to sample counts
            length = float(stop - start) * unit
        # Longer by more than rounding (1e-6 sample periods): equal-length runs are a tie.
        if length > best_len + 1e-6 * unit:
            best, best_len = (start, stop), length
    return best


# --------------------------------------------------------------------------------------------
# Spectral estimators
# --------------------------------------------------------------------------------------------


def _fill_gaps(x: Any, max_nan_fraction: float = 0.5) -> np.ndarray | None:
    """``x`` as float64 with NaN/inf gaps filled by linear interpolation (edges: nearest value).

    Returns None if more than ``max_nan_fraction`` of the samples are not finite.
    """
    x = np.asarray(x, dtype=np.float64)
    good = np.isfinite(x)
    if good.all():
        return x
    if good.sum() < max(2, (1.0 - max_nan_fraction) * x.size):
        return None
    idx = np.arange(x.size)
    return np.interp(idx, idx[good], x[good])


def _nfft(n: int, pad_factor: int) -> int:
    """The next power of two >= ``pad_factor * n``."""
    return 1 << int(math.ceil(math.log2(max(2, pad_factor * n))))


def _rfft(x: np.ndarray, nfft: int) -> np.ndarray:
    """Real FFT zero-padded to ``nfft`` (scipy's pocketfft, two threads; numpy's otherwise)."""
    try:
        import scipy.fft as sfft
    except ImportError:  # pragma: no cover - scipy is a declared dependency
        return np.fft.rfft(x, n=nfft)
    return sfft.rfft(x, n=nfft, workers=2)


def _prepare(x: np.ndarray, detrend: bool) -> tuple[np.ndarray, np.ndarray]:
    """Detrended (optional), windowed signal and the Hamming window."""
    n = x.size
    w = np.hamming(n)
    if detrend and n >= 3:
        t = np.arange(n, dtype=np.float64) - 0.5 * (n - 1)
        slope = float(np.dot(t, x - x.mean()) / np.dot(t, t))
        x = x - slope * t
    x = x - float(np.dot(w, x) / w.sum())  # window-weighted mean: windowed spectrum is 0 at DC
    return x * w, w


def amplitude_spectrum(x: Any, dt: float, *, detrend: bool = False,
                       pad_factor: int = PAD_FACTOR) -> tuple[np.ndarray, np.ndarray]:
    """Zero-padded Hamming amplitude spectrum ``(frequencies_hz, amplitude)``.

    Steps 1-4 of the module docstring: optional line removal, Hamming-weighted mean removal,
    Hamming window, zero padding to the next power of two >= ``pad_factor`` x ``len(x)``,
    ``amplitude = 2 |X| / sum(w)`` (units of ``x``). ``x`` must be finite (see
    :func:`spectral_peak` for NaN handling).
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 1 or x.size < 2:
        raise ValueError("need a 1-D signal of at least 2 samples")
    if not np.all(np.isfinite(x)):
        raise ValueError("signal has NaN/inf samples; fill or drop them first")
    xw, w = _prepare(x, detrend)
    nfft = _nfft(x.size, pad_factor)
    amp = np.abs(_rfft(xw, nfft))
    amp *= 2.0 / w.sum()
    freqs = np.fft.rfftfreq(nfft, d=dt)
    return freqs, amp


def _parabolic_peak(freqs: np.ndarray, amp: np.ndarray, k: int, df: float | None = None) -> tuple[float, float]:
    """Parabola through ``amp[k-1:k+2]``: the vertex's (frequency, value); ``df``: the grid step
    (default ``freqs[1] - freqs[0]``, a whole grid's)."""
    if 0 < k < amp.size - 1:
        a, b, c = amp[k - 1], amp[k], amp[k + 1]
        denom = a - 2.0 * b + c
        if denom < 0.0 and b >= a and b >= c:
            p = 0.5 * (a - c) / denom  # in (-0.5, 0.5) grid steps
            df = freqs[1] - freqs[0] if df is None else df
            return float(freqs[k] + p * df), float(b - 0.25 * (a - c) * p)
    return float(freqs[k]), float(amp[k])


def spectral_peak(x: Any, dt: float, f_lo: float, f_hi: float, *, detrend: bool = False,
                  pad_factor: int = PAD_FACTOR,
                  spectrum: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[float, float]:
    """Largest spectral amplitude in ``[f_lo, f_hi]`` Hz: ``(frequency_hz, amplitude)``.

    Uses :func:`amplitude_spectrum` (or the precomputed ``spectrum``, then ``x`` is ignored),
    takes the largest grid value in the band and refines it with a parabola through its
    neighbours (if it is a local maximum; a maximum on the band edge is returned as is). NaN gaps
    in ``x`` are filled by linear interpolation; more than half NaN, fewer than 16 samples, or an
    empty band gives ``(nan, nan)``.
    """
    if spectrum is None:
        xf = _fill_gaps(x)
        if xf is None or xf.size < _MIN_SAMPLES or not (dt > 0):
            return (math.nan, math.nan)
        spectrum = amplitude_spectrum(xf, dt, detrend=detrend, pad_factor=pad_factor)
    freqs, amp = spectrum
    if not (math.isfinite(f_lo) and math.isfinite(f_hi)):
        return (math.nan, math.nan)
    i0 = int(np.searchsorted(freqs, f_lo, side="left"))
    i1 = int(np.searchsorted(freqs, f_hi, side="right"))
    if i1 <= i0:
        return (math.nan, math.nan)
    k = i0 + int(np.argmax(amp[i0:i1]))
    return _parabolic_peak(freqs, amp, k)


def sinusoid_amplitude(x: Any, dt: float, frequency_hz: float, *, detrend: bool = False,
                       search_bins: float = 1.0, pad_factor: int = PAD_FACTOR,
                       spectrum: tuple[np.ndarray, np.ndarray] | None = None) -> float:
    """Amplitude of the sinusoid near ``frequency_hz`` in ``x`` (zero-padded Hamming FFT).

    The spectral peak (:func:`spectral_peak`) within ``frequency_hz +- search_bins / T`` (``T`` the
    window length ``len(x) * dt``, i.e. +- one raw FFT bin by default). For a pure sinusoid the
    residual scalloping loss is < 0.001% and the total error, leakage included, < 0.5% with at
    least 8 cycles in the window (module docstring).
    """
    n = np.asarray(x).size
    if n < _MIN_SAMPLES or not (dt > 0) or not math.isfinite(frequency_hz):
        return math.nan
    half = search_bins / (n * dt)
    return spectral_peak(x, dt, max(frequency_hz - half, 0.0), frequency_hz + half,
                         detrend=detrend, pad_factor=pad_factor, spectrum=spectrum)[1]


def dominant_frequency(x: Any, dt: float, f_lo: float | None = None, f_hi: float | None = None,
                       *, detrend: bool = True, pad_factor: int = PAD_FACTOR,
                       spectrum: tuple[np.ndarray, np.ndarray] | None = None) -> float:
    """Frequency (Hz) of the largest spectral peak in ``[f_lo, f_hi]``.

    Defaults: ``f_lo = 2 / T`` (at least two cycles in the window, clear of the Hamming main lobe
    around DC), ``f_hi`` = Nyquist.
    """
    n = np.asarray(x).size
    if n < _MIN_SAMPLES or not (dt > 0):
        return math.nan
    lo = 2.0 / (n * dt) if f_lo is None else f_lo
    hi = 0.5 / dt if f_hi is None else f_hi
    return spectral_peak(x, dt, lo, hi, detrend=detrend, pad_factor=pad_factor,
                         spectrum=spectrum)[0]


def low_frequency_amplitude(x: Any, dt: float, f_max_hz: float, *, detrend: bool = False,
                            pad_factor: int = PAD_FACTOR,
                            spectrum: tuple[np.ndarray, np.ndarray] | None = None
                            ) -> tuple[float, float]:
    """Largest spectral amplitude strictly above DC and at most ``f_max_hz``: ``(f_hz, amp)``.

    "Above DC" means from the first zero-padded grid frequency on; since the estimator removes the
    Hamming-weighted mean, the spectrum is exactly zero at DC and rises from it, so the maximum is
    the low-frequency lobe's peak. For a slow component with few cycles in the window (the paper's
    operator motion: a 40 s period against a ~20 s contact) this is the amplitude of the sinusoid
    that would give the same spectral peak, not a true sinusoid amplitude; ratios of two signals
    measured this way over the same window (LFCS ratio) are meaningful, absolute values are
    estimator-dependent (the paper's raw FFT would read its first non-DC bin, 1/T).
    No detrending by default: a line would remove most of the slow motion itself.
    """
    if spectrum is None:
        xf = _fill_gaps(x)
        if xf is None or xf.size < _MIN_SAMPLES or not (dt > 0):
            return (math.nan, math.nan)
        spectrum = amplitude_spectrum(xf, dt, detrend=detrend, pad_factor=pad_factor)
    freqs = spectrum[0]
    if freqs.size < 2:
        return (math.nan, math.nan)
    return spectral_peak(None, dt, float(freqs[1]), f_max_hz, spectrum=spectrum)


def sinusoid_amplitude_lsq(x: Any, dt: float, frequency_hz: float, *, poly_order: int = 1) -> float:
    """Least-squares amplitude of a sinusoid at a known frequency (cross-check).

    Fits ``a cos(2 pi f t) + b sin(2 pi f t) + polynomial(t)`` of degree ``poly_order`` (default a
    straight line) to ``x`` and returns ``sqrt(a^2 + b^2)``. Exact for a sinusoid plus a polynomial
    of that degree at exactly ``frequency_hz``; a frequency error of ``df`` loses about
    ``(pi df T)^2 / 6``. NaN samples are dropped.
    """
    x = np.asarray(x, dtype=np.float64)
    t = np.arange(x.size, dtype=np.float64) * dt
    good = np.isfinite(x)
    if good.sum() < 2 * (poly_order + 3) or not math.isfinite(frequency_hz):
        return math.nan
    t, x = t[good], x[good]
    tc = (t - t.mean()) / max(np.ptp(t), 1e-300)
    cols = [np.cos(2 * np.pi * frequency_hz * t), np.sin(2 * np.pi * frequency_hz * t)]
    cols += [tc**p for p in range(poly_order + 1)]
    coef, *_ = np.linalg.lstsq(np.column_stack(cols), x, rcond=None)
    return float(math.hypot(coef[0], coef[1]))


def naive_fft_amplitude(x: Any, dt: float, frequency_hz: float) -> float:
    """What a raw Hamming FFT reads (no zero padding, no interpolation), for comparison only.

    Mean removed, Hamming window, FFT of the signal's own length, ``2 |X[k]| / sum(w)`` at the bin
    ``k`` nearest ``frequency_hz`` (or its larger neighbour). Loses up to 18.2% between bins.
    """
    x = np.asarray(x, dtype=np.float64)
    n = x.size
    w = np.hamming(n)
    amp = np.abs(np.fft.rfft((x - x.mean()) * w)) * 2.0 / w.sum()
    k = int(round(frequency_hz * n * dt))
    k = min(max(k, 1), amp.size - 1)
    lo, hi = max(k - 1, 1), min(k + 1, amp.size - 1)
    return float(amp[lo:hi + 1].max())


def _zoom_dft(rows: np.ndarray, nfft: int, first_bin: int, bins: int, offset: int = 0) -> np.ndarray:
    """``sum_i rows[:, i] exp(-2 pi j k (offset + i) / nfft)`` for ``k = first_bin .. first_bin + bins - 1``.

    The zero-padded DFT of size ``nfft`` of samples ``offset..`` of a signal, at a few contiguous
    bins only, by Bluestein's chirp (``k i = (k^2 + i^2 - (k - i)^2) / 2``): a convolution, done
    with FFTs of about ``len + bins`` points instead of ``nfft``. Every phase is reduced modulo a
    whole turn in integers first, so that its angle is exact to a rounding whatever the indices.
    """
    n = rows.shape[1]
    size = 1 << int(math.ceil(math.log2(n + bins - 1))) if n + bins > 2 else 2
    i = np.arange(n, dtype=np.int64)
    k = np.arange(bins, dtype=np.int64)
    a = rows * _chirp(2 * first_bin * (offset + i) + i * i, nfft, -1.0)
    out = np.fft.ifft(np.fft.fft(a, size, axis=1) * _chirp_kernel(nfft, bins, size), axis=1)[:, :bins]
    return out * _chirp(2 * k * offset + k * k, nfft, -1.0)


def _chirp(m: np.ndarray, nfft: int, sign: float) -> np.ndarray:
    """``exp(sign j pi m / nfft)``, ``m`` reduced modulo a whole turn (``2 nfft``) in integers first."""
    return np.exp(sign * 1j * np.pi * (m % (2 * nfft)).astype(np.float64) / nfft)


@functools.lru_cache(maxsize=4)
def _chirp_kernel(nfft: int, bins: int, size: int) -> np.ndarray:
    """The FFT of :func:`_zoom_dft`'s convolution kernel (the same for every signal of a window)."""
    d = np.concatenate((np.arange(bins, dtype=np.int64), np.arange(-(size - bins), 0, dtype=np.int64)))  # circular lags
    kernel = np.fft.fft(_chirp(d * d, nfft, 1.0))
    kernel.setflags(write=False)
    return kernel


class _BandSpectrum:
    """:func:`amplitude_spectrum` of a signal of ``n`` samples at only the grid frequencies that
    :func:`spectral_peak` reads for the band ``lo_hz..hi_hz``: the band and one neighbour each side.

    The spectrum at a frequency is a sum over the samples, and the line removal (``detrend``) and
    the window-weighted mean, being linear, are subtracted at the end: the signal can be given
    block after block (``add``), in memory a block long whatever ``n``; each block's sums at the
    band's frequencies are a :func:`_zoom_dft`, much cheaper than the 16x zero-padded FFT of the
    whole grid. The values are the FFT's up to rounding (``peak`` is ``spectral_peak``'s).
    """

    def __init__(self, n: int, dt: float, lo_hz: float, hi_hz: float, *, detrend: bool,
                 pad_factor: int = PAD_FACTOR) -> None:
        self.n, self.detrend = n, detrend and n >= 3
        nfft = self.nfft = _nfft(n, pad_factor)
        step_hz = self.step_hz = 1.0 / (nfft * dt)  # np.fft.rfftfreq's: the k-th frequency is k * step_hz
        top = nfft // 2
        # np.searchsorted(freqs, lo_hz, "left") and (freqs, hi_hz, "right") on the whole grid
        i0 = min(max(0, int(lo_hz / step_hz) - 1), top + 1) if math.isfinite(lo_hz) else top + 1
        while i0 <= top and i0 * step_hz < lo_hz:
            i0 += 1
        i1 = min(top + 1, max(0, int(hi_hz / step_hz) + 2)) if math.isfinite(hi_hz) else 0
        while i1 > 0 and (i1 - 1) * step_hz > hi_hz:
            i1 -= 1
        self.band = (i0, i1)
        self.first_bin = max(i0 - 1, 0)
        self.bins = min(i1, top) + 1 - self.first_bin if i1 > i0 else 0
        self._sums = np.zeros((3, self.bins), dtype=np.complex128)  # sums of w x e, w t e, w e
        self._scalars = np.zeros(7)  # sums of x, t, t^2, t x, w, w x, w t
        self.seen = 0

    def add(self, x: np.ndarray) -> None:
        """The next samples of the signal (finite)."""
        n = self.n
        i = np.arange(self.seen, self.seen + x.size, dtype=np.float64)
        w = 0.54 + 0.46 * np.cos(np.pi * (2.0 * i + 1.0 - n) / (n - 1))  # np.hamming(n)[i]
        t = i - 0.5 * (n - 1)
        self._scalars += (x.sum(), t.sum(), np.dot(t, t), np.dot(t, x), w.sum(), np.dot(w, x), np.dot(w, t))
        if self.bins and x.size:
            self._sums += _zoom_dft(np.vstack((w * x, w * t, w)), self.nfft, self.first_bin, self.bins, self.seen)
        self.seen += x.size

    def peak(self) -> tuple[float, float]:
        """:func:`spectral_peak` over the band: ``(frequency_hz, amplitude)`` (all ``n`` samples given)."""
        i0, i1 = self.band
        if i1 <= i0:
            return (math.nan, math.nan)
        s_x, s_t, s_tt, s_tx, s_w, s_wx, s_wt = self._scalars
        slope = (s_tx - s_x / self.n * s_t) / s_tt if self.detrend else 0.0
        mean = (s_wx - slope * s_wt) / s_w
        wx, wt, w = self._sums
        return self.peak_of(np.abs(wx - slope * wt - mean * w) * (2.0 / s_w))

    def peak_of(self, amp: np.ndarray) -> tuple[float, float]:
        """:func:`spectral_peak` of the band's amplitudes ``amp`` (bins ``first_bin..``)."""
        i0, i1 = self.band
        first = self.first_bin
        k = i0 - first + int(np.argmax(amp[i0 - first:i1 - first]))
        freqs = np.arange(first, first + self.bins) * self.step_hz
        return _parabolic_peak(freqs, amp, k, self.step_hz)


def _band_peak(x: np.ndarray, dt: float, lo_hz: float, hi_hz: float, *, detrend: bool) -> tuple[float, float]:
    """:func:`spectral_peak` of a finite in-memory signal over ``lo_hz..hi_hz``, by :class:`_BandSpectrum`."""
    spectrum = _BandSpectrum(x.size, dt, lo_hz, hi_hz, detrend=detrend)
    i0, i1 = spectrum.band
    if i1 <= i0:
        return (math.nan, math.nan)
    xw, w = _prepare(x, detrend)  # the whole signal at hand: prepared as amplitude_spectrum prepares it
    amp = np.abs(_zoom_dft(xw[np.newaxis, :], spectrum.nfft, spectrum.first_bin, spectrum.bins)[0]) * (2.0 / w.sum())
    return spectrum.peak_of(amp)


def _heart_band(n: int, dt: float, frequency_hz: float) -> tuple[float, float]:
    """The band :func:`sinusoid_amplitude` searches: ``frequency_hz`` +- one raw FFT bin."""
    half = 1.0 / (n * dt)
    return max(frequency_hz - half, 0.0), frequency_hz + half


def _low_band(n: int, dt: float, f_max_hz: float) -> tuple[float, float]:
    """The band :func:`low_frequency_amplitude` searches: the first grid frequency above DC to ``f_max_hz``."""
    return 1.0 / (_nfft(n, PAD_FACTOR) * dt), f_max_hz


def _streamed_sinusoid_amplitude(path: str | os.PathLike[str], name: str, start: int, stop: int,
                                 frequency_hz: float, period: float, n_rows: int | None) -> float:
    """``fh_heart_amplitude_n`` of rows ``start..stop-1`` of a telemetry file's column ``name``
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
        for block in telemetry_blocks(path, [name, "time_s"], n_rows=last, first_row=start):
            if not np.isfinite(block[name]).all():
                parts = list(telemetry_blocks(path, [name, "time_s"], n_rows=last, first_row=start))
                return _span_amplitude(np.concatenate([p[name] for p in parts]),
                                       np.concatenate([p["time_s"] for p in parts]), frequency_hz)
            steps.add(block["time_s"])
            if spectrum is not None:
                spectrum.add(block[name])
        if not math.isfinite(steps.median) or steps.median == dt:
            return spectrum.peak()[1] if spectrum is not None and math.isfinite(steps.median) else math.nan
        dt = steps.median  # one more pass, at the span's own sample period


# --------------------------------------------------------------------------------------------
# Metrics
# --------------------------------------------------------------------------------------------


def _columns(table: Any) -> set[str]:
    cols = getattr(table, "columns", None)
    return set(cols) if cols is not None else set(table.keys())


def column(table: Any, name: str) -> np.ndarray | None:
    """Column as float64, or None if absent or entirely NaN."""
    if name not in _columns(table):
        return None
    arr = np.asarray(table[name], dtype=np.float64)
    if arr.size and not np.isfinite(arr).any():
        return None
    return arr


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


def heart_signal(table: Any) -> tuple[np.ndarray | None, str]:
    """Heart position: the tracker's ``heart_position_m``, else the simulator's truth, else None."""
    for name in ("heart_position_m", "truth_heart_position_m"):
        h = column(table, name)
        if h is not None:
            return h, name
    return None, "none"


@dataclass(frozen=True)
class SpectralAnalysis:
    """Everything behind HFCS/LFCS, over the firm-contact window (for reports and cross-checks).

    Frequencies in Hz, amplitudes in m. ``*_source`` say where a value came from:
    ``heart_frequency_source`` is ``"given"``, the heart column's name (its dominant peak), or
    ``"slave_position"`` (the slave's dominant peak in 0.5-4 Hz, when there is neither);
    ``heart_amplitude_source`` is the heart column's name, ``"given"`` or ``"none"``.
    ``*_lsq_m`` are the least-squares cross-checks at ``heart_frequency_hz``
    (:func:`sinusoid_amplitude_lsq` with a cubic, which absorbs the slow operator motion over the
    window better than a line).
    """

    start_index: int
    stop_index: int
    window_s: float
    sample_period_s: float
    heart_frequency_hz: float
    heart_frequency_source: str
    heart_amplitude_m: float
    heart_amplitude_source: str
    hfcs_m: float
    hfcs_ratio: float
    hfcs_lsq_m: float
    heart_amplitude_lsq_m: float
    lfcs_m: float
    lfcs_frequency_hz: float
    scaled_master_amplitude_m: float
    scaled_master_frequency_hz: float
    lfcs_ratio: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def analyze_spectra(table: Any, force_scale: float, axis: str = "x",
                    heart_frequency_rad_s: float | None = None,
                    heart_amplitude_m: float | None = None,
                    interval: tuple[int, int] | None = None, cross_checks: bool = True) -> SpectralAnalysis:
    """HFCS, LFCS and their references over the firm-contact window.

    * Window: ``interval`` or :func:`firm_contact_interval`; sample period: median ``time_s`` step.
    * Heart frequency ``f_h``: ``heart_frequency_rad_s / 2 pi`` if given, else the dominant
      spectral peak (above 2/T) of the heart position over the window (measured
      ``heart_position_m``, else ``truth_heart_position_m``), else the slave position's dominant
      peak in the physiological band 0.5-4 Hz.
    * HFCS: :func:`sinusoid_amplitude` of ``slave_position_{axis}_m`` near ``f_h`` (+- one raw
      bin), line removed (``detrend=True``, so the slow operator motion leaks less).
    * Heart amplitude: the same estimator on the heart position over the same window; if there is
      no heart position, ``heart_amplitude_m``; else NaN. ``hfcs_ratio = HFCS / heart amplitude``.
    * LFCS: :func:`low_frequency_amplitude` (largest amplitude above DC up to ``f_h / 2``, no
      detrending) of the slave position; the reference is the same estimator applied to
      ``force_scale * master_position_{axis}_m`` over the same window;
      ``lfcs_ratio = LFCS / reference``.

    The spectra are evaluated only in the bands these read (:class:`_BandSpectrum`; the same values
    as the FFT's); the heart frequency's search, when it is not given, takes the whole FFT.
    ``cross_checks=False`` leaves the least-squares cross-checks out (NaN), which the metrics do
    not use.
    """
    time = np.asarray(table["time_s"], dtype=np.float64)
    contact = column(table, "contact")
    if interval is None:
        interval = (firm_contact_interval(contact, time) if contact is not None else (0, 0))
    start, stop = interval
    nan = math.nan
    xs_all = column(table, f"slave_position_{axis}_m")
    xm_all = column(table, f"master_position_{axis}_m")
    heart_all, heart_name = heart_signal(table)
    period = sample_period(time[start:stop]) if stop - start >= 2 else nan
    window = _run_duration(time, start, stop, period)

    def seg(a: np.ndarray | None) -> np.ndarray | None:
        if a is None:
            return None
        s = _fill_gaps(a[start:stop])
        return s if s is not None and s.size >= _MIN_SAMPLES else None

    xs, xm, heart = seg(xs_all), seg(xm_all), seg(heart_all)
    ok = xs is not None and math.isfinite(period) and period > 0

    hfcs = hfcs_lsq = heart_amp = heart_lsq = nan
    a_src = "none"
    lfcs = f_lfcs = ref = f_ref = nan
    if ok:
        if heart_frequency_rad_s is not None and math.isfinite(heart_frequency_rad_s):
            f_heart, f_src = heart_frequency_rad_s / (2.0 * math.pi), "given"
        elif heart is not None:
            f_heart = dominant_frequency(heart, period)
            f_src = heart_name
        else:
            lo = max(_HEART_BAND_HZ[0], 2.0 / window)
            f_heart = dominant_frequency(xs, period, lo, _HEART_BAND_HZ[1])
            f_src = "slave_position"
    elif heart_frequency_rad_s is not None and math.isfinite(heart_frequency_rad_s):
        f_heart, f_src = heart_frequency_rad_s / (2.0 * math.pi), "given"
    else:
        f_heart, f_src = nan, "none"

    if ok and math.isfinite(f_heart):
        assert xs is not None
        band, low = _heart_band(xs.size, period, f_heart), _low_band(xs.size, period, 0.5 * f_heart)
        hfcs = _band_peak(xs, period, *band, detrend=True)[1]
        hfcs_lsq = sinusoid_amplitude_lsq(xs, period, f_heart, poly_order=3) if cross_checks else nan
        if heart is not None:
            heart_amp = _band_peak(heart, period, *band, detrend=True)[1]
            heart_lsq = sinusoid_amplitude_lsq(heart, period, f_heart, poly_order=3) if cross_checks else nan
            a_src = heart_name
        f_lfcs, lfcs = _band_peak(xs, period, *low, detrend=False)
        if xm is not None:
            f_ref, ref = _band_peak(force_scale * xm, period, *low, detrend=False)
    if a_src == "none" and heart is None and heart_amplitude_m is not None:
        heart_amp, a_src = float(heart_amplitude_m), "given"

    def ratio(a: float, b: float) -> float:
        return a / b if math.isfinite(a) and math.isfinite(b) and b != 0 else nan

    return SpectralAnalysis(
        start_index=int(start), stop_index=int(stop), window_s=float(window),
        sample_period_s=float(period),
        heart_frequency_hz=float(f_heart), heart_frequency_source=f_src,
        heart_amplitude_m=float(heart_amp), heart_amplitude_source=a_src,
        hfcs_m=float(hfcs), hfcs_ratio=ratio(hfcs, heart_amp),
        hfcs_lsq_m=float(hfcs_lsq), heart_amplitude_lsq_m=float(heart_lsq),
        lfcs_m=float(lfcs), lfcs_frequency_hz=float(f_lfcs),
        scaled_master_amplitude_m=float(ref), scaled_master_frequency_hz=float(f_ref),
        lfcs_ratio=ratio(lfcs, ref),
    )


def compute_metrics(table: Mapping[str, Any] | Any, force_scale: float, axis: str = "x",
                    heart_frequency_rad_s: float | None = None,
                    heart_amplitude_m: float | None = None,
                    wall_s: float | None = None) -> dict[str, float | int]:
    """The paper's metrics from a telemetry table (``{column: array}``, see :func:`load_telemetry`).

    ``force_scale`` is ``k_f``; ``axis`` the switched axis (the paper's simulation: ``"x"``).
    "Firm contact" is :func:`firm_contact_interval` of the ``contact`` column; "outside" is every
    other sample. Signals are the measured ones (``*_{axis}_*`` columns); means skip NaN samples.
    :func:`metrics_of_file` computes the same from a telemetry file in blocks, in memory that
    does not grow with the length of the run.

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
    """:func:`compute_metrics` of a telemetry CSV file (its first ``n_rows`` rows), read in blocks.

    Memory does not grow with the file's length: the whole-run metrics are sums and extremes
    taken block by block (:class:`MetricsAccumulator`), and only the firm-contact window's rows are
    kept for its spectra. The operator's force at the heart frequency, taken from the first to the
    last contact (which in a long run with many contacts spans most of it), is the same estimator
    evaluated only at the frequencies it reads (:func:`_streamed_sinusoid_amplitude`), in a second
    pass over the file when that span is more than the firm window. The values are those of
    :func:`compute_metrics` of :func:`load_telemetry`'s table, up to rounding (sums in another order).
    """
    names = telemetry_header(path)
    if "time_s" not in names:
        raise ValueError(f"{os.fspath(path)}: no time_s column")
    accumulator = MetricsAccumulator(names, force_scale, axis)
    for block in telemetry_blocks(path, accumulator.columns, n_rows=n_rows):
        accumulator.add(block)

    def rows(start: int, stop: int, wanted: list[str]) -> dict[str, np.ndarray]:
        last = stop if n_rows is None else min(stop, n_rows)
        parts = list(telemetry_blocks(path, wanted, n_rows=last, first_row=start))
        return {name: np.concatenate([part[name] for part in parts]) if parts else np.empty(0) for name in wanted}

    def span_amplitude(start: int, stop: int, frequency_hz: float) -> float:
        return _streamed_sinusoid_amplitude(
            path, accumulator.hand_force, start, stop, frequency_hz, accumulator.period, n_rows)

    return accumulator.finish(heart_frequency_rad_s, heart_amplitude_m, wall_s, rows, span_amplitude)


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
        if self._open is not None:
            self._close()
        kf = self.kf
        period = self.period
        firm = self._firm()
        start, stop = (firm.start, firm.stop) if firm is not None else (0, 0)
        has_contact = stop > start
        heart_name = next((name for name in ("heart_position_m", "truth_heart_position_m") if self._column(name)), None)
        window_columns = [name for name in self.window_columns
                          if name not in ("heart_position_m", "truth_heart_position_m") or name == heart_name]
        if firm is None:
            window = {name: np.empty(0) for name in window_columns}
        elif firm is self._best:
            window = {name: np.concatenate([part[name] for part in self._best_rows]) for name in window_columns}
        else:  # a run judged longest before the final sample period was known was not: read the firm one
            window = rows(start, stop, window_columns)
        self._best_rows = []
        spec = analyze_spectra(window, kf, self.axis, heart_frequency_rad_s, heart_amplitude_m,
                               interval=(0, stop - start), cross_checks=False)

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


# --------------------------------------------------------------------------------------------
# JSON
# --------------------------------------------------------------------------------------------


def metrics_to_json(metrics: Mapping[str, Any]) -> dict[str, float | int | None]:
    """JSON-facing copy of a metrics dict: NaN and +-inf become ``None`` (JSON ``null``).

    ``json.dumps(metrics_to_json(m), allow_nan=False)`` always succeeds.
    """
    return {key: json_value(value) for key, value in metrics.items()}


def json_value(value: Any) -> Any:
    """Numbers as JSON numbers (non-finite as null); strings as they are; lists and mappings
    (the safety report's fault records) value by value."""
    if value is None or isinstance(value, str):
        return value
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, Mapping):
        return {k: json_value(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_value(v) for v in value]
    v = float(value)
    return v if math.isfinite(v) else None


def metrics_from_json(data: Mapping[str, Any]) -> dict[str, float | int]:
    """Inverse of :func:`metrics_to_json`: ``None`` becomes NaN."""
    return {k: (math.nan if v is None else v) for k, v in data.items()}


def write_metrics_json(metrics: Mapping[str, Any], path: str | os.PathLike[str]) -> None:
    """Write :func:`metrics_to_json` of ``metrics`` to ``path`` (strict JSON, indented)."""
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(metrics_to_json(metrics), fh, indent=2, allow_nan=False)
        fh.write("\n")
