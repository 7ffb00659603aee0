"""HFCS and LFCS over the firm-contact window: how much of the heart's motion and of the
operator's the slave follows (:func:`analyze_spectra`), and the table's columns it reads."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from teleop.analysis.contact import _run_duration, firm_contact_interval, sample_period
from teleop.analysis.spectral import (
    _MIN_SAMPLES,
    _band_peak,
    _fill_gaps,
    _heart_band,
    _low_band,
    dominant_frequency,
    sinusoid_amplitude_lsq,
)

#: Physiological heart-rate band (Hz) searched when neither a heart frequency nor a heart position
#: is available: 30-240 bpm.
_HEART_BAND_HZ = (0.5, 4.0)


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
