"""End to end: `teleop run` on a shortened scenario, `teleop report`, and the linear prediction."""

import json
import math
from pathlib import Path

import pytest

from teleop import analysis
from teleop.cli import main
from teleop.config import load_config
from teleop.impedance import derive
from teleop.service import Service

ROOT = Path(__file__).resolve().parents[1]
MVA = ROOT / "configs" / "sim_mva.yaml"


def test_shortened_scenario_runs_end_to_end_and_report_reproduces_it(tmp_path):
    out = tmp_path / "run"
    assert main(["run", str(MVA), "--set", "duration_s=16", "--out", str(out), "--no-progress"]) == 0
    for name in ("telemetry.csv", "metrics.json", "config.resolved.yaml", "positions.png", "forces.png"):
        assert (out / name).stat().st_size > 0, name
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["cycles"] == 160000
    assert metrics["sim_time_s"] == pytest.approx(16.0)
    assert metrics["contact_episodes"] >= 1
    assert metrics["firm_contact_s"] > 4.0
    assert 0.9 <= metrics["hfcs_ratio"] <= 1.0
    assert metrics["master_tracking_mae_m"] < 2e-9
    assert metrics["slave_tracking_mae_m"] < 1e-6
    # every cycle recorded, header + one row per cycle
    with open(out / "telemetry.csv") as f:
        header = f.readline().strip().split(",")
        rows = sum(1 for _ in f)
    assert rows == 160000 and header[:2] == ["cycle", "time_s"]
    # report recomputes the same numbers from the recording
    (out / "metrics.json").unlink()
    assert main(["report", str(out), "--no-plots"]) == 0
    again = json.loads((out / "metrics.json").read_text())
    for key, value in metrics.items():
        if key != "wall_s":
            assert again[key] == value, key


def _predicted_hfcs_ratio(omega: float, world: dict, slave_contact: dict) -> float:
    """|Z_e' / (Z_s2 + Z_e')|: the slave's heart-frequency motion over the heart's, from the linear models.

    Z_e' is the tissue seen through the penalty contact: Z_e Z_c / (Z_e + Z_c).
    """
    t = world["tissue"]
    s = 1j * omega
    z_e = t["mass_kg"] * s**2 + t["damping_ns_per_m"] * s + t["stiffness_n_per_m"]
    z_c = t["contact_stiffness_n_per_m"] + t["contact_damping_ns_per_m"] * s
    z_eff = z_e * z_c / (z_e + z_c)
    z = derive(slave_contact["stiffness_n_per_m"], slave_contact["natural_frequency_rad_s"], slave_contact["damping_ratio"])
    z_s2 = z.mass_kg * s**2 + z.damping_ns_per_m * s + z.stiffness_n_per_m
    return abs(z_eff / (z_s2 + z_eff))


@pytest.mark.parametrize("bpm", [60, 90, 120])
def test_hfcs_ratio_matches_the_linear_prediction_across_heart_rates(tmp_path, bpm):
    omega = bpm / 60 * 2 * math.pi
    loaded = load_config(MVA, [f"world.heart.frequency_rad_s={omega}", "duration_s=24"])
    service = Service(loaded)
    with service:
        service.run(tmp_path / "telemetry.csv")
    table = analysis.load_telemetry(tmp_path / "telemetry.csv")
    metrics = analysis.compute_metrics(table, loaded.run.controller.force_scale, heart_frequency_rad_s=omega)
    assert metrics["firm_contact_s"] > 8.0
    predicted = _predicted_hfcs_ratio(omega, loaded.raw["world"], loaded.raw["controller"]["slave"]["contact"])
    assert 0.93 < predicted < 0.96  # nearly flat across 60-120 bpm, as the notes say
    assert metrics["hfcs_ratio"] == pytest.approx(predicted, abs=0.015)
