"""The spectral toolkit: amplitudes of sinusoids in a sampled signal.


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


For long recordings the spectra can also be evaluated only in the bands the metrics read
(:class:`_BandSpectrum`: the zero-padded DFT at those grid frequencies, by a chirp convolution),
which gives the FFT's values up to rounding at a fraction of a 16x zero-padded FFT's cost, and can
be summed block after block.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

#: Minimum zero-padding factor of the spectral estimator (``nfft`` = next power of two >= this x n).
PAD_FACTOR = 16

#: Fewest samples over which a spectral amplitude is computed at all (otherwise NaN).
_MIN_SAMPLES = 16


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
    chirp = _chirp(2 * first_bin * (offset + i) + i * i, nfft, -1.0)
    kernel = _chirp_kernel(nfft, bins, size)
    # a row at a time: the transforms of all the rows at once held several arrays of rows x size
    # complex numbers together, 50 MB for a 19 s firm contact at 10 kHz, the largest part of a
    # long run's peak memory
    out = np.empty((rows.shape[0], bins), dtype=np.complex128)
    for r, row in enumerate(rows):
        out[r] = np.fft.ifft(np.fft.fft(row * chirp, size) * kernel)[:bins]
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
