"""The shipped ramp config (configs/sim_mva_ramp.yaml) end to end: before the first contact the
impedance blend rises from 0 to 1 as the slave nears the heart, gradually, without a jump in the
references, and the run stays fault-free."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from teleop.analysis import load_telemetry
from teleop.cli import main
from teleop.config import load_config

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "sim_mva_ramp.yaml"


def test_the_ramp_config_is_sim_mva_with_the_ramp_on():
    ramp, base = load_config(CONFIG).run, load_config(ROOT / "configs" / "sim_mva.yaml").run
    assert ramp.controller.ramp is not None and base.controller.ramp is None
    assert ramp.controller.model_copy(update={"ramp": None}) == base.controller


def test_the_blend_rises_from_0_to_1_before_contact_without_a_reference_jump(tmp_path):
    # contact begins about 10.04 s in: run just past it
    code = main(["run", str(CONFIG), "--out", str(tmp_path), "--no-progress", "--no-plots", "--set", "duration_s=10.1"])
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert code == 0 and metrics["safety_state"] == "ok" and metrics["faults"] == []
    table = load_telemetry(tmp_path / "telemetry.csv")
    blend = np.asarray(table["impedance_blend"])
    contact = np.asarray(table["contact"])
    assert contact.max() == 1
    before = slice(0, int(np.argmax(contact == 1)))
    b = blend[before]
    assert b[0] == 0.0 and b.min() == 0.0
    # a rise from 0 to 1 before contact, through the intermediate blends (0.1 s at 10 kHz: 1000 steps of 1/1000)
    start = int(np.flatnonzero((b[1:] > 0) & (b[:-1] == 0))[0]) + 1
    full = start + int(np.argmax(b[start:] == 1.0))
    assert b[full] == 1.0 and np.all(np.diff(b[start - 1:full + 1]) > 0) and full - start + 1 == 1000
    assert blend[before.stop] == 1.0  # contact begins at the full contact impedance
    dt = load_config(CONFIG).run.controller.period_s
    for column in ("master_reference_x_m", "slave_reference_x_m"):
        x = np.asarray(table[column])[before]
        steps = np.abs(np.diff(x))
        assert steps.max() < 0.5 * dt  # far below the velocity limit anywhere before contact
        # at every start of the rise, the reference moves on as it moved before: no step, no kink
        for s in np.flatnonzero((b[1:] > 0) & (b[:-1] == 0)) + 1:
            assert abs(steps[s - 1] - steps[s - 2]) <= 1e-3 * steps[s - 2] + 1e-12
