"""Contact segmentation: the runs of ``contact == 1`` and the firm-contact period.

The paper computes its contact results over the "firm contact" period, "in which no switching
occurred". Here that is the longest uninterrupted run of ``contact == 1``
(:func:`firm_contact_interval`). Every other sample, including short contacts before and after it,
counts as "non-contact" (the paper: "the rest periods were treated as non-contact case").
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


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
