"""Plots like the paper's Fig. 4 (positions), Fig. 5 (forces) and Figs. 10-11 (a drawing trial), as PNG files.

Matplotlib's Agg canvas is used directly (``matplotlib.figure.Figure`` + ``FigureCanvasAgg``), not
``pyplot``: no display is needed, the global backend is left alone, and the functions are safe to
call from a worker thread. Long recordings are decimated by a plain stride to at most
:data:`MAX_POINTS` points per line (a 400k-row, 10 kHz run plots at 500 Hz, far above the 1.2 Hz
heart motion), so a plot takes well under two seconds.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from teleop.analysis import column, contact_runs, firm_contact_interval, heart_signal

__all__ = ["MAX_POINTS", "decimate", "plot_forces", "plot_positions", "plot_drawing_trial"]

#: Most points drawn per line.
MAX_POINTS = 20_000

_MASTER = "tab:blue"
_SLAVE = "#d62d8f"  # the paper's pink
_HEART = "0.45"
_FIRM = "#ffe9a8"
_OTHER_CONTACT = "#e6e6e6"


def decimate(n: int, max_points: int = MAX_POINTS, start: int = 0, stop: int | None = None
             ) -> slice:
    """A stride slice selecting at most ``max_points`` of the samples ``start:stop`` of ``n``."""
    stop = n if stop is None else min(stop, n)
    start = max(0, min(start, stop))
    step = max(1, int(np.ceil((stop - start) / max_points)))
    return slice(start, stop, step)


_HEART_LABELS = {"heart_position_m": "heart $x_e$ (tracker)", "truth_heart_position_m": "heart $x_e$ (true)"}


def _heart(table: Any) -> tuple[np.ndarray | None, str]:
    heart, source = heart_signal(table)
    return heart, _HEART_LABELS.get(source, "")


def _contact(table: Any, time: np.ndarray) -> tuple[list[tuple[int, int]], tuple[int, int]]:
    c = column(table, "contact")
    if c is None:
        return [], (0, 0)
    return contact_runs(c), firm_contact_interval(c, time)


def _shade(ax: Any, time: np.ndarray, runs: list[tuple[int, int]], firm: tuple[int, int]) -> None:
    """Firm contact in yellow, other contact episodes in light gray."""
    n = time.size
    for start, stop in runs:
        if (start, stop) == firm:
            continue
        ax.axvspan(time[start], time[min(stop, n - 1)], color=_OTHER_CONTACT, lw=0, zorder=0)
    if firm[1] > firm[0]:
        ax.axvspan(time[firm[0]], time[min(firm[1], n - 1)], color=_FIRM, lw=0, zorder=0,
                   label="firm contact")


def _save(fig: Figure, path: str | os.PathLike[str]) -> str:
    path = os.fspath(path)
    FigureCanvasAgg(fig)
    fig.savefig(path, format="png", dpi=110)
    return path


def plot_positions(table: Any, force_scale: float, axis: str, path: str | os.PathLike[str],
                   *, title: str | None = None) -> str:
    """Fig. 4: master, slave and heart positions (mm) against time; returns ``path``.

    Top panel, the whole run: master ``x_m`` dashed blue, slave ``x_s`` solid pink, heart ``x_e``
    dotted gray (tracker, else simulator truth), and ``k_f x_m`` thin blue when ``k_f != 1``; the
    firm-contact period shaded yellow, other contact episodes light gray. Bottom panel: a zoom on
    the contact onset, from 1 s before the first contact to 2 s into firm contact (the whole run
    if there is no contact).
    """
    t = np.asarray(table["time_s"], dtype=np.float64)
    n = t.size
    xm = column(table, f"master_position_{axis}_m")
    xs = column(table, f"slave_position_{axis}_m")
    heart, heart_label = _heart(table)
    runs, firm = _contact(table, t)

    fig = Figure(figsize=(10, 7.5))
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
        _shade(ax, t, runs, firm)
        ax.set_ylabel(f"position {axis} (mm)")
        ax.grid(True, alpha=0.3)
        if legend:
            ax.legend(loc="upper left", fontsize=8, ncol=3)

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
        ax_zoom.set_title(zoom_label, fontsize=9)
    ax_zoom.set_xlabel("time (s)")
    ax_full.set_title(title or f"positions, axis {axis} (Fig. 4)")
    fig.tight_layout()
    return _save(fig, path)


def plot_forces(table: Any, force_scale: float, axis: str, path: str | os.PathLike[str],
                *, title: str | None = None) -> str:
    """Fig. 5: ``k_f f_h`` against ``f_e`` and their error (N) against time; returns ``path``.

    Top panel: measured operator force ``f_h`` (thin solid blue), scaled ``k_f f_h`` (dash-dotted
    black), measured tissue force ``f_e`` (dotted pink), and the true tissue force when the table
    has it (thin gray). Bottom panel: ``k_f f_h - f_e``, with its mean absolute value over firm
    contact in the legend. Firm contact shaded as in :func:`plot_positions`.
    """
    t = np.asarray(table["time_s"], dtype=np.float64)
    n = t.size
    fh = column(table, f"hand_force_{axis}_n")
    fe = column(table, f"tissue_force_{axis}_n")
    fe_true = column(table, "truth_tissue_force_n")
    runs, firm = _contact(table, t)

    fig = Figure(figsize=(10, 6.5))
    ax_f, ax_e = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 2]})
    sl = decimate(n)
    tt = t[sl]
    if fh is not None:
        ax_f.plot(tt, fh[sl], "-", color=_MASTER, lw=0.8, alpha=0.8, label="$f_h$ (human-master)")
        ax_f.plot(tt, force_scale * fh[sl], "-.", color="k", lw=1.0,
                  label=f"$k_f f_h$ ($k_f$ = {force_scale:g})")
    if fe is not None:
        ax_f.plot(tt, fe[sl], ":", color=_SLAVE, lw=1.4, label="$f_e$ (slave-heart)")
    if fe_true is not None:
        ax_f.plot(tt, fe_true[sl], "-", color="0.5", lw=0.6, alpha=0.8, label="$f_e$ (true)")
    _shade(ax_f, t, runs, firm)
    ax_f.set_ylabel(f"force {axis} (N)")
    ax_f.grid(True, alpha=0.3)
    ax_f.legend(loc="upper left", fontsize=8, ncol=2)
    ax_f.set_title(title or f"forces, axis {axis} (Fig. 5)")

    if fh is not None and fe is not None:
        err = force_scale * fh - fe
        label = "$k_f f_h - f_e$"
        if firm[1] > firm[0]:
            seg = np.abs(err[firm[0]:firm[1]])
            seg = seg[np.isfinite(seg)]
            if seg.size:
                label += f" (firm-contact MAE {seg.mean():.3g} N)"
        ax_e.plot(tt, err[sl], "-", color="tab:green", lw=0.7, label=label)
        ax_e.legend(loc="upper left", fontsize=8)
    _shade(ax_e, t, runs, firm)
    ax_e.axhline(0.0, color="k", lw=0.5)
    ax_e.set_ylabel("force error (N)")
    ax_e.set_xlabel("time (s)")
    ax_e.grid(True, alpha=0.3)
    if n:
        ax_e.set_xlim(t[0], t[-1])
    fig.tight_layout()
    return _save(fig, path)


def plot_drawing_trial(table: Any, path: str | os.PathLike[str], *, title: str) -> str:
    """Figs. 10 and 11: one drawing trial, (a) along x and (b) along y; returns ``path``.

    Each panel: master position dashed blue and slave position solid pink (mm, left axis), the
    operator's force ``f_h`` dash-dotted black and the tissue force ``f_e`` dotted red (N, right
    axis), as the paper draws them; along x also the heart (dotted gray). The drawing (first ink
    to the finished line, ``truth_line_length_m``) is shaded.
    """
    time = np.asarray(table["time_s"], dtype=np.float64)
    sl = decimate(time.size)
    fig = Figure(figsize=(10, 7), layout="constrained")
    fig.suptitle(title)
    drawing = column(table, "truth_operator_drawing")
    strokes = np.flatnonzero(drawing > 0.5) if drawing is not None else np.array([], dtype=int)
    for row, axis in enumerate(("x", "y")):
        ax = fig.add_subplot(2, 1, row + 1)
        if strokes.size:
            ax.axvspan(time[strokes[0]], time[strokes[-1]], color=_FIRM, lw=0, zorder=0, label="drawing")
        for name, style, color, label in ((f"master_position_{axis}_m", "--", _MASTER, "master"),
                                          (f"slave_position_{axis}_m", "-", _SLAVE, "slave")):
            values = column(table, name)
            if values is not None:
                ax.plot(time[sl], 1e3 * values[sl], style, color=color, lw=1.0, label=label)
        if axis == "x":
            heart, label = _heart(table)
            if heart is not None:
                ax.plot(time[sl], 1e3 * heart[sl], ":", color=_HEART, lw=0.8, label=label)
        ax.set_ylabel(f"position {axis} (mm)")
        forces = ax.twinx()
        for name, style, color, label in ((f"hand_force_{axis}_n", "-.", "black", "$f_h$ (operator on master)"),
                                          (f"tissue_force_{axis}_n", ":", "tab:red", "$f_e$ (slave on tissue)")):
            values = column(table, name)
            if values is not None:
                forces.plot(time[sl], values[sl], style, color=color, lw=0.8, label=label)
        forces.set_ylabel(f"force {axis} (N)")
        ax.set_title(f"({'ab'[row]}) {axis} direction", loc="left", fontsize=10)
        handles = ax.get_legend_handles_labels()
        more = forces.get_legend_handles_labels()
        ax.legend(handles[0] + more[0], handles[1] + more[1], loc="upper left", fontsize=7, ncol=3)
    ax.set_xlabel("time (s)")
    return _save(fig, path)
