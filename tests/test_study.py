"""The user study (teleop.study, `teleop study`): scoring, statistics, and a short study end to end."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from teleop import study
from teleop.cli import main

HEART_RAD_S = 6.702


def _trial_table(gaps_s: list[tuple[float, float]], *, draw_from_s: float = 2.0, done_at_s: float | None = 12.0,
                 duration_s: float = 15.0, fh_ripple_n: float = 0.0) -> dict[str, np.ndarray]:
    """A synthetic drawing trial at 1 kHz: she draws from ``draw_from_s``; the marker is lifted in
    each gap; the line reaches 30 mm at ``done_at_s`` (never if None)."""
    time = np.arange(0.0, duration_s, 1e-3)
    drawing = (time >= draw_from_s).astype(float)
    touching = time >= draw_from_s - 0.5
    for a, b in gaps_s:
        touching &= ~((time >= a) & (time < b))
    end = done_at_s if done_at_s is not None else duration_s * 10
    line = np.clip((time - draw_from_s) / (end - draw_from_s), 0.0, None) * 0.03
    fh = 2.0 + fh_ripple_n * np.sin(HEART_RAD_S * time)
    return {"time_s": time, "truth_operator_drawing": drawing, "truth_line_length_m": line,
            "truth_tissue_force_n": np.where(touching, 1.2, 0.0), "hand_force_x_n": fh,
            "tissue_force_x_n": np.where(touching, 1.2, 0.0)}


def _score(table: dict[str, np.ndarray]) -> dict:
    return study.score_trial(table, line_length_m=0.03, ink_force_n=0.05, min_break_s=0.05,
                             heart_frequency_rad_s=HEART_RAD_S)


def test_break_points_are_contact_losses_while_drawing_that_last_long_enough() -> None:
    gaps = [(1.0, 1.5),            # before she starts: not counted
            (3.0, 3.1), (5.0, 5.2), (8.0, 8.06),  # three breaks
            (9.0, 9.02),           # 20 ms: below min_break_s, no visible gap
            (13.0, 13.5)]          # after the line is done: not counted
    score = _score(_trial_table(gaps))
    assert score["break_points"] == 3
    assert score["completed"]
    assert score["drawing_start_s"] == pytest.approx(2.0)
    assert score["drawing_time_s"] == pytest.approx(10.0, abs=2e-3)


def test_an_unfinished_line_is_timed_to_the_end_of_the_run_and_flagged() -> None:
    score = _score(_trial_table([], done_at_s=None))
    assert not score["completed"]
    assert score["drawing_time_s"] == pytest.approx(15.0 - 2.0, abs=2e-3)


def test_a_trial_in_which_she_never_starts_scores_nan_not_zero() -> None:
    table = _trial_table([])
    table["truth_operator_drawing"][:] = 0.0
    score = _score(table)
    assert not score["completed"] and math.isnan(score["drawing_time_s"])


def test_the_heart_amplitude_of_the_operator_force_is_measured_at_the_heart_frequency() -> None:
    assert _score(_trial_table([], fh_ripple_n=0.8))["fh_heart_amplitude_n"] == pytest.approx(0.8, rel=0.02)
    assert _score(_trial_table([], fh_ripple_n=0.0))["fh_heart_amplitude_n"] < 1e-3


def _fake_score(condition: str, seed: int, time_s: float, breaks: int, fh: float) -> dict:
    force = {"mean": 2.0, "std": 0.1}
    return {"condition": condition, "seed": seed, "drawing_time_s": time_s, "break_points": breaks,
            "fh_heart_amplitude_n": fh, "operator_force_x_n": force, "tissue_force_x_n": force,
            "completed": True, "faults": []}


def test_the_summary_pairs_trials_by_seed_and_uses_a_paired_two_sided_t_test() -> None:
    comp_t, base_t = [18.0, 20.5, 17.2, 21.0], [25.0, 24.1, 27.3, 26.0]
    comp_b, base_b = [0, 1, 0, 2], [4, 6, 3, 5]
    scores = [_fake_score("compensated", s, t, b, 0.01) for s, t, b in zip(range(4), comp_t, comp_b)]
    scores += [_fake_score("baseline", s, t, b, 1.5) for s, t, b in zip(range(4), base_t, base_b)]
    summary = study.summarize(scores[::-1])  # order does not matter: pairs are by seed
    assert summary["p_values"]["drawing_time_s"] == pytest.approx(stats.ttest_rel(comp_t, base_t).pvalue)
    assert summary["p_values"]["break_points"] == pytest.approx(stats.ttest_rel(comp_b, base_b).pvalue)
    c = summary["compensated"]
    assert c["drawing_time_s"]["mean"] == pytest.approx(np.mean(comp_t))
    assert c["drawing_time_s"]["std"] == pytest.approx(np.std(comp_t, ddof=1))
    assert summary["fh_heart_amplitude_ratio"] == pytest.approx(150.0)


def test_a_t_test_with_identical_differences_is_reported_undefined_not_significant() -> None:
    scores = [_fake_score("compensated", s, 20.0, 0, 0.01) for s in range(3)]
    scores += [_fake_score("baseline", s, 25.0, 4, 1.0) for s in range(3)]
    summary = study.summarize(scores)
    assert math.isnan(summary["p_values"]["break_points"])
    assert "undefined" in study.markdown_tables({**summary, "trials": 3, "seeds": [0, 1, 2], "config": "x"})


def test_a_config_without_a_drawing_task_is_refused_by_field(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["study", "configs/exp_mva.yaml", "--trials", "2", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "study: missing" in err and "world.operator.draw: missing" in err


def test_a_short_study_end_to_end(tmp_path: Path) -> None:
    """Three paired trials in-process (--backend sim): the files the issue names, and the paper's
    findings in kind: fewer break points, shorter drawing times (p < 0.05), and an operator force
    whose heart-frequency content is at least 10x smaller with compensation."""
    out = tmp_path / "study"
    assert main(["study", "configs/study_line.yaml", "--trials", "3", "--out", str(out), "--backend", "sim",
                 "--jobs", "2", "--no-progress", "--set", "duration_s=50"]) == 0
    result = json.loads((out / "study.json").read_text())
    for condition in ("compensated", "baseline"):
        entry = result[condition]
        for name in ("drawing_time_s", "break_points"):
            assert set(entry[name]) == {"mean", "std"}
        assert entry["completed"] == 3 and entry["safety_faults"] == 0
    c, b = result["compensated"], result["baseline"]
    assert c["break_points"]["mean"] < b["break_points"]["mean"]
    assert c["drawing_time_s"]["mean"] < b["drawing_time_s"]["mean"]
    assert result["p_values"]["drawing_time_s"] < 0.05 and result["p_values"]["break_points"] < 0.05
    assert result["fh_heart_amplitude_ratio"] >= 10.0
    assert len(result["trial_scores"]) == 6
    assert len((out / "trials.jsonl").read_text().splitlines()) == 6
    for name in ("study.md", "fig10_baseline.png", "fig11_compensated.png"):
        assert (out / name).stat().st_size > 0
    # the first seed's telemetry is kept for the figures; the others are scored and removed
    kept = sorted(p.parent.name for p in (out / "trials").glob("*/telemetry.csv"))
    assert kept == ["baseline_seed1", "compensated_seed1"]



def test_a_failing_trial_fails_the_study_with_its_error_and_keeps_the_finished_trials(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    """Trials run in process here, in submission order, and the third one raises: the study exits
    1 naming the error, and trials.jsonl holds the two that finished."""
    from concurrent.futures import Future

    class InlinePool:
        def __init__(self, **_: object) -> None: ...
        def __enter__(self) -> "InlinePool": return self
        def __exit__(self, *_: object) -> None: ...

        def submit(self, fn, *args):  # type: ignore[no-untyped-def]
            future: Future = Future()
            try:
                future.set_result(fn(*args))
            except Exception as exc:  # noqa: BLE001 - handed to the future, as a pool does
                future.set_exception(exc)
            return future

    def fake_trial(config, trial, overrides, simulate, out_dir, keep):  # type: ignore[no-untyped-def]
        if trial.seed == 2:
            raise RuntimeError("trial failed")
        return {**_fake_score(trial.condition, trial.seed, 20.0, 0, 0.01), "participant": {}}

    monkeypatch.setattr(study, "ProcessPoolExecutor", InlinePool)
    monkeypatch.setattr(study, "as_completed", lambda futures: iter(futures))
    monkeypatch.setattr(study, "run_trial", fake_trial)
    out = tmp_path / "study"
    assert main(["study", "configs/study_line.yaml", "--trials", "2", "--out", str(out), "--no-progress"]) == 1
    assert "study failed: RuntimeError: trial failed" in capsys.readouterr().err
    finished = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()]
    assert [(t["condition"], t["seed"]) for t in finished] == [("compensated", 1), ("baseline", 1)]
