"""Table 4 replicated: both paper scenarios, full length, and nearby parameters (not a tuned model).

Each case runs the 40 s scenario at 10 kHz and checks the issue's criteria (teleop.paper.
REPLICATION_CRITERIA): HFCS ratio >= 0.90, force MAE <= 0.15 N, master tracking <= 2e-9 m, slave
tracking <= 1e-6 m, one firm contact of at least 15 s, and in scenario 1 the tissue force below
the 5.5 N damage limit.
"""

import math

import pytest

from teleop import analysis, paper
from teleop.config import load_config
from teleop.service import Service

CASES = [
    ("sim_mva", []),
    ("sim_stc", []),
    ("sim_mva", ["seed=2"]),
    ("sim_mva", ["seed=3"]),
    ("sim_mva", ["controller.force_scale=0.8"]),
    ("sim_mva", [f"world.heart.frequency_rad_s={2 * math.pi}"]),  # 60 bpm
    ("sim_mva", [f"world.heart.frequency_rad_s={4 * math.pi}"]),  # 120 bpm
    ("sim_mva", ["world.heart.amplitude_m=0.003"]),
    ("sim_mva", ["world.heart.amplitude_m=0.006"]),
    ("sim_stc", ["seed=2"]),
    ("sim_stc", [f"world.heart.frequency_rad_s={4 * math.pi}"]),
    ("sim_stc", ["world.heart.amplitude_m=0.006"]),
]


def _run(scenario: str, overrides: list[str], tmp_path) -> dict:
    loaded = load_config(f"configs/{scenario}.yaml", overrides)
    service = Service(loaded)
    with service:
        result = service.run(tmp_path / "telemetry.csv")
    heart = loaded.raw["world"]["heart"]
    table = analysis.load_telemetry(tmp_path / "telemetry.csv")
    return analysis.compute_metrics(table, loaded.run.controller.force_scale,
                                    heart_frequency_rad_s=heart["frequency_rad_s"], wall_s=result.wall_s)


@pytest.mark.parametrize("scenario, overrides", CASES, ids=[f"{s}[{' '.join(o) or 'default'}]" for s, o in CASES])
def test_table_4_replication_criteria_hold(scenario, overrides, tmp_path, monkeypatch):
    monkeypatch.chdir(__import__("pathlib").Path(__file__).resolve().parents[1])
    metrics = _run(scenario, overrides, tmp_path)
    failed = [f"{key}: {text}" for key, ok, text in paper.check_replication(metrics, scenario) if not ok]
    assert not failed, failed
    # the criteria table itself must not be empty: a silent pass would be worthless
    assert len(paper.check_replication(metrics, scenario)) >= 5
