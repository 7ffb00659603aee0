"""The numbers Cheng & Tavakoli report, and a side-by-side table of a run against them.

``PAPER_RESULTS[scenario]`` holds the paper's values in SI units under the keys of
:func:`teleop.analysis.compute_metrics` (ratios as fractions), plus two reference amplitudes the
paper lists beside its ratios, ``heart_amplitude_m`` (the denominator of ``hfcs_ratio``) and
``scaled_master_amplitude_m`` (``k_f x_m``'s low-frequency amplitude, the denominator of
``lfcs_ratio``). A run's metrics carry these implicitly (``hfcs_m / hfcs_ratio``,
``lfcs_m / lfcs_ratio``); :func:`comparison_table` derives them.

Scenarios: ``"sim_mva"`` / ``"sim_stc"`` are the simulation's scenario 1 (mitral valve
annuloplasty, ``k_f = 0.63``) and 2 (soft tissue cutting, ``k_f = 1``), Table 4 and Sec. 4's text;
``"exp_mva"`` / ``"exp_stc"`` the same scenarios in the experiments, Table 5.

Known inconsistency in the paper: Table 5, scenario 2 gives HFCS 4.12 mm of a 4.5 mm heart motion
and a ratio of 93.6%, but 4.12 / 4.5 = 91.6%. Both printed values are kept as printed.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping
from typing import Any

__all__ = [
    "PAPER_RESULTS",
    "SCENARIO_FORCE_SCALE",
    "REPLICATION_CRITERIA",
    "comparison_table",
    "check_replication",
    "scenario_name",
]

PAPER_RESULTS: dict[str, dict[str, float]] = {
    # Table 4 (simulation), scenario 1; contact MAE printed as 1.73 mm.
    "sim_mva": {
        "hfcs_m": 4.67e-3,
        "heart_amplitude_m": 5.0e-3,
        "hfcs_ratio": 0.934,
        "lfcs_m": 3.92e-3,
        "scaled_master_amplitude_m": 3.58e-3,
        "lfcs_ratio": 1.09,
        "force_mae_n": 0.12,
        "master_tracking_mae_m": 8.25e-10,
        "slave_tracking_mae_m": 2.76e-8,
        "noncontact_mae_m": 2.64e-4,
        "contact_mae_m": 1.73e-3,
    },
    # Table 4 (simulation), scenario 2.
    "sim_stc": {
        "hfcs_m": 4.76e-3,
        "heart_amplitude_m": 5.0e-3,
        "hfcs_ratio": 0.952,
        "lfcs_m": 7.75e-3,
        "scaled_master_amplitude_m": 7.26e-3,
        "lfcs_ratio": 1.07,
        "force_mae_n": 0.15,
        "master_tracking_mae_m": 8.32e-10,
        "slave_tracking_mae_m": 3.40e-8,
        "noncontact_mae_m": 1.31e-4,
        "contact_mae_m": 1.17e-3,
    },
    # Table 5 (experiments), scenario 1: heart simulator 9 mm peak-to-peak at 64 bpm.
    "exp_mva": {
        "hfcs_m": 3.96e-3,
        "heart_amplitude_m": 4.5e-3,
        "hfcs_ratio": 0.88,
        "lfcs_m": 2.37e-3,
        "scaled_master_amplitude_m": 3.16e-3,
        "lfcs_ratio": 0.75,
        "force_mae_n": 0.33,
        # Sec. 5.1's text: tracking MAEs over the approach, contact and release
        "master_tracking_mae_m": 0.54e-3,
        "slave_tracking_mae_m": 0.47e-3,
    },
    # Table 5 (experiments), scenario 2 (ratio 0.936 as printed; 4.12/4.5 would be 0.916).
    "exp_stc": {
        "hfcs_m": 4.12e-3,
        "heart_amplitude_m": 4.5e-3,
        "hfcs_ratio": 0.936,
        "lfcs_m": 4.98e-3,
        "scaled_master_amplitude_m": 6.07e-3,
        "lfcs_ratio": 0.82,
        "force_mae_n": 0.36,
        "master_tracking_mae_m": 0.44e-3,
        "slave_tracking_mae_m": 0.64e-3,
    },
}

#: ``k_f`` of each scenario (Table 2).
SCENARIO_FORCE_SCALE: dict[str, float] = {
    "sim_mva": 0.63, "sim_stc": 1.0, "exp_mva": 0.63, "exp_stc": 1.0,
}

#: The acceptance criteria of the replication (issue 3, "What it must show"), per simulated
#: scenario: ``(metric, comparison, bound)``; the tissue-damage limit applies to scenario 1 only.
REPLICATION_CRITERIA: dict[str, tuple[tuple[str, str, float], ...]] = {
    "sim_mva": (
        ("hfcs_ratio", ">=", 0.90),
        ("force_mae_n", "<=", 0.15),
        ("master_tracking_mae_m", "<=", 2e-9),
        ("slave_tracking_mae_m", "<=", 1e-6),
        ("firm_contact_s", ">=", 15.0),
        ("max_fe_n", "<", 5.5),
    ),
    "sim_stc": (
        ("hfcs_ratio", ">=", 0.90),
        ("force_mae_n", "<=", 0.15),
        ("master_tracking_mae_m", "<=", 2e-9),
        ("slave_tracking_mae_m", "<=", 1e-6),
        ("firm_contact_s", ">=", 15.0),
    ),
}

_OPS: dict[str, Callable[[float, float], bool]] = {
    ">=": lambda a, b: a >= b,
    "<=": lambda a, b: a <= b,
    "<": lambda a, b: a < b,
    ">": lambda a, b: a > b,
}


def scenario_name(scenario: str | os.PathLike[str] | None) -> str | None:
    """``"sim_mva"`` from ``"sim_mva"``, ``"configs/sim_mva.yaml"`` or a Path; None passes."""
    if scenario is None:
        return None
    name = os.path.basename(os.fspath(scenario))
    for ext in (".yaml", ".yml", ".json"):
        if name.endswith(ext):
            name = name[: -len(ext)]
    return name


def _num(value: Any) -> float:
    """A metric value as float; None and non-numbers become NaN."""
    if value is None:
        return math.nan
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _ratio(a: float, b: float) -> float:
    return a / b if math.isfinite(a) and math.isfinite(b) and b != 0 else math.nan


# Rows: (key, label, kind). kind: "mm" (value in m shown in mm), "pct" (fraction shown in %),
# "sci_m" (m in scientific notation), "n" (N), "s" (seconds), "int".
_ROWS: tuple[tuple[str, str, str], ...] = (
    ("hfcs_m", "HFCS (slave, heart frequency)", "mm"),
    ("heart_amplitude_m", "heart motion amplitude", "mm"),
    ("hfcs_ratio", "HFCS ratio", "pct"),
    ("lfcs_m", "LFCS (slave, low frequency)", "mm"),
    ("scaled_master_amplitude_m", "scaled human motion k_f x_m", "mm"),
    ("lfcs_ratio", "LFCS ratio", "pct"),
    ("force_mae_n", "MAE k_f f_h vs f_e, firm contact", "n"),
    ("master_tracking_mae_m", "MAE master vs reference", "sci_m"),
    ("slave_tracking_mae_m", "MAE slave vs reference", "sci_m"),
    ("noncontact_mae_m", "MAE x_s vs k_f x_m, no contact", "sci_m"),
    ("contact_mae_m", "MAE x_s vs k_f x_m + x_e, contact", "mm"),
    ("contact_episodes", "contact episodes", "int"),
    ("firm_contact_start_s", "firm contact starts at", "s"),
    ("firm_contact_s", "firm contact duration", "s"),
    ("fh_heart_amplitude_n", "f_h at the heart frequency (what the operator feels)", "n"),
    ("max_fh_n", "max f_h", "n"),
    ("max_fe_n", "max f_e (measured)", "n"),
    ("max_true_fe_n", "max f_e (true)", "n"),
    ("cycles", "control cycles", "int"),
    ("sim_time_s", "simulated time", "s"),
    ("wall_s", "wall-clock time", "s"),
)


def _fmt(value: float, kind: str) -> str:
    if not math.isfinite(value):
        return "—"
    if kind == "mm":
        return f"{value * 1e3:.3g} mm" if abs(value) >= 1e-4 else f"{value * 1e3:.3e} mm"
    if kind == "pct":
        return f"{value * 100:.1f} %"
    if kind == "sci_m":
        return f"{value:.3g} m" if abs(value) >= 1e-3 else f"{value:.3e} m"
    if kind == "n":
        return f"{value:.3g} N"
    if kind == "s":
        return f"{value:.3f} s" if abs(value) < 100 else f"{value:.1f} s"
    if kind == "int":
        return f"{int(value)}"
    return f"{value:.4g}"


def _compare(run: float, paper: float, kind: str) -> str:
    if not (math.isfinite(run) and math.isfinite(paper)):
        return ""
    if kind == "pct":
        return f"{(run - paper) * 100:+.1f} pp"
    r = _ratio(run, paper)
    return f"{r:.3g}x" if math.isfinite(r) else f"{run - paper:+.3g}"


def comparison_table(metrics: Mapping[str, Any], scenario: str | os.PathLike[str] | None) -> str:
    """A Markdown table of a run's metrics beside the paper's values for ``scenario``.

    Columns: ``metric | this run | paper | vs paper``. "vs paper" is the difference in percentage
    points for the ratios (HFCS, LFCS ratio) and ``this run / paper`` (``1.05x``) for everything
    else. Positions the paper gave in mm (amplitudes, contact MAE) are shown in mm; tracking MAEs
    in m (scientific notation, as the paper). The two reference amplitudes are derived from the
    run (``hfcs_m / hfcs_ratio``, ``lfcs_m / lfcs_ratio``). ``metrics`` may be the dict of
    :func:`~teleop.analysis.compute_metrics` or its JSON form (``None`` for undefined, shown
    "—"). An unknown or ``None`` scenario gives "—" in the paper column. Metrics absent from the
    run (e.g. ``max_true_fe_n`` on hardware) are left out.
    """
    name = scenario_name(scenario)
    paper = PAPER_RESULTS.get(name or "", {})
    run: dict[str, float] = {k: _num(v) for k, v in metrics.items()}
    run.setdefault("heart_amplitude_m", _ratio(run.get("hfcs_m", math.nan),
                                               run.get("hfcs_ratio", math.nan)))
    run.setdefault("scaled_master_amplitude_m", _ratio(run.get("lfcs_m", math.nan),
                                                       run.get("lfcs_ratio", math.nan)))
    header = f"paper ({name})" if paper else "paper"
    lines = [f"| metric | this run | {header} | vs paper |", "|---|---|---|---|"]
    for key, label, kind in _ROWS:
        if key not in run and key not in paper:
            continue
        r = run.get(key, math.nan)
        p = paper.get(key, math.nan)
        lines.append(f"| {label} | {_fmt(r, kind)} | {_fmt(p, kind)} | {_compare(r, p, kind)} |")
    known = {k for k, _, _ in _ROWS}
    for key, value in metrics.items():
        if key in known or key == "telemetry_rows" or (key == "stopped_by" and value is None):
            continue
        if isinstance(value, str):
            shown = value
        elif isinstance(value, (list, tuple)):  # the safety report's fault records
            shown = f"{len(value)} (in metrics.json)"
        else:
            shown = _fmt(run[key], "")
        lines.append(f"| {key} | {shown} | — |  |")
    return "\n".join(lines)


def check_replication(metrics: Mapping[str, Any],
                      scenario: str | os.PathLike[str] | None) -> list[tuple[str, bool, str]]:
    """Check ``metrics`` against :data:`REPLICATION_CRITERIA` for ``scenario``.

    Returns ``[(metric, passed, "value op bound"), ...]``; empty for a scenario without criteria.
    An undefined (NaN/None) value fails.
    """
    out = []
    for key, op, bound in REPLICATION_CRITERIA.get(scenario_name(scenario) or "", ()):
        value = _num(metrics.get(key))
        passed = math.isfinite(value) and _OPS[op](value, bound)
        out.append((key, bool(passed), f"{value:.4g} {op} {bound:g}"))
    return out
