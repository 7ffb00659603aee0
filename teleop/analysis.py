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
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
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
    "load_telemetry",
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
    with open(path, encoding="utf-8", newline="") as fh:
        header = fh.readline().strip().lstrip("\ufeff")
    if not header:
        raise ValueError(f"{path}: empty telemetry file (no header line)")
    names = [name.strip() for name in header.split(",")]
    if len(set(names)) != len(names):
        raise ValueError(f"{path}: duplicate column names in the header")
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


def _parabolic_peak(freqs: np.ndarray, amp: np.ndarray, k: int) -> tuple[float, float]:
    """Parabola through ``amp[k-1:k+2]``: the vertex's (frequency, value)."""
    if 0 < k < amp.size - 1:
        a, b, c = amp[k - 1], amp[k], amp[k + 1]
        denom = a - 2.0 * b + c
        if denom < 0.0 and b >= a and b >= c:
            p = 0.5 * (a - c) / denom  # in (-0.5, 0.5) grid steps
            df = freqs[1] - freqs[0]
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
                    interval: tuple[int, int] | None = None) -> SpectralAnalysis:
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
        # Each spectrum once (a 16x zero-padded FFT of the window costs ~0.15 s at 250k samples).
        xs_hi = amplitude_spectrum(xs, period, detrend=True)
        heart_hi = amplitude_spectrum(heart, period, detrend=True) if heart is not None else None
        if heart_frequency_rad_s is not None and math.isfinite(heart_frequency_rad_s):
            f_heart, f_src = heart_frequency_rad_s / (2.0 * math.pi), "given"
        elif heart_hi is not None:
            f_heart = dominant_frequency(heart, period, spectrum=heart_hi)
            f_src = heart_name
        else:
            lo = max(_HEART_BAND_HZ[0], 2.0 / window)
            f_heart = dominant_frequency(xs, period, lo, _HEART_BAND_HZ[1], spectrum=xs_hi)
            f_src = "slave_position"
    elif heart_frequency_rad_s is not None and math.isfinite(heart_frequency_rad_s):
        f_heart, f_src = heart_frequency_rad_s / (2.0 * math.pi), "given"
    else:
        f_heart, f_src = nan, "none"

    if ok and math.isfinite(f_heart):
        hfcs = sinusoid_amplitude(xs, period, f_heart, spectrum=xs_hi)
        hfcs_lsq = sinusoid_amplitude_lsq(xs, period, f_heart, poly_order=3)
        if heart_hi is not None:
            heart_amp = sinusoid_amplitude(heart, period, f_heart, spectrum=heart_hi)
            heart_lsq = sinusoid_amplitude_lsq(heart, period, f_heart, poly_order=3)
            a_src = heart_name
        f_max = 0.5 * f_heart
        f_lfcs, lfcs = low_frequency_amplitude(xs, period, f_max)
        if xm is not None:
            f_ref, ref = low_frequency_amplitude(force_scale * xm, period, f_max)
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
    nan = math.nan
    time = np.asarray(table["time_s"], dtype=np.float64)
    n = time.size
    contact = column(table, "contact")
    start, stop = firm_contact_interval(contact, time) if contact is not None else (0, 0)
    in_firm = np.zeros(n, dtype=bool)
    in_firm[start:stop] = True
    has_contact = stop > start
    kf = float(force_scale)

    xs = column(table, f"slave_position_{axis}_m")
    xm = column(table, f"master_position_{axis}_m")
    fh = column(table, f"hand_force_{axis}_n")
    fe = column(table, f"tissue_force_{axis}_n")
    heart, _ = heart_signal(table)

    spec = analyze_spectra(table, kf, axis, heart_frequency_rad_s, heart_amplitude_m,
                           interval=(start, stop))

    def tracking(robot: str) -> float:
        err = column(table, f"{robot}_error_{axis}_m")
        if err is None:
            ref = column(table, f"{robot}_reference_{axis}_m")
            pos = column(table, f"{robot}_position_{axis}_m")
            if ref is None or pos is None:
                return nan
            err = ref - pos
        return _nanmean_abs(err)

    force_mae = (_nanmean_abs(kf * fh[in_firm] - fe[in_firm])
                 if has_contact and fh is not None and fe is not None else nan)
    noncontact = (_nanmean_abs(xs[~in_firm] - kf * xm[~in_firm])
                  if xs is not None and xm is not None and (~in_firm).any() else nan)
    contact_mae = nan
    if has_contact and xs is not None and xm is not None and heart is not None:
        h = heart[start:stop]
        finite = np.flatnonzero(np.isfinite(h))
        if finite.size:
            x_e = h - h[finite[0]]
            contact_mae = _nanmean_abs(xs[start:stop] - (kf * xm[start:stop] + x_e))

    fh_heart = nan
    touching = np.flatnonzero(_contact_mask(contact)) if contact is not None else np.array([], dtype=int)
    if fh is not None and touching.size and math.isfinite(spec.heart_frequency_hz):
        span = _fill_gaps(fh[touching[0]:touching[-1] + 1])
        span_period = sample_period(time[touching[0]:touching[-1] + 1]) if touching.size >= 2 else nan
        if span is not None and span.size >= _MIN_SAMPLES and math.isfinite(span_period):
            fh_heart = sinusoid_amplitude(span, span_period, spec.heart_frequency_hz, detrend=True)

    period = sample_period(time)
    cycle = column(table, "cycle")
    if cycle is not None:
        cyc_ok = np.flatnonzero(np.isfinite(cycle) & np.isfinite(time))
        cycles = int(cycle[cyc_ok[-1]]) + 1 if cyc_ok.size else n
        if cyc_ok.size >= 2 and cycle[cyc_ok[-1]] != cycle[cyc_ok[0]]:
            control_dt = float((time[cyc_ok[-1]] - time[cyc_ok[0]])
                               / (cycle[cyc_ok[-1]] - cycle[cyc_ok[0]]))
        else:
            control_dt = period
    else:
        cycles, control_dt = n, period
    sim_time = cycles * control_dt if math.isfinite(control_dt) else (
        float(time[-1]) if n else nan)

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
        "contact_episodes": contact_episodes(contact) if contact is not None else 0,
        "firm_contact_start_s": float(time[start]) if has_contact else nan,
        "firm_contact_s": _run_duration(time, start, stop, period) if has_contact else 0.0,
        "fh_heart_amplitude_n": float(fh_heart),
        "max_fh_n": _nanmax(fh),
        "max_fe_n": _nanmax(fe),
        "cycles": int(cycles),
        "sim_time_s": float(sim_time),
        "wall_s": float(wall_s) if wall_s is not None else nan,
    }
    if "truth_tissue_force_n" in _columns(table):
        metrics["max_true_fe_n"] = _nanmax(column(table, "truth_tissue_force_n"))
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
