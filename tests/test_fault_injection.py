"""Each shipped fault config (configs/faults/): the paper's scenario 1 over the virtual CAN bus, a
fault injected at 12 s in firm contact. The supervisor must detect it within the stated number of
cycles and keep the tissue force below the limit, and the run must end with its status and
telemetry intact, the CLI exiting 3 and naming the fault. Where the slave can still be commanded
the supervisor backs it clear of the beating heart; where its own node is silent (the worst case)
nothing can command it, and its drive's watchdog must stop it and brake it where it is."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from teleop.analysis import load_telemetry
from teleop.cli import EXIT_SAFETY_FAULT, main

ROOT = Path(__file__).resolve().parents[1]
FAULT_CONFIGS = {p.stem: p for p in sorted((ROOT / "configs" / "faults").glob("*.yaml"))}

#: config stem -> (the fault kind it injects, what the supervisor detects it as, the most cycles
#: (1 kHz) detection may take). Frame faults are random: the bounds hold for the configs' seed and
#: leave room for others.
EXPECTED = {
    # a reply missing at the read (rx_no_reply) or a repeated counter is a lost frame, and the
    # first one is a fault (safety.lost_frames_limit 0): the bound is 3 cycles
    "drop": ("drop", "frames_lost", 3),
    "delay": ("delay", "frames_lost", 3),           # a delayed frame is missing from its cycle
    "corrupt": ("corrupt", "frames_rejected", 3),   # the first frame whose CRC fails
    "duplicate": ("duplicate", "frames_lost", 3),   # the first repeated counter
    # a silent node answers no SYNC: its reply is missing at once (the slave's own node: the worst
    # case, nothing can command the slave, its drive's watchdog stops it; the master's: the slave backs away)
    "silence": ("silence", "frames_lost", 3),
    "silence_master": ("silence", "frames_lost", 3),
    "freeze": ("freeze", "sensor_stuck", 10),       # 8 ms of bit-identical force in contact with the beating heart
    "saturate": ("saturate", "sensor_saturated", 1),
    "nan": ("nan", "frames_lost", 3),               # NaN cannot be encoded: the node sends no reply
    "bias_jump": ("bias_jump", "sensor_jump", 1),   # 2 N in one cycle
}
#: configs whose slave cannot be commanded after the fault: it must end at rest, braked, not clear
SLAVE_UNCOMMANDABLE = {"silence"}
FORCE_LIMIT_N = 5.5


def test_there_is_a_config_for_every_fault_kind():
    from drivers.faults import FAULT_KINDS

    assert set(FAULT_CONFIGS) == set(EXPECTED)
    assert {kind for kind, _, _ in EXPECTED.values()} == set(FAULT_KINDS)


@pytest.mark.parametrize("stem", sorted(EXPECTED))
def test_injected_fault_is_caught_and_the_tissue_is_safe(stem, tmp_path, capsys):
    code = main(["run", str(FAULT_CONFIGS[stem]), "--out", str(tmp_path), "--no-progress", "--no-plots"])
    err = capsys.readouterr().err
    kind, detected_as, max_cycles = EXPECTED[stem]
    assert code == EXIT_SAFETY_FAULT, err
    assert "safety fault latched (retreat)" in err and detected_as in err

    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["safety_state"] == "retreat" and metrics["force_limit_n"] == FORCE_LIMIT_N
    [injected] = metrics["injected_faults"]
    assert injected["kind"] == kind and injected["detected_as"] == detected_as
    assert 0 <= injected["latency_cycles"] <= max_cycles, injected
    assert metrics["faults"][0]["kind"] == detected_as

    # telemetry intact to the end: every cycle recorded, the safe state from detection on
    table = load_telemetry(tmp_path / "telemetry.csv")
    t = np.asarray(table["time_s"])
    assert len(t) == 14000 and t[-1] == pytest.approx(13.999)
    state = np.asarray(table["safety_state"])
    detected = t >= injected["detected_s"] - 1e-9
    assert np.all(state[detected] == 2) and np.all(state[t < 12.0] == 0)

    # the tissue was never pushed past the limit (the simulator's true force)
    tissue = np.asarray(table["truth_tissue_force_n"])
    assert tissue.max() < FORCE_LIMIT_N
    last_second = t >= 13.0
    if stem in SLAVE_UNCOMMANDABLE:
        # its drive stopped it once (the command watchdog), braked it at standstill and it stayed
        # braked: no command reached it again. (The telemetry's slave position is the last the
        # silent node sent; the world's own is checked in tests/test_can_watchdog.py.)
        counters = json.loads((tmp_path / "health.json").read_text())["firmware"]["counters"]
        assert counters["slave_robot.command_timeout"] == 1 and counters["slave_robot.brake_engaged"] == 1
        assert "slave_robot.command_resumed" not in counters
        assert counters["slave_robot.first_injected_at_us"] == 12_000_000
        return
    # the slave ends clear of the beating heart
    assert np.all(tissue[last_second] == 0.0)
    slave = np.asarray(table["slave_position_x_m"])
    heart = np.asarray(table["truth_heart_position_m"])
    assert np.max(slave[last_second]) < np.min(heart[last_second])


def test_a_nan_from_an_in_process_sensor_is_caught_in_its_cycle_and_never_reaches_the_models(tmp_path, capsys):
    """Without a bus a NaN reaches the controller itself: the per-cycle guard must stop it there."""
    code = main(["run", str(ROOT / "configs" / "sim_mva.yaml"), "--out", str(tmp_path), "--no-progress", "--no-plots",
                 "--set", "duration_s=13", "--set", "faults=[{kind: nan, device: slave_sensor, at_s: 12.0}]"])
    assert code == EXIT_SAFETY_FAULT
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    [injected] = metrics["injected_faults"]
    assert injected["detected_as"] == "non_finite" and injected["latency_cycles"] == 0
    table = load_telemetry(tmp_path / "telemetry.csv")
    for column in ("slave_reference_x_m", "master_reference_x_m", "slave_effort_x", "master_effort_x"):
        assert np.all(np.isfinite(np.asarray(table[column]))), column
    assert metrics["safety_state"] == "retreat"
    assert np.asarray(table["truth_tissue_force_n"])[-1000:].max() == 0.0  # clear of the heart by the end
