"""The user study of the paper's Sec. 5.2, in simulation: drawing a line on the beating heart, with
and without motion compensation, over paired trials.

A trial is one run of the study's configuration (``configs/study_line.yaml``) under one condition
(``study.conditions``: ``compensated`` and ``baseline``, each a set of ``--set`` overrides) and one
seed. A seed is a virtual participant (``world.operator.variability``) and the sensors' noise, so
trial ``i`` of both conditions is the same participant: the comparison is paired, as the paper's
(each participant did both conditions).

A trial is scored from its telemetry (``score_trial``), against the ground truth of the drawing
(the simulated world's ``truth_*`` columns; the paper read its lines off paper):

``drawing_time_s``
    From when she starts the line (``truth_operator_drawing`` first rises: the stopwatch a
    participant starts) until the line (``truth_line_length_m``) is ``draw.length_m`` long. A
    trial that does not finish within ``duration_s`` counts until its end and is marked
    ``completed: false``.
``break_points``
    Contact losses while drawing: runs of the true tissue force below ``draw.ink_force_n`` (the
    marker lifts) lasting at least ``study.min_break_s``, between the start and the end.
``operator_force_x_n``, ``tissue_force_x_n``
    Mean and standard deviation, within the trial, of the measured ``f_h`` on the master and
    ``f_e`` on the tissue along the pressing axis, over the drawing (Table 7).
``fh_heart_amplitude_n``
    The amplitude of ``f_h`` at the heart's frequency over the drawing (``analysis.sinusoid_amplitude``,
    line removed): what the operator feels of the heartbeat, the paper's central claim.

Per condition: the mean and the sample standard deviation over trials of each score (Table 6;
Table 7 as the means of the within-trial means and standard deviations). ``p_values``: a paired,
two-sided t-test (``scipy.stats.ttest_rel``) of drawing time and break points.
``fh_heart_amplitude_ratio``: the baseline's mean ``fh_heart_amplitude_n`` over the compensated one's.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from teleop import analysis
from teleop.config import ConfigError, ConfigIssue, LoadedConfig, load_config
from teleop.sweep import engine

# The engine's pool and completion order, under the names of the process pool they replaced (tests
# put an in-process pool in their place).
ProcessPoolExecutor = engine.Pool
as_completed = engine.as_completed

CONDITIONS = ("compensated", "baseline")
#: Tables 6 and 7 of the paper (5 participants x 10 trials; mean, std) and its paired t-tests' p-values
PAPER_CONDITIONS: dict[str, dict[str, tuple[float, float]]] = {
    "compensated": {"drawing_time_s": (18.67, 2.74), "break_points": (0.68, 0.90),
                    "operator_force_x_n": (1.84, 0.05), "tissue_force_x_n": (1.41, 0.22)},
    "baseline": {"drawing_time_s": (25.20, 2.45), "break_points": (4.24, 1.83),
                 "operator_force_x_n": (1.57, 0.48), "tissue_force_x_n": (1.55, 0.53)},
}
PAPER_P_VALUES = {"drawing_time_s": "< 0.0001", "break_points": "< 0.0001"}
PAPER: dict[str, Any] = {**PAPER_CONDITIONS, "p_values": PAPER_P_VALUES}
SCORES = ("drawing_time_s", "break_points", "fh_heart_amplitude_n")


@dataclass(frozen=True)
class Trial:
    condition: str
    seed: int
    overrides: tuple[str, ...]


def trial_overrides(loaded: LoadedConfig, condition: str, seed: int) -> tuple[str, ...]:
    """The ``--set`` overrides that make trial ``seed`` of ``condition`` from the study's config."""
    study = loaded.run.study
    assert study is not None
    pairs = [f"{path}={json.dumps(value)}" for path, value in study.conditions[condition].items()]
    return (*pairs, f"seed={seed}")


def plan(loaded: LoadedConfig, trials: int) -> list[Trial]:
    """Every trial, paired: seeds ``seed .. seed + trials - 1`` under each condition."""
    first = loaded.run.seed
    return [Trial(c, s, trial_overrides(loaded, c, s)) for s in range(first, first + trials) for c in CONDITIONS]


def check_study_config(loaded: LoadedConfig) -> list[ConfigIssue]:
    """What a config needs to be a drawing study; each problem names its field."""
    run = loaded.run
    problems = []
    if run.study is None:
        problems.append(ConfigIssue("study", "missing; a study config says its conditions and scoring "
                                             "(see configs/study_line.yaml)"))
    operator = getattr(loaded.world, "operator", None)
    if operator is None or operator.draw is None:
        problems.append(ConfigIssue("world.operator.draw", "missing; the study scores a drawing task"))
    elif operator.draw.axis not in run.controller.follow_axes:
        problems.append(ConfigIssue("controller.follow_axes", f"must contain the drawing axis {operator.draw.axis!r}"))
    return problems


# -- scoring --------------------------------------------------------------------------------------

def score_trial(table: Mapping[str, Any], *, line_length_m: float, ink_force_n: float, min_break_s: float,
                heart_frequency_rad_s: float, axis: str = "x") -> dict[str, Any]:
    """One trial's scores from its telemetry (module docstring)."""
    time = np.asarray(table["time_s"], dtype=np.float64)
    line = np.asarray(table["truth_line_length_m"], dtype=np.float64)
    tissue_true = np.asarray(table["truth_tissue_force_n"], dtype=np.float64)
    started = np.flatnonzero(np.asarray(table["truth_operator_drawing"], dtype=np.float64) > 0.5)
    nan = math.nan
    if started.size == 0:
        return {"completed": False, "drawing_time_s": nan, "break_points": 0, "drawing_start_s": nan,
                "drawing_end_s": nan, "line_length_m": 0.0, "operator_force_x_n": {"mean": nan, "std": nan},
                "tissue_force_x_n": {"mean": nan, "std": nan}, "fh_heart_amplitude_n": nan}
    start = int(started[0])
    done = np.flatnonzero(line >= line_length_m)
    completed = done.size > 0
    stop = int(done[0]) + 1 if completed else time.size
    period = analysis.sample_period(time)
    lifted = tissue_true[start:stop] < ink_force_n
    breaks = sum(1 for a, b in analysis.contact_runs(lifted) if (b - a) * period >= min_break_s)
    fh = np.asarray(table[f"hand_force_{axis}_n"], dtype=np.float64)[start:stop]
    fe = np.asarray(table[f"tissue_force_{axis}_n"], dtype=np.float64)[start:stop]
    amplitude = (analysis.sinusoid_amplitude(fh, period, heart_frequency_rad_s / (2.0 * math.pi), detrend=True)
                 if fh.size >= 64 else nan)
    return {
        "completed": bool(completed),
        "drawing_time_s": float(time[stop - 1] - time[start]),
        "break_points": int(breaks),
        "drawing_start_s": float(time[start]),
        "drawing_end_s": float(time[stop - 1]),
        "line_length_m": float(line[stop - 1]),
        "operator_force_x_n": {"mean": float(np.nanmean(fh)), "std": float(np.nanstd(fh, ddof=1))},
        "tissue_force_x_n": {"mean": float(np.nanmean(fe)), "std": float(np.nanstd(fe, ddof=1))},
        "fh_heart_amplitude_n": float(amplitude),
    }


# -- running --------------------------------------------------------------------------------------

def run_trial(config: str, trial: Trial, overrides: tuple[str, ...], simulate: bool, out_dir: str,
              keep_telemetry: bool) -> dict[str, Any]:
    """Run and score one trial (in a worker process). Its telemetry goes to ``out_dir``, and is
    deleted after scoring unless ``keep_telemetry``."""
    from teleop.service import Service

    loaded = load_config(config, [*overrides, *trial.overrides], simulate=simulate)
    run = loaded.run
    world = loaded.world
    draw = world.operator.draw  # type: ignore[union-attr]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    telemetry = out / f"telemetry.{run.telemetry.format}"  # the file of telemetry.format
    with Service(loaded, output_dir=out) as service:
        result = service.run(telemetry)
    score = score_trial(
        analysis.load_telemetry(telemetry), line_length_m=draw.length_m, ink_force_n=draw.ink_force_n,
        min_break_s=run.study.min_break_s, heart_frequency_rad_s=world.heart.frequency_rad_s,  # type: ignore[union-attr]
        axis=run.controller.axis,
    )
    participant = service.world.task_operator.participant if service.world is not None else {}  # type: ignore[attr-defined]
    score.update(condition=trial.condition, seed=trial.seed, safety_state=result.safety_state,
                 faults=[str(f) for f in result.faults], wall_s=result.wall_s,
                 participant={k: float(v) for k, v in participant.items()})
    if keep_telemetry:
        score["telemetry"] = str(telemetry)
    else:
        shutil.rmtree(out)
    return score


def _mean_std(values: list[float]) -> dict[str, float]:
    x = np.asarray(values, dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"mean": math.nan, "std": math.nan}
    return {"mean": float(x.mean()), "std": float(x.std(ddof=1)) if x.size > 1 else math.nan}


def summarize(scores: list[dict[str, Any]]) -> dict[str, Any]:
    """Per condition (keys ``compensated``, ``baseline``): mean and std of each score over trials;
    ``p_values``, the paired t-tests; ``fh_heart_amplitude_ratio``."""
    from scipy import stats

    by_condition = {c: sorted((s for s in scores if s["condition"] == c), key=lambda s: s["seed"]) for c in CONDITIONS}
    summary: dict[str, Any] = {}
    for condition, trials in by_condition.items():
        entry: dict[str, Any] = {name: _mean_std([t[name] for t in trials]) for name in SCORES}
        for force in ("operator_force_x_n", "tissue_force_x_n"):
            entry[force] = {"mean": _mean_std([t[force]["mean"] for t in trials])["mean"],
                            "std": _mean_std([t[force]["std"] for t in trials])["mean"]}
        entry["trials"] = len(trials)
        entry["completed"] = sum(1 for t in trials if t["completed"])
        entry["safety_faults"] = sum(1 for t in trials if t["faults"])
        summary[condition] = entry
    compensated, baseline = by_condition["compensated"], by_condition["baseline"]
    paired = [(c, b) for c, b in zip(compensated, baseline) if c["seed"] == b["seed"]]
    p_values = {}
    for name in ("drawing_time_s", "break_points"):
        a = np.array([c[name] for c, _ in paired], dtype=np.float64)
        b = np.array([b_[name] for _, b_ in paired], dtype=np.float64)
        ok = np.isfinite(a) & np.isfinite(b)
        if ok.sum() < 2 or np.all(a[ok] - b[ok] == (a[ok] - b[ok])[0]):
            p_values[name] = math.nan  # the test is undefined: too few pairs, or every difference equal
        else:
            p_values[name] = float(stats.ttest_rel(a[ok], b[ok]).pvalue)
    summary["p_values"] = p_values
    comp_fh = summary["compensated"]["fh_heart_amplitude_n"]["mean"]
    base_fh = summary["baseline"]["fh_heart_amplitude_n"]["mean"]
    summary["fh_heart_amplitude_ratio"] = base_fh / comp_fh if comp_fh and math.isfinite(comp_fh) else math.nan
    return summary


def run_study(config: str | os.PathLike[str], trials: int | None, out: Path, *, overrides: tuple[str, ...] = (),
              simulate: bool = False, jobs: int = 1, scheduler: str | None = None, keep_telemetry: bool = False,
              progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Run every trial on the sweep's engine (``teleop.sweep.engine``: ``jobs`` at a time on a local
    Dask cluster, or on the workers of ``scheduler``), score them, write ``study.json``,
    ``study.md``, the figures, and ``trials.jsonl`` (each trial's score as it finishes).

    ``trials`` per condition, or the config's ``study.trials`` if None. Raises ``ConfigError`` if
    the config is not a drawing study or there are fewer than two trials.
    """
    loaded = load_config(Path(config), list(overrides), simulate=simulate)
    problems = check_study_config(loaded)
    if trials is None and loaded.run.study is not None:
        trials = loaded.run.study.trials
    if trials is not None and trials < 2:
        problems.append(ConfigIssue("--trials", f"{trials}: a paired t-test needs at least 2 trials per condition"))
    if problems:
        raise ConfigError(problems, str(config))
    assert trials is not None
    for condition in CONDITIONS:  # every condition's config is valid before anything runs
        load_config(Path(config), [*overrides, *trial_overrides(loaded, condition, loaded.run.seed)], simulate=simulate)
    out.mkdir(parents=True, exist_ok=True)
    todo = plan(loaded, trials)
    first_seed = loaded.run.seed
    scores: list[dict[str, Any]] = []
    if progress is not None:
        progress(0, len(todo))  # valid, and starting
    # The local cluster's workers are spawned, not forked (Dask's default): a fork copies the parent's
    # threads' locks (polars' thread pool, a telemetry writer) held mid-operation, and the child can
    # deadlock on them. The config's path is made absolute: a worker's working directory is its own.
    with ProcessPoolExecutor(max_workers=max(1, jobs), scheduler=scheduler) as pool:
        futures = [
            pool.submit(run_trial, str(Path(config).resolve()), trial, tuple(overrides), simulate,
                        str(out / "trials" / f"{trial.condition}_seed{trial.seed}"),
                        keep_telemetry or trial.seed == first_seed)
            for trial in todo
        ]
        # Each score is appended to trials.jsonl as it arrives, so a study stopped part way (a
        # failed trial, Ctrl-C) keeps the trials it finished.
        with (out / "trials.jsonl").open("w") as record:
            for done, future in enumerate(as_completed(futures), start=1):
                score = future.result()
                scores.append(score)
                record.write(json.dumps(analysis.json_value(score)) + "\n")
                record.flush()
                if progress is not None:
                    progress(done, len(futures))
    summary = summarize(scores)
    study = {
        "config": str(config),
        "overrides": list(overrides),
        "backend": "sim" if simulate else "as configured",
        "trials": trials,
        "seeds": list(range(first_seed, first_seed + trials)),
        **summary,
        "paper": PAPER,
        "trial_scores": sorted(scores, key=lambda s: (s["condition"], s["seed"])),
    }
    (out / "study.json").write_text(json.dumps(analysis.json_value(study), indent=2) + "\n")
    (out / "study.md").write_text(markdown_tables(study))
    _plot_first_pair(study, out)
    return study


def _plot_first_pair(study: Mapping[str, Any], out: Path) -> None:
    """Figs. 10 (baseline) and 11 (compensated) from the first seed's trials, whose telemetry is kept."""
    from teleop import plots

    seed = study["seeds"][0]
    for condition, figure in (("baseline", "fig10_baseline.png"), ("compensated", "fig11_compensated.png")):
        trial = out / "trials" / f"{condition}_seed{seed}"
        telemetry = next((trial / name for name in ("telemetry.csv", "telemetry.mcap") if (trial / name).exists()), None)
        if telemetry is not None:
            what = "without" if condition == "baseline" else "with"
            plots.plot_drawing_trial(analysis.load_telemetry(telemetry), out / figure,
                                     title=f"Drawing {what} motion compensation (seed {seed})")


# -- report ---------------------------------------------------------------------------------------

def _pm(entry: Mapping[str, float], digits: int = 2) -> str:
    mean, std = entry.get("mean"), entry.get("std")
    if mean is None or not math.isfinite(mean):
        return "—"
    return f"{mean:.{digits}f} ± {std:.{digits}f}" if std is not None and math.isfinite(std) else f"{mean:.{digits}f}"


def _p(value: float | None) -> str:
    if value is None or not math.isfinite(value):
        return "undefined"
    return "< 0.0001" if value < 1e-4 else f"{value:.4f}"


def markdown_tables(study: Mapping[str, Any]) -> str:
    """Tables 6 and 7 and the operator-feel metric, beside the paper's, as Markdown."""
    c = study["compensated"]
    b = study["baseline"]
    p = study["p_values"]

    def paper_pm(condition: str, name: str) -> str:
        mean, std = PAPER_CONDITIONS[condition][name]
        return f"{mean:.2f} ± {std:.2f}"

    lines = [
        f"# User study: {study['trials']} paired trials (seeds {study['seeds'][0]}-{study['seeds'][-1]}), "
        f"{study['config']}",
        "",
        "Table 6: drawing time and break points (mean ± standard deviation over trials; paired two-sided t-test)",
        "",
        "| | compensated | baseline | p-value | paper: compensated | paper: baseline | paper: p |",
        "|---|---|---|---|---|---|---|",
        f"| drawing time (s) | {_pm(c['drawing_time_s'])} | {_pm(b['drawing_time_s'])} | {_p(p['drawing_time_s'])} "
        f"| {paper_pm('compensated', 'drawing_time_s')} | {paper_pm('baseline', 'drawing_time_s')} | < 0.0001 |",
        f"| break points | {_pm(c['break_points'])} | {_pm(b['break_points'])} | {_p(p['break_points'])} "
        f"| {paper_pm('compensated', 'break_points')} | {paper_pm('baseline', 'break_points')} | < 0.0001 |",
        "",
        "Table 7: forces along x over the drawing (mean of the trials' means ± mean of their standard deviations)",
        "",
        "| | compensated | baseline | paper: compensated | paper: baseline |",
        "|---|---|---|---|---|",
        f"| operator on master, f_h (N) | {_pm(c['operator_force_x_n'])} | {_pm(b['operator_force_x_n'])} "
        f"| {paper_pm('compensated', 'operator_force_x_n')} | {paper_pm('baseline', 'operator_force_x_n')} |",
        f"| slave on tissue, f_e (N) | {_pm(c['tissue_force_x_n'])} | {_pm(b['tissue_force_x_n'])} "
        f"| {paper_pm('compensated', 'tissue_force_x_n')} | {paper_pm('baseline', 'tissue_force_x_n')} |",
        "",
        "What the operator feels of the heartbeat: amplitude of f_h at the heart frequency over the drawing",
        "",
        "| | compensated | baseline | ratio (baseline / compensated) |",
        "|---|---|---|---|",
        f"| f_h at the heart frequency (N) | {_pm(c['fh_heart_amplitude_n'], 4)} | {_pm(b['fh_heart_amplitude_n'], 4)} "
        f"| {study['fh_heart_amplitude_ratio']:.1f}x |" if study["fh_heart_amplitude_ratio"] is not None
        and math.isfinite(study["fh_heart_amplitude_ratio"]) else "| f_h at the heart frequency (N) | — | — | — |",
        "",
        f"Trials completed (line drawn within the run): compensated {c['completed']}/{c['trials']}, "
        f"baseline {b['completed']}/{b['trials']}; trials with a safety fault: compensated {c['safety_faults']}, "
        f"baseline {b['safety_faults']}.",
        "",
    ]
    return "\n".join(lines)
