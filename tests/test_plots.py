"""Tests of teleop.plots: the figures' layout (one quantity per axes, legends outside the data,
every shading named) and the force low-pass, on small synthetic recordings."""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from teleop import plots  # noqa: E402

KF = 0.63
RATE_HZ = 1000.0
HEART_HZ = 64 / 60
NOISE_N = 0.07  # the simulated sensors' white noise, about


def _recording(seconds: float = 12.0, seed: int = 0) -> dict[str, np.ndarray]:
    """A 1 kHz recording with two short contact episodes (40 and 120 ms) before firm contact,
    noisy forces, and a drawing task (the columns of both the experiments and the study)."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * RATE_HZ)) / RATE_HZ
    heart = 0.0145 + 0.0045 * np.sin(2 * np.pi * HEART_HZ * t)
    contact = np.zeros_like(t)
    for start_s, stop_s in ((2.0, 2.04), (2.5, 2.62), (3.0, 10.0)):
        contact[(t >= start_s) & (t < stop_s)] = 1.0
    true_fe = contact * (1.2 + 0.3 * np.sin(2 * np.pi * HEART_HZ * t))
    fh = true_fe / KF
    drawing = ((t >= 4.0) & (t < 9.0)).astype(float)
    table = {
        "time_s": t,
        "contact": contact,
        "heart_position_m": heart,
        "truth_tissue_force_n": true_fe,
        "truth_operator_drawing": drawing,
    }
    for axis, scale in (("x", 1.0), ("y", 0.2)):
        master = 0.03 * np.clip(t / 3.0, 0.0, 1.0) * scale
        table[f"master_position_{axis}_m"] = master
        table[f"slave_position_{axis}_m"] = KF * master + (heart - heart[0]) * contact * scale
        table[f"hand_force_{axis}_n"] = scale * fh + rng.normal(0.0, NOISE_N, t.size)
        table[f"tissue_force_{axis}_n"] = scale * true_fe + rng.normal(0.0, NOISE_N, t.size)
    return table


def _figures(table: dict[str, np.ndarray]) -> dict[str, tuple[Figure, int]]:
    """Each figure with the number of panels it should have, drawn (so extents are final)."""
    figures = {
        "positions": (plots.positions_figure(table, KF, "x"), 2),
        "forces": (plots.forces_figure(table, KF, "x"), 2),
        "drawing": (plots.drawing_trial_figure(table, title="a drawing trial"), 4),
    }
    for fig, _ in figures.values():
        fig.canvas.draw()
    return figures


@pytest.fixture(scope="module")
def figures() -> dict[str, tuple[Figure, int]]:
    return _figures(_recording())


def _legends(fig: Figure) -> list:
    return [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None] + list(fig.legends)


def test_one_quantity_per_axes_no_twin_axes(figures):
    for name, (fig, panels) in figures.items():
        assert len(fig.axes) == panels, name  # a twinx would add an axes
        boxes = {tuple(np.round(ax.get_position().bounds, 4)) for ax in fig.axes}
        assert len(boxes) == panels, f"{name}: two axes share one box (twin axes)"
        for ax in fig.axes:
            assert ax.get_ylabel(), f"{name}: an axes without a y quantity"
            # one y label per box: a twin axes' label would sit on the right-hand side
            assert ax.yaxis.get_label_position() == "left", name


def test_legends_are_outside_every_data_area(figures):
    for name, (fig, _) in figures.items():
        legends = _legends(fig)
        assert legends, name
        renderer = fig.canvas.get_renderer()
        for legend in legends:
            box = legend.get_window_extent(renderer)
            for ax in fig.axes:
                data = ax.get_window_extent(renderer)
                overlap_w = min(box.x1, data.x1) - max(box.x0, data.x0)
                overlap_h = min(box.y1, data.y1) - max(box.y0, data.y0)
                assert overlap_w <= 0.5 or overlap_h <= 0.5, f"{name}: a legend overlaps a panel's data area"
            # and inside the figure (not cut off by the PNG's edge)
            assert fig.bbox.x0 <= box.x0 and box.x1 <= fig.bbox.x1 + 0.5, name


def _legend_colors(fig: Figure) -> list[tuple[float, ...]]:
    colors = []
    for legend in _legends(fig):
        for handle in legend.legend_handles:
            if hasattr(handle, "get_facecolor"):
                colors.append(tuple(np.round(to_rgba(handle.get_facecolor()), 3)))
    return colors


def test_every_shaded_span_is_named_in_a_legend(figures):
    for name, (fig, _) in figures.items():
        named = _legend_colors(fig)
        spans = [patch for ax in fig.axes for patch in ax.patches]
        assert spans, name
        for patch in spans:
            assert tuple(np.round(to_rgba(patch.get_facecolor()), 3)) in named, \
                f"{name}: a shaded span with no legend entry"


def test_short_contact_episodes_are_shaded_and_named_with_their_count(figures):
    for name in ("positions", "forces"):
        fig, _ = figures[name]
        top = fig.axes[0]
        assert len(top.patches) == 3, name  # two short episodes and firm contact
        labels = [text.get_text() for text in top.get_legend().get_texts()]
        assert "firm contact" in labels and "other contact episodes (2)" in labels, name


def _line(ax, label_start: str):
    lines = [line for line in ax.get_lines() if line.get_label().startswith(label_start)]
    assert len(lines) == 1, label_start
    return lines[0]


def _raw_trace_of(ax, line):
    """The unlabelled light line drawn in the same colour as ``line``: its raw samples."""
    raw = [other for other in ax.get_lines()
           if other is not line and other.get_label().startswith("_") and other.get_color() == line.get_color()]
    assert len(raw) == 1
    return raw[0]


def test_forces_are_drawn_filtered_over_a_lighter_raw_trace(figures):
    cases = [(figures["forces"][0].axes[0], "$f_h$"), (figures["forces"][0].axes[0], "$f_e$ (slave"),
             (figures["forces"][0].axes[1], "$k_f f_h - f_e$"),
             (figures["drawing"][0].axes[1], "$f_h$"), (figures["drawing"][0].axes[3], "$f_e$")]
    for ax, label in cases:
        line = _line(ax, label)
        raw = _raw_trace_of(ax, line)
        smooth, noisy = np.asarray(line.get_ydata()), np.asarray(raw.get_ydata())
        assert np.std(np.diff(smooth)) < 0.1 * np.std(np.diff(noisy)), label
        assert raw.get_alpha() is not None and raw.get_alpha() < 0.5 and raw.get_linewidth() < line.get_linewidth()
        title = ax.get_legend().get_title().get_text()
        if "MAE" not in title:  # the error panel's legend holds its MAE; the filter is named above it
            assert f"{plots.FORCE_CUTOFF_HZ:g} Hz low-pass" in title and "raw" in title


def test_lowpass_keeps_the_heartbeat_in_phase_and_removes_the_noise():
    t = np.arange(20_000) / RATE_HZ
    clean = 1.0 + 0.3 * np.sin(2 * np.pi * HEART_HZ * t)
    noisy = clean + np.random.default_rng(1).normal(0.0, NOISE_N, t.size)
    filtered = plots.lowpass(noisy, RATE_HZ)
    assert filtered is not None
    residual = filtered - clean
    assert np.std(residual) < 0.25 * NOISE_N  # about 1/5 of white noise over 500 Hz is left at 20 Hz
    # zero phase: no lag, so the residual has no component in quadrature with the heartbeat
    quadrature = 2 * np.mean(residual * np.cos(2 * np.pi * HEART_HZ * t))
    assert abs(quadrature) < 0.005


def test_lowpass_keeps_nan_gaps_and_refuses_what_it_cannot_filter():
    x = np.sin(np.linspace(0, 10, 2000))
    x[500:520] = np.nan
    out = plots.lowpass(x, RATE_HZ)
    assert out is not None
    assert np.isnan(out[500:520]).all() and np.isfinite(np.delete(out, range(500, 520))).all()
    assert plots.lowpass(x, 40.0) is None  # a 40 Hz recording cannot take a 20 Hz cutoff
    assert plots.lowpass(np.ones(5), RATE_HZ) is None
    assert plots.lowpass(np.full(100, np.nan), RATE_HZ) is None


def test_a_slowly_sampled_recording_is_drawn_raw_and_says_so(tmp_path):
    table = {name: values[::50] for name, values in _recording().items()}  # 20 Hz
    fig = plots.forces_figure(table, KF, "x")
    title = fig.axes[0].get_legend().get_title().get_text()
    assert "not filtered" in title and "20 Hz" in title
    assert os.path.getsize(plots.plot_forces(table, KF, "x", tmp_path / "f.png")) > 0


def test_the_plot_functions_write_the_pngs(tmp_path):
    table = _recording(seconds=6.0)
    paths = [plots.plot_positions(table, KF, "x", tmp_path / "p.png"),
             plots.plot_forces(table, KF, "x", tmp_path / "f.png"),
             plots.plot_drawing_trial(table, tmp_path / "d.png", title="trial")]
    for path in paths:
        with open(path, "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
