"""The paper's metrics (Cheng & Tavakoli, Table 4 / Table 5), computed from recorded telemetry.

Input is the controller service's telemetry table: one row per recorded control cycle, columns as
documented in the README (``time_s``, ``cycle``, ``contact``, ``heart_position_m``,
``master_position_x_m``, ``slave_position_x_m``, ``hand_force_x_n``, ``tissue_force_x_n``, ...).
Every metric is computed from the *measured* signals the controller saw; the simulator's ``truth_*``
columns are used only where a measured signal does not exist (see each function).

One module per job, their names re-exported here:

* :mod:`~teleop.analysis.loading`: reading a telemetry file, whole or in blocks (cut by rows);
* :mod:`~teleop.analysis.contact`: contact runs and the firm-contact period;
* :mod:`~teleop.analysis.spectral`: the spectral toolkit (amplitudes of sinusoids, its error bounds);
* :mod:`~teleop.analysis.compensation`: HFCS and LFCS over the firm-contact window;
* :mod:`~teleop.analysis.streaming`: the metrics over a table given block after block;
* :mod:`~teleop.analysis.metrics`: the metrics of a table, a file or any blocks, or of a run's rows
  as they are recorded (:class:`RecordedMetrics`), and their keys (:func:`metric_keys`, read off
  the metrics themselves);
* :mod:`~teleop.analysis.serialize`: the metrics as strict JSON (NaN as ``null``).
"""

from __future__ import annotations

from teleop.analysis.compensation import SpectralAnalysis, analyze_spectra, column, heart_signal
from teleop.analysis.contact import contact_episodes, contact_runs, firm_contact_interval, sample_period
from teleop.analysis.loading import BLOCK_BYTES, block_rows, load_telemetry, row_blocks, telemetry_blocks, telemetry_header
from teleop.analysis.metrics import (
    METRIC_KEYS,
    RecordedMetrics,
    compute_metrics,
    metric_keys,
    metrics_of_blocks,
    metrics_of_file,
)
from teleop.analysis.serialize import json_value, metrics_from_json, metrics_to_json, write_metrics_json
from teleop.analysis.spectral import (
    PAD_FACTOR,
    _band_peak,
    _BandSpectrum,
    _fill_gaps,
    _heart_band,
    _low_band,
    amplitude_spectrum,
    dominant_frequency,
    low_frequency_amplitude,
    naive_fft_amplitude,
    sinusoid_amplitude,
    sinusoid_amplitude_lsq,
    spectral_peak,
)
from teleop.analysis.streaming import MetricsAccumulator

__all__ = [
    "BLOCK_BYTES",
    "METRIC_KEYS",
    "PAD_FACTOR",
    "MetricsAccumulator",
    "RecordedMetrics",
    "SpectralAnalysis",
    "amplitude_spectrum",
    "analyze_spectra",
    "block_rows",
    "column",
    "compute_metrics",
    "contact_episodes",
    "contact_runs",
    "dominant_frequency",
    "firm_contact_interval",
    "heart_signal",
    "json_value",
    "load_telemetry",
    "low_frequency_amplitude",
    "metric_keys",
    "metrics_from_json",
    "metrics_of_blocks",
    "metrics_of_file",
    "metrics_to_json",
    "naive_fft_amplitude",
    "row_blocks",
    "sample_period",
    "sinusoid_amplitude",
    "sinusoid_amplitude_lsq",
    "spectral_peak",
    "telemetry_blocks",
    "telemetry_header",
    "write_metrics_json",
    # private helpers that teleop.plots and the tests use
    "_BandSpectrum",
    "_band_peak",
    "_fill_gaps",
    "_heart_band",
    "_low_band",
]
