"""The paper's experiments (Sec. 5.1, Table 5) in simulation: configs/exp_mva.yaml and exp_stc.yaml.

Table 5 is replicated in kind: the same quantities, near the paper's values, with the
differences explained in the README. The bounds below are the paper's values with the margins the
README argues for, not this run's numbers.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from teleop.cli import main


def _run(tmp_path: Path, config: str, *extra: str) -> dict:
    out = tmp_path / Path(config).stem
    code = main(["run", config, "--out", str(out), "--no-progress", "--no-plots", *extra])
    metrics = json.loads((out / "metrics.json").read_text())
    assert code == 0, metrics.get("faults")
    return metrics


@pytest.mark.parametrize("config, backend", [("configs/exp_mva.yaml", ()), ("configs/exp_stc.yaml", ("--backend", "sim"))])
def test_table_5_in_kind(tmp_path: Path, config: str, backend: tuple[str, ...]) -> None:
    """Scenario 1 over the virtual CAN bus as configured, scenario 2 in-process (the same devices)."""
    m = _run(tmp_path, config, *backend)
    assert m["safety_state"] == "ok"
    assert m["firm_contact_s"] >= 30.0  # the operator's whole 2 / 3.5 / 2 N hold, without switching
    assert 0.80 <= m["hfcs_ratio"] <= 0.95  # paper 0.88 and 0.936; the linear model predicts ~0.89
    assert 0.60 <= m["lfcs_ratio"] <= 0.90  # paper 0.75 and 0.82; k_m2 / k_e = 0.75
    assert m["force_mae_n"] <= 0.36  # paper 0.33 and 0.36
    assert m["max_fe_n"] < 5.5
    assert m["fh_heart_amplitude_n"] < 0.05  # the operator feels no heartbeat


def test_without_compensation_the_operator_feels_the_heartbeat(tmp_path: Path) -> None:
    """The same experiment with direct force reflection: the operator's force carries the heart's
    motion at least 10x more strongly (the paper's central claim, measured on f_h)."""
    common = ("--backend", "sim", "--set", "duration_s=30")
    compensated = _run(tmp_path / "c", "configs/exp_mva.yaml", *common)
    baseline = _run(tmp_path / "b", "configs/exp_mva.yaml", *common, "--set", "controller.scheme=direct_force_reflection")
    # with compensation a few touches before contact is firm; without, contact is lost beat after
    # beat (about 27 heartbeats after the approach)
    assert compensated["contact_episodes"] <= 5 and baseline["contact_episodes"] >= 20
    assert baseline["fh_heart_amplitude_n"] >= 10.0 * compensated["fh_heart_amplitude_n"]
