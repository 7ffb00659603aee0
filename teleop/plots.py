"""Plots like the paper's Fig. 4 (positions), Fig. 5 (forces) and Figs. 10-11 (a drawing trial), as PNG files.

Matplotlib's Agg canvas is used directly (``matplotlib.figure.Figure`` + ``FigureCanvasAgg``), not
``pyplot``: no display is needed, the global backend is left alone, and the functions are safe to
call from a worker thread. Long recordings are decimated by a plain stride to at most
:data:`MAX_POINTS` points per line (a 400k-row, 10 kHz run plots at 500 Hz, far above the 1.2 Hz
heart motion), so a plot takes well under two seconds.

How the figures are laid out, so that a reader can read them:

- one quantity per axes: positions and forces sit in panels of their own, stacked on a shared
  time axis, never on twin y-axes;
- every legend stands to the right of its panel, outside the data area;
- a measured force is drawn low-pass filtered (:func:`lowpass`, zero-phase, :data:`FORCE_CUTOFF_HZ`)
  over a light trace of its raw samples, whose sensor noise would otherwise hide it; the force
  panels' legends say so;
- every shaded time span is named in a legend: firm contact, the other (shorter) contact
  episodes, the drawing.

``positions_figure``, ``forces_figure`` and ``drawing_trial_figure`` build the figures without
writing them (for tests and notebooks); ``plot_*`` write them as PNG files.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from scipy import signal

from teleop.analysis import _fill_gaps, column, contact_runs, firm_contact_interval, heart_signal, sample_period

__all__ = ["FORCE_CUTOFF_HZ", "MAX_POINTS", "decimate", "drawing_trial_figure", "forces_figure", "lowpass",
           "plot_drawing_trial", "plot_forces", "plot_positions", "positions_figure"]

#: Most points drawn per line.
MAX_POINTS = 20_000

#: Cutoff of the force low-pass. It keeps the heartbeat (1.07 Hz) and its first harmonics and a
#: contact loss of the study's 50 ms, and removes most of the sensors' white noise (at 1 kHz the
#: noise spans 500 Hz, so about 1/5 of its standard deviation is left).
FORCE_CUTOFF_HZ = 20.0

_MASTER = "tab:blue"
_SLAVE = "#d62d8f"  # the paper's pink
_HEART = "0.45"
_FIRM = "#ffe9a8"
_OTHER_CONTACT = "#d9d9d9"
_HAND_FORCE = "tab:blue"
_SCALED_HAND_FORCE = "black"
_TISSUE_FORCE = "#d62d8f"
_FORCE_ERROR = "tab:green"

# The raw force samples under their filtered line: light and thin, so that the filtered line
# reads on top while the band still shows how noisy the measurement is.
_RAW_ALPHA = 0.25
_RAW_LW = 0.4


def decimate(n: int, max_points: int = MAX_POINTS, start: int = 0, stop: int | None = None
             ) -> slice:
    """A stride slice selecting at most ``max_points`` of the samples ``start:stop`` of ``n``."""
    stop = n if stop is None else min(stop, n)
    start = max(0, min(start, stop))
    step = max(1, int(np.ceil((stop - start) / max_points)))
    return slice(start, stop, step)


def lowpass(values: np.ndarray, sample_rate_hz: float, cutoff_hz: float = FORCE_CUTOFF_HZ) -> np.ndarray | None:
    """``values`` through a zero-phase low-pass: a 2nd-order Butterworth run forward and backward.

    Forward-backward filtering (``scipy.signal.sosfiltfilt``) has no phase lag, so a filtered
    force lines up in time with the positions and the contact shading; the response is the
    Butterworth's squared (4th-order roll-off, -6 dB at ``cutoff_hz``). NaN samples are bridged
    by linear interpolation for the filter and are NaN again in the result. Returns None where the
    filter cannot be applied: fewer than 2 finite samples or too few for the filter's padding, or
    a recording sampled too slowly for the cutoff (a decimated telemetry).
    """
    values = np.asarray(values, dtype=np.float64)
    # 0.4, not the Nyquist 0.5: a design at the Nyquist frequency is degenerate.
    if not (math.isfinite(sample_rate_hz) and 0.0 < cutoff_hz < 0.4 * sample_rate_hz):
        return None
    filled = _fill_gaps(values, max_nan_fraction=1.0)
    sos = signal.butter(2, cutoff_hz, fs=sample_rate_hz, output="sos")
    if filled is None or filled.size <= 3 * (2 * len(sos) + 1):  # sosfiltfilt's default padding
        return None
    out = signal.sosfiltfilt(sos, filled)
    out[~np.isfinite(values)] = np.nan
    return out


def _sample_rate_hz(time: np.ndarray) -> float:
    period = sample_period(time)
    return 1.0 / period if math.isfinite(period) and period > 0 else math.nan


def _rate_text(rate_hz: float) -> str:
    if not math.isfinite(rate_hz):
        return "raw"
    return f"{rate_hz / 1e3:.3g} kHz" if rate_hz >= 1e3 else f"{rate_hz:.3g} Hz"


def _force_legend_title(rate_hz: float, filtered: bool) -> str:
    """What the force lines are: the legend title of a force panel."""
    if not filtered:
        return f"forces: raw samples ({_rate_text(rate_hz)}), not filtered"
    return (f"lines: {FORCE_CUTOFF_HZ:g} Hz low-pass\n(zero-phase Butterworth)\n"
            f"light: raw samples ({_rate_text(rate_hz)})")


def _plot_force(ax: Any, time: np.ndarray, raw: np.ndarray, sl: slice, rate_hz: float, *, color: str,
                label: str, lw: float = 1.2) -> bool:
    """One measured force: its low-pass line over a light trace of its raw samples.

    Filtered at full rate, decimated afterwards (a stride over the raw noise would alias it into
    the line). Draws the raw samples as the line if they cannot be filtered; returns whether
    they were.
    """
    filtered = lowpass(raw, rate_hz)
    if filtered is None:
        ax.plot(time[sl], raw[sl], "-", color=color, lw=0.8, label=label)
        return False
    ax.plot(time[sl], raw[sl], "-", color=color, lw=_RAW_LW, alpha=_RAW_ALPHA, zorder=1)
    ax.plot(time[sl], filtered[sl], "-", color=color, lw=lw, label=label, zorder=3)
    return True


def _legend_right(ax: Any, **kwargs: Any) -> Any:
    """The panel's legend to the right of it, outside the data area (the layout makes room)."""
    return ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=8,
                     title_fontsize=8, alignment="left", **kwargs)


_HEART_LABELS = {"heart_position_m": "heart $x_e$ (tracker)", "truth_heart_position_m": "heart $x_e$ (true)"}


def _heart(table: Any) -> tuple[np.ndarray | None, str]:
    heart, source = heart_signal(table)
    return heart, _HEART_LABELS.get(source, "")


def _contact(table: Any, time: np.ndarray) -> tuple[list[tuple[int, int]], tuple[int, int]]:
    c = column(table, "contact")
    if c is None:
        return [], (0, 0)
    return contact_runs(c), firm_contact_interval(c, time)


def _shade(ax: Any, time: np.ndarray, runs: list[tuple[int, int]], firm: tuple[int, int], *,
           named: bool) -> None:
    """Firm contact in yellow, every other contact episode in gray; ``named``: each kind once in the legend.

    The other episodes are shorter than firm contact by definition (firm contact is the longest),
    often a few tens of ms, so their gray is darker than the yellow to stay visible as slivers.
    """
    n = time.size
    others = [run for run in runs if run != firm]
    for i, (start, stop) in enumerate(others):
        label = f"other contact episodes ({len(others)})" if named and i == 0 else None
        ax.axvspan(time[start], time[min(stop, n - 1)], color=_OTHER_CONTACT, lw=0, zorder=0, label=label)
    if firm[1] > firm[0]:
        ax.axvspan(time[firm[0]], time[min(firm[1], n - 1)], color=_FIRM, lw=0, zorder=0,
                   label="firm contact" if named else None)


def _new_figure(width_in: float, height_in: float) -> Figure:
    """A figure on its own Agg canvas (no pyplot), laid out by constrained layout, which makes room
    for the legends outside the panels."""
    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: str | os.PathLike[str]) -> str:
    path = os.fspath(path)
    fig.savefig(path, format="png", dpi=110)
    return path


def positions_figure(table: Any, force_scale: float, axis: str, *, title: str | None = None) -> Figure:
    """The figure of :func:`plot_positions`, not yet written."""
    t = np.asarray(table["time_s"], dtype=np.float64)
    n = t.size
    xm = column(table, f"master_position_{axis}_m")
    xs = column(table, f"slave_position_{axis}_m")
    heart, heart_label = _heart(table)
    runs, firm = _contact(table, t)

    fig = _new_figure(11, 7.5)
    ax_full, ax_zoom = fig.subplots(2, 1, gridspec_kw={"height_ratios": [3, 2]})

    def draw(ax: Any, sl: slice, legend: bool) -> None:
        tt = t[sl]
        if heart is not None:
            ax.plot(tt, heart[sl] * 1e3, ":", color=_HEART, lw=1.6, label=heart_label)
        if xm is not None:
            ax.plot(tt, xm[sl] * 1e3, "--", color=_MASTER, lw=1.4, label="master $x_m$")
            if force_scale != 1.0:
                ax.plot(tt, force_scale * xm[sl] * 1e3, "-", color=_MASTER, lw=0.7, alpha=0.6,
                        label=f"$k_f x_m$ ($k_f$ = {force_scale:g})")
        if xs is not None:
            ax.plot(tt, xs[sl] * 1e3, "-", color=_SLAVE, lw=1.1, label="slave $x_s$")
        # The zoom shows the same lines and spans as the whole run: one legend, on the top panel.
        _shade(ax, t, runs, firm, named=legend)
        ax.set_ylabel(f"position {axis} (mm)")
        ax.grid(True, alpha=0.3)
        if legend:
            _legend_right(ax)

    if n:
        draw(ax_full, decimate(n), legend=True)
        ax_full.set_xlim(t[0], t[-1])
        if runs:
            first = runs[0][0]
            onset = firm[0] if firm[1] > firm[0] else first
            z0 = int(np.searchsorted(t, t[first] - 1.0))
            z1 = int(np.searchsorted(t, t[onset] + 2.0))
            zoom_label = "contact onset (zoom)"
        else:
            z0, z1 = 0, n
            zoom_label = "no contact"
        z1 = max(z1, min(z0 + 2, n))
        draw(ax_zoom, decimate(n, start=z0, stop=z1), legend=False)
        ax_zoom.set_xlim(t[z0], t[min(z1, n) - 1])
        ax_zoom.set_title(f"{zoom_label}: {t[z0]:.1f} to {t[min(z1, n) - 1]:.1f} s", fontsize=9)
    ax_zoom.set_xlabel("time (s)")
    ax_full.set_title(title or f"positions, axis {axis} (Fig. 4)")
    return fig


def plot_positions(table: Any, force_scale: float, axis: str, path: str | os.PathLike[str],
                   *, title: str | None = None) -> str:
    """Fig. 4: master, slave and heart positions (mm) against time; returns ``path``.

    Top panel, the whole run: master ``x_m`` dashed blue, slave ``x_s`` solid pink, heart ``x_e``
    dotted gray (tracker, else simulator truth), and ``k_f x_m`` thin blue when ``k_f != 1``; the
    firm-contact period shaded yellow, other contact episodes gray, the legend to the right.
    Bottom panel: a zoom on the contact onset, from 1 s before the first contact to 2 s into firm
    contact (the whole run if there is no contact).
    """
    return _save(positions_figure(table, force_scale, axis, title=title), path)


def forces_figure(table: Any, force_scale: float, axis: str, *, title: str | None = None) -> Figure:
    """The figure of :func:`plot_forces`, not yet written."""
    t = np.asarray(table["time_s"], dtype=np.float64)
    n = t.size
    rate_hz = _sample_rate_hz(t)
    fh = column(table, f"hand_force_{axis}_n")
    fe = column(table, f"tissue_force_{axis}_n")
    fe_true = column(table, "truth_tissue_force_n")
    runs, firm = _contact(table, t)

    fig = _new_figure(11, 6.5)
    ax_f, ax_e = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 2]})
    sl = decimate(n)
    tt = t[sl]
    filtered = True
    if fh is not None:
        filtered &= _plot_force(ax_f, t, fh, sl, rate_hz, color=_HAND_FORCE, label="$f_h$ (human-master)")
        # k_f f_h is f_h scaled: its raw band would only repeat f_h's noise over f_e's, so the
        # line alone (filtered like f_h when f_h is).
        scaled = lowpass(force_scale * fh, rate_hz)
        ax_f.plot(tt, (force_scale * fh if scaled is None else scaled)[sl], "-", color=_SCALED_HAND_FORCE,
                  lw=1.8, zorder=2, label=f"$k_f f_h$ ($k_f$ = {force_scale:g})")
    if fe is not None:
        filtered &= _plot_force(ax_f, t, fe, sl, rate_hz, color=_TISSUE_FORCE, label="$f_e$ (slave-heart)",
                                lw=1.0)
    if fe_true is not None:
        # The simulator's true force has no sensor noise: drawn as it is.
        ax_f.plot(tt, fe_true[sl], ":", color="0.35", lw=0.8, zorder=4, label="$f_e$ (true, unfiltered)")
    _shade(ax_f, t, runs, firm, named=True)
    ax_f.set_ylabel(f"force {axis} (N)")
    ax_f.grid(True, alpha=0.3)
    ax_f.set_title(title or f"forces, axis {axis} (Fig. 5)")

    if fh is not None and fe is not None:
        err = force_scale * fh - fe
        mae_title = None
        if firm[1] > firm[0]:
            seg = np.abs(err[firm[0]:firm[1]])
            seg = seg[np.isfinite(seg)]
            if seg.size:
                mae_title = f"firm-contact MAE {seg.mean():.3g} N\n(of the raw samples)"
        filtered &= _plot_force(ax_e, t, err, sl, rate_hz, color=_FORCE_ERROR, label="$k_f f_h - f_e$")
        _legend_right(ax_e, title=mae_title)
    _shade(ax_e, t, runs, firm, named=False)  # the same spans as the top panel, named there
    ax_e.axhline(0.0, color="k", lw=0.5)
    ax_e.set_ylabel("force error (N)")
    ax_e.set_xlabel("time (s)")
    ax_e.grid(True, alpha=0.3)
    _legend_right(ax_f, title=_force_legend_title(rate_hz, filtered))
    if n:
        ax_e.set_xlim(t[0], t[-1])
    return fig


def plot_forces(table: Any, force_scale: float, axis: str, path: str | os.PathLike[str],
                *, title: str | None = None) -> str:
    """Fig. 5: ``k_f f_h`` against ``f_e`` and their error (N) against time; returns ``path``.

    Top panel: measured operator force ``f_h`` (blue), scaled ``k_f f_h`` (black), measured
    tissue force ``f_e`` (pink), each measured force low-pass filtered over a light trace of its
    raw samples, and the true tissue force when the table has it (dotted gray). Bottom panel:
    ``k_f f_h - f_e`` (filtered over raw), with the mean absolute value of its raw samples over
    firm contact in the legend. Contact shaded as in :func:`plot_positions`; legends to the right.
    """
    return _save(forces_figure(table, force_scale, axis, title=title), path)


def drawing_trial_figure(table: Any, *, title: str) -> Figure:
    """The figure of :func:`plot_drawing_trial`, not yet written."""
    time = np.asarray(table["time_s"], dtype=np.float64)
    rate_hz = _sample_rate_hz(time)
    sl = decimate(time.size)
    fig = _new_figure(11, 10)
    fig.suptitle(title)
    panels = fig.subplots(4, 1, sharex=True)
    drawing = column(table, "truth_operator_drawing")
    strokes = np.flatnonzero(drawing > 0.5) if drawing is not None else np.array([], dtype=int)
    for row, axis in enumerate(("x", "y")):
        ax_pos, ax_force = panels[2 * row], panels[2 * row + 1]
        for ax in (ax_pos, ax_force):
            if strokes.size:
                ax.axvspan(time[strokes[0]], time[strokes[-1]], color=_FIRM, lw=0, zorder=0,
                           label="drawing (first stroke\nto the finished line)")
            ax.grid(True, alpha=0.3)

        for name, style, color, label in ((f"master_position_{axis}_m", "--", _MASTER, "master"),
                                          (f"slave_position_{axis}_m", "-", _SLAVE, "slave")):
            values = column(table, name)
            if values is not None:
                ax_pos.plot(time[sl], 1e3 * values[sl], style, color=color, lw=1.0, label=label)
        if axis == "x":
            heart, label = _heart(table)
            if heart is not None:
                ax_pos.plot(time[sl], 1e3 * heart[sl], ":", color=_HEART, lw=0.8, label=label)
        ax_pos.set_ylabel(f"position {axis} (mm)")
        ax_pos.set_title(f"({'ab'[row]}) {axis} direction", loc="left", fontsize=10)
        _legend_right(ax_pos)

        filtered = True
        for name, color, label in ((f"hand_force_{axis}_n", _SCALED_HAND_FORCE, "$f_h$ (operator on master)"),
                                   (f"tissue_force_{axis}_n", "tab:red", "$f_e$ (slave on tissue)")):
            values = column(table, name)
            if values is not None:
                filtered &= _plot_force(ax_force, time, values, sl, rate_hz, color=color, label=label)
        ax_force.set_ylabel(f"force {axis} (N)")
        _legend_right(ax_force, title=_force_legend_title(rate_hz, filtered))
    panels[-1].set_xlabel("time (s)")
    if time.size:
        panels[-1].set_xlim(time[0], time[-1])
    return fig


def plot_drawing_trial(table: Any, path: str | os.PathLike[str], *, title: str) -> str:
    """Figs. 10 and 11: one drawing trial, (a) along x and (b) along y; returns ``path``.

    Four panels on one time axis: per direction, the positions (master dashed blue, slave solid
    pink; along x also the heart, dotted gray) in mm, then the forces (the operator's ``f_h``
    black, the tissue force ``f_e`` red; low-pass filtered over light raw traces) in N. The
    paper draws each direction's positions and forces on twin y-axes; here each quantity has its
    own panel. The drawing (first stroke to the finished line, ``truth_operator_drawing``) is
    shaded and named in every legend.
    """
    return _save(drawing_trial_figure(table, title=title), path)
