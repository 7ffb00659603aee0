"""The sweep's maps (PNG) and ``sweep.md``, and the analytic figures drawn on them.

Per point, seeds aggregated: the mean of the runs that ended ``ok``, their spread (standard
deviation; the line plots show every seed too), and a point with no ``ok`` run marked by what its
runs were (refused, failed, safety). A two-parameter grid is a heatmap per metric; one parameter a
line plot; a random design a scatter per pair of parameters.

Analytic figures, per point, from its configuration alone (``analytic``):

``analytic_pole_radius``
    the largest discrete closed-loop pole radius of the master's and the slave's PID loops on their
    robots' nominal models (``teleop.stability.pid_pole_radius``, the check ``validate`` makes);
    where it crosses 1 inside a map its contour, computed on a fine grid, is drawn.
``analytic_hfcs_ratio``
    the linear prediction of the HFCS ratio, ``|Z_e / (Z_s2 + Z_e)|`` at the heart's frequency:
    the tissue's impedance over the sum of it and the slave's contact reference model's; drawn
    beside the simulated ``hfcs_ratio``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from teleop.sweep.point import FAILED, OK, REFUSED, SAFETY

RADIUS = "analytic_pole_radius"
PREDICTED_HFCS = "analytic_hfcs_ratio"
#: a fine grid's side for the stability boundary
BOUNDARY_SAMPLES = 24
#: the most points sweep.md lists one by one
LISTED_POINTS = 80


# -- analytic figures ------------------------------------------------------------------------------

def analytic(raw: dict[str, Any]) -> dict[str, float]:
    """The point's analytic figures (module docstring); those its configuration cannot give are left out."""
    from pydantic import ValidationError

    from teleop.config import RunConfig

    try:
        run = RunConfig.model_validate(raw)
    except ValidationError:
        return {}
    out: dict[str, float] = {}
    radius = _pole_radius(run)
    if radius is not None:
        out[RADIUS] = radius
    predicted = _linear_hfcs_ratio(run)
    if predicted is not None:
        out[PREDICTED_HFCS] = predicted
    return out


def _section_model(section: Any) -> tuple[Any, Any] | None:
    """(backend class, parsed config) of a backend section, or None if it does not parse."""
    from drivers.registry import get_backend

    try:
        spec = get_backend(section.backend)
        return spec.load(), spec.config_model.model_validate(section.params())
    except Exception:  # noqa: BLE001 - an unknown backend or an invalid section: no analytic figure
        return None


def _pole_radius(run: Any) -> float | None:
    from teleop.stability import pid_pole_radius

    ctl = run.controller
    radii = []
    for role, spec in (("master", ctl.master), ("slave", ctl.slave)):
        section = run.devices.get(getattr(ctl.roles, f"{role}_robot"))
        plant = None
        for candidate in (section, section.simulated if section is not None else None):
            parsed = _section_model(candidate) if candidate is not None else None
            if parsed is not None:
                plant = parsed[0].nominal_transfer_function(parsed[1], ctl.axis)
            if plant is not None:
                break
        if plant is not None:
            radii.append(pid_pole_radius(plant[0], plant[1], spec.pid.kp, spec.pid.ki, spec.pid.kd, ctl.rate_hz))
    return max(radii) if radii else None


def _linear_hfcs_ratio(run: Any) -> float | None:
    parsed = _section_model(run.world) if run.world is not None else None
    world = parsed[1] if parsed is not None else None
    heart, tissue = getattr(world, "heart", None), getattr(world, "tissue", None)
    if heart is None or tissue is None:
        return None
    s = 1j * heart.frequency_rad_s
    z_e = tissue.mass_kg * s**2 + tissue.damping_ns_per_m * s + tissue.stiffness_n_per_m
    slave = run.controller.slave.contact.impedance()
    z_s2 = slave.mass_kg * s**2 + slave.damping_ns_per_m * s + slave.stiffness_n_per_m
    return float(abs(z_e / (z_s2 + z_e)))


# -- aggregation -------------------------------------------------------------------------------------

def aggregate(frame: pl.DataFrame, parameters: Sequence[str], metric: str) -> list[dict[str, Any]]:
    """Per point (its parameter values): mean, std and seeds' values of ``metric`` over its ok runs,
    the count of each status, and its analytic figures."""
    points = []
    for key, rows in frame.group_by(list(parameters), maintain_order=True):
        statuses = rows["status"].to_list()
        ok_rows = rows.filter(pl.col("status") == OK)
        values = ([v for v in ok_rows[metric].to_list() if v is not None and math.isfinite(v)]
                  if metric in rows.columns else [])
        entry: dict[str, Any] = dict(zip(parameters, key))
        entry.update(values=values, mean=float(np.mean(values)) if values else math.nan,
                     std=float(np.std(values, ddof=1)) if len(values) > 1 else math.nan,
                     counts={s: statuses.count(s) for s in (OK, REFUSED, FAILED, SAFETY)})
        for column in (RADIUS, PREDICTED_HFCS):
            if column in rows.columns and rows[column].null_count() < rows.height:
                entry[column] = float(rows[column].drop_nulls()[0])
        points.append(entry)
    return points


def _verdict(entry: dict[str, Any]) -> str:
    """What a point with no ok run was: its most frequent status."""
    counts = {k: v for k, v in entry["counts"].items() if k != OK}
    return max(counts, key=lambda k: counts[k])


def _numeric(values: Sequence[Any]) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def _log_axis(values: Sequence[float]) -> bool:
    return min(values) > 0 and max(values) / min(values) >= 10.0


def _edges(values: Sequence[float], log: bool) -> np.ndarray:
    """Cell edges around sorted grid values: midpoints (geometric on a log axis), extended at both ends."""
    x = np.log(values) if log else np.asarray(values, dtype=float)
    if x.size == 1:
        edges = np.array([x[0] - 0.5, x[0] + 0.5]) if not log else np.array([x[0] - 0.3, x[0] + 0.3])
    else:
        mid = (x[1:] + x[:-1]) / 2
        edges = np.concatenate([[x[0] - (mid[0] - x[0])], mid, [x[-1] + (x[-1] - mid[-1])]])
    return np.exp(edges) if log else edges


def _label(entry: dict[str, Any]) -> str:
    if not entry["values"]:
        return _verdict(entry)
    text = f"{entry['mean']:.3g}"
    return text + (f"\n±{entry['std']:.2g}" if math.isfinite(entry["std"]) else "")


# -- maps --------------------------------------------------------------------------------------------

def write_maps(frame: pl.DataFrame, parameters: Sequence[str], metrics: Sequence[str], out: Path,
               boundary_config: dict[str, Any] | None = None) -> list[Path]:
    """One PNG per metric under ``out``; ``boundary_config``: a point's configuration mapping, from
    which the stability boundary is computed on a fine grid (two numeric parameters)."""
    import matplotlib

    matplotlib.use("Agg")
    return [_write_map(frame, parameters, metric, out, boundary_config) for metric in metrics]


def _write_map(frame: pl.DataFrame, parameters: Sequence[str], metric: str, out: Path,
               boundary_config: dict[str, Any] | None) -> Path:
    points = aggregate(frame, parameters, metric)
    path = out / f"map_{metric}.png"
    if len(parameters) == 1:
        _line_plot(points, parameters[0], metric, path, boundary_config)
    elif len(parameters) == 2 and _is_grid(points, parameters):
        _heatmap(points, parameters, metric, path, boundary_config)
    else:
        _scatter(points, parameters, metric, path)
    return path


def _is_grid(points: list[dict[str, Any]], parameters: Sequence[str]) -> bool:
    xs, ys = ({p[name] for p in points} for name in parameters)
    return len(points) == len(xs) * len(ys)


_BOUNDARIES: dict[str, tuple[list[np.ndarray], np.ndarray] | None] = {}


def _boundary(boundary_config: dict[str, Any] | None, parameters: Sequence[str],
              ranges: Sequence[tuple[np.ndarray, bool]]) -> tuple[list[np.ndarray], np.ndarray] | None:
    """The analytic pole radius on a fine grid over the map's ranges (None if it does not apply);
    computed once for all the maps of a sweep."""
    if boundary_config is None:
        return None
    key = repr((sorted(boundary_config.items()), list(parameters), [(v.tolist(), log) for v, log in ranges]))
    if key not in _BOUNDARIES:
        _BOUNDARIES[key] = _fine_radius(boundary_config, parameters, ranges)
    return _BOUNDARIES[key]


def _fine_radius(boundary_config: dict[str, Any], parameters: Sequence[str],
                 ranges: Sequence[tuple[np.ndarray, bool]]) -> tuple[list[np.ndarray], np.ndarray] | None:
    from teleop.config import apply_overrides
    from teleop.sweep.spec import overrides_of

    axes = [np.geomspace(v.min(), v.max(), BOUNDARY_SAMPLES) if log else np.linspace(v.min(), v.max(), BOUNDARY_SAMPLES)
            for v, log in ranges]
    mesh = np.meshgrid(*axes, indexing="xy")
    radius = np.full(mesh[0].shape, np.nan)
    for index in np.ndindex(radius.shape):
        values = {name: float(m[index]) for name, m in zip(parameters, mesh)}
        radius[index] = analytic(apply_overrides(boundary_config, overrides_of(values))).get(RADIUS, math.nan)
    finite = radius[np.isfinite(radius)]
    if finite.size == 0 or not (finite.min() < 1.0 < finite.max()):
        return None
    return axes, radius


def _heatmap(points: list[dict[str, Any]], parameters: Sequence[str], metric: str, path: Path,
             boundary_config: dict[str, Any] | None) -> None:
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm, Normalize

    px, py = parameters
    xs, ys = (sorted({p[name] for p in points}, key=_order_key) for name in parameters)
    numeric = _numeric(xs) and _numeric(ys)
    predicted = metric == "hfcs_ratio" and all(PREDICTED_HFCS in p for p in points)
    panels = [("simulated", "mean")] + ([("linear prediction |Z_e / (Z_s2 + Z_e)|", PREDICTED_HFCS)] if predicted else [])
    fig, axes = plt.subplots(1, len(panels), figsize=(6.4 * len(panels), 4.8), squeeze=False)
    grids = {}
    for _, field in panels:
        grid = np.full((len(ys), len(xs)), np.nan)
        for p in points:
            grid[ys.index(p[py]), xs.index(p[px])] = p[field] if field != "mean" or p["values"] else np.nan
        grids[field] = grid
    finite = np.concatenate([g[np.isfinite(g)] for g in grids.values()])
    norm: Any = Normalize()
    if finite.size:
        positive = finite.min() > 0 and finite.max() / finite.min() >= 100.0
        norm = LogNorm(finite.min(), finite.max()) if positive else Normalize(finite.min(), finite.max())
    logs = (_log_axis(xs), _log_axis(ys)) if numeric else (False, False)
    ex, ey = (_edges(v, log) for v, log in zip((xs, ys), logs)) if numeric else (
        np.arange(len(xs) + 1) - 0.5, np.arange(len(ys) + 1) - 0.5)
    cx, cy = (np.asarray(xs, float), np.asarray(ys, float)) if numeric else (np.arange(len(xs)), np.arange(len(ys)))
    boundary = _boundary(boundary_config, parameters, [(cx, logs[0]), (cy, logs[1])]) if numeric else None
    for ax, (title, field) in zip(axes[0], panels):
        grid = grids[field]
        mesh = ax.pcolormesh(ex, ey, np.ma.masked_invalid(grid), norm=norm, cmap="viridis", shading="flat")
        for p in points:
            x, y = cx[xs.index(p[px])], cy[ys.index(p[py])]
            if field == "mean":
                text, missing = _label(p), not p["values"]
            else:
                text, missing = f"{p[field]:.3g}", False
            if missing:
                i, j = xs.index(p[px]), ys.index(p[py])
                ax.fill([ex[i], ex[i + 1], ex[i + 1], ex[i]], [ey[j], ey[j], ey[j + 1], ey[j + 1]],
                        facecolor="0.85", edgecolor="0.5", hatch="//" if _verdict(p) == REFUSED else "xx")
            ax.text(x, y, text, ha="center", va="center", fontsize=7, color="black" if missing else "white")
        if boundary is not None:
            (bx, by), radius = boundary
            contour = ax.contour(bx, by, radius, levels=[1.0], colors="red", linewidths=2.0)
            ax.clabel(contour, fmt={1.0: "pole radius 1"}, fontsize=7)
        if numeric:
            ax.set_xscale("log" if logs[0] else "linear")
            ax.set_yscale("log" if logs[1] else "linear")
        else:
            ax.set_xticks(cx, [str(v) for v in xs])
            ax.set_yticks(cy, [str(v) for v in ys])
        ax.set_xlabel(px)
        ax.set_ylabel(py)
        ax.set_title(f"{metric}: {title}" + (" (mean ± std over seeds)" if field == "mean" else ""), fontsize=9)
        fig.colorbar(mesh, ax=ax)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _order_key(value: Any) -> Any:
    return (0, value, "") if isinstance(value, (int, float)) and not isinstance(value, bool) else (1, 0, str(value))


def _line_plot(points: list[dict[str, Any]], parameter: str, metric: str, path: Path,
               boundary_config: dict[str, Any] | None) -> None:
    import matplotlib.pyplot as plt

    points = sorted(points, key=lambda p: _order_key(p[parameter]))
    xs = [p[parameter] for p in points]
    numeric = _numeric(xs)
    position = list(map(float, xs)) if numeric else list(range(len(xs)))
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for x, p in zip(position, points):
        ax.plot([x] * len(p["values"]), p["values"], ".", color="0.6")
    ok = [(x, p) for x, p in zip(position, points) if p["values"]]
    if ok:
        ax.errorbar([x for x, _ in ok], [p["mean"] for _, p in ok],
                    yerr=[p["std"] if math.isfinite(p["std"]) else 0.0 for _, p in ok], fmt="o-", capsize=3,
                    label="mean ± std over seeds (dots: each seed)")
    for x, p in zip(position, points):
        if not p["values"]:
            ax.axvline(x, color="0.7", linestyle=":")
            ax.annotate(_verdict(p), (x, 0.02), xycoords=("data", "axes fraction"), rotation=90, fontsize=7)
    if numeric and _log_axis(position):
        ax.set_xscale("log")
    if numeric and boundary_config is not None and len(position) > 1:
        _draw_radius_crossing(ax, boundary_config, parameter, np.asarray(position), _log_axis(position))
    if not numeric:
        ax.set_xticks(position, [str(v) for v in xs])
    ax.set_xlabel(parameter)
    ax.set_ylabel(metric)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _draw_radius_crossing(ax: Any, config: dict[str, Any], parameter: str, xs: np.ndarray, log: bool) -> None:
    from teleop.config import apply_overrides
    from teleop.sweep.spec import overrides_of

    fine = np.geomspace(xs.min(), xs.max(), 200) if log else np.linspace(xs.min(), xs.max(), 200)
    radius = np.array([analytic(apply_overrides(config, overrides_of({parameter: float(x)}))).get(RADIUS, math.nan)
                       for x in fine])
    crossings = np.flatnonzero(np.diff(np.sign(radius - 1.0)) != 0)
    for i in crossings:
        ax.axvline(fine[i], color="red", label="analytic stability boundary (pole radius 1)")


def _scatter(points: list[dict[str, Any]], parameters: Sequence[str], metric: str, path: Path) -> None:
    import matplotlib.pyplot as plt

    pairs = [(a, b) for i, a in enumerate(parameters) for b in parameters[i + 1:]]
    fig, axes = plt.subplots(1, len(pairs), figsize=(5.2 * len(pairs), 4.4), squeeze=False)
    values = np.array([p["mean"] for p in points])
    finite = values[np.isfinite(values)]
    for ax, (a, b) in zip(axes[0], pairs):
        shown = [p for p in points if p["values"]]
        mesh = ax.scatter([p[a] for p in shown], [p[b] for p in shown], c=[p["mean"] for p in shown], s=18,
                          cmap="viridis", vmin=finite.min() if finite.size else None,
                          vmax=finite.max() if finite.size else None)
        missing = [p for p in points if not p["values"]]
        if missing:
            ax.scatter([p[a] for p in missing], [p[b] for p in missing], marker="x", color="red", s=18,
                       label="no ok run (refused, failed or safety)")
            ax.legend(fontsize=7)
        for axis, name in ((ax.set_xscale, a), (ax.set_yscale, b)):
            column = [p[name] for p in points]
            if _numeric(column) and _log_axis(column):
                axis("log")
        ax.set_xlabel(a)
        ax.set_ylabel(b)
        fig.colorbar(mesh, ax=ax, label=f"{metric} (mean over seeds)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -- sweep.md ----------------------------------------------------------------------------------------

def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}" if math.isfinite(value) else "—"
    return str(value)


def _cell(p: dict[str, Any]) -> str:
    if not p["values"]:
        return _verdict(p)
    return _fmt(p["mean"]) + (f" ± {p['std']:.2g}" if math.isfinite(p["std"]) else "")


def markdown(frame: pl.DataFrame, parameters: Sequence[str], metrics: Sequence[str], *, title: str,
             bands: dict[str, tuple[float | None, float | None]], images: Sequence[Path]) -> str:
    """``sweep.md``: the counts, each map as a table, the acceptance bands, the images."""
    counts = {s: int((frame["status"] == s).sum()) for s in (OK, REFUSED, FAILED, SAFETY)}
    lines = [f"# {title}", "", f"{frame.height} runs: " + ", ".join(f"{n} {s}" for s, n in counts.items()), ""]
    for metric in metrics:
        points = aggregate(frame, parameters, metric)
        lines += [f"## {metric}", "", "mean ± std over the seeds' ok runs; a point with none says what its runs were", ""]
        if len(parameters) == 2 and _is_grid(points, parameters):
            lines += _grid_table(points, parameters)
        elif len(points) <= LISTED_POINTS:
            extra = [c for c in (RADIUS, PREDICTED_HFCS) if any(c in p for p in points)]
            lines += ["| " + " | ".join([*parameters, metric, *extra, "ok/runs"]) + " |",
                      "|" + "---|" * (len(parameters) + 2 + len(extra))]
            for p in sorted(points, key=lambda p: [_order_key(p[name]) for name in parameters]):
                cells = ([_fmt(p[name]) for name in parameters] + [_cell(p)]
                         + [f"{p.get(c, math.nan):.6g}" for c in extra])
                lines.append("| " + " | ".join(cells) + f" | {p['counts'][OK]}/{sum(p['counts'].values())} |")
        else:
            lines.append(f"({len(points)} points: see the map and results.parquet)")
        lines.append("")
    if bands:
        lines += _band_section(frame, parameters, bands)
    lines += [f"![{image.stem}]({image.name})" for image in images] + [""]
    return "\n".join(lines)


def _grid_table(points: list[dict[str, Any]], parameters: Sequence[str]) -> list[str]:
    px, py = parameters
    xs, ys = (sorted({p[name] for p in points}, key=_order_key) for name in parameters)
    by = {(p[px], p[py]): p for p in points}
    lines = [f"| {py} \\ {px} | " + " | ".join(_fmt(x) for x in xs) + " |", "|" + "---|" * (len(xs) + 1)]
    for y in ys:
        lines.append(f"| {_fmt(y)} | " + " | ".join(_cell(by[(x, y)]) for x in xs) + " |")
    if all(PREDICTED_HFCS in p for p in points):
        lines += ["", f"linear prediction {PREDICTED_HFCS} = |Z_e / (Z_s2 + Z_e)| at the heart frequency:", "",
                  lines[0], lines[1]]
        for y in ys:
            lines.append(f"| {_fmt(y)} | " + " | ".join(_fmt(by[(x, y)][PREDICTED_HFCS]) for x in xs) + " |")
    if all(RADIUS in p for p in points):
        lines += ["", f"{RADIUS} (the PID loops' discrete pole radius; >= 1 is refused by the checks):", "",
                  lines[0], lines[1]]
        for y in ys:
            lines.append(f"| {_fmt(y)} | " + " | ".join(f"{by[(x, y)][RADIUS]:.6g}" for x in xs) + " |")
    return lines


def in_bands(frame: pl.DataFrame, bands: dict[str, tuple[float | None, float | None]]) -> pl.Series:
    """Per row: an ok run with every banded metric present and within its band."""
    condition = pl.col("status") == OK
    for metric, (low, high) in bands.items():
        if metric not in frame.columns:
            return pl.Series("in_bands", [False] * frame.height)
        column = pl.col(metric)
        condition = condition & column.is_not_null() & column.is_not_nan()
        if low is not None:
            condition = condition & (column >= low)
        if high is not None:
            condition = condition & (column <= high)
    return frame.select(condition.alias("in_bands"))["in_bands"]


def _band_section(frame: pl.DataFrame, parameters: Sequence[str],
                  bands: dict[str, tuple[float | None, float | None]]) -> list[str]:
    held = frame.with_columns(in_bands(frame, bands))
    described = ", ".join(f"{m} in [{_fmt(lo) if lo is not None else '-inf'}, {_fmt(hi) if hi is not None else 'inf'}]"
                          for m, (lo, hi) in bands.items())
    lines = ["## Acceptance bands", "", f"{described}: held in {int(held['in_bands'].sum())} of {held.height} runs "
             "(a refused, failed or safety run holds none).", ""]
    for name in parameters:
        column = held[name].to_list()
        if not _numeric(column):
            continue
        unique = sorted(set(column))
        if len(unique) <= 6:  # a grid axis: by value
            bins = [(f"{_fmt(v)}", pl.col(name) == v) for v in unique]
            lines += [f"by {name}:", ""]
        else:  # a random design's axis: by quartile, each bin [low, high) but the last
            edges = np.quantile(np.asarray(column, dtype=float), [0.0, 0.25, 0.5, 0.75, 1.0])
            bins = [(f"{lo:.4g} .. {hi:.4g}", (pl.col(name) >= lo) & ((pl.col(name) < hi) if i < 3 else (pl.col(name) <= hi)))
                    for i, (lo, hi) in enumerate(zip(edges[:-1], edges[1:]))]
            lines += [f"by {name} (quartiles):", ""]
        lines += [f"| {name} | runs | held |", "|---|---|---|"]
        for label, condition in bins:
            part = held.filter(condition)
            share = float(part["in_bands"].mean() or 0.0) if part.height else math.nan
            lines.append(f"| {label} | {part.height} | {_fmt(share * 100)} % |")
        lines.append("")
    return lines
