"""``rx_no_reply`` over a whole run (drivers/can/link.py): a lockstep run over the virtual bus answers
every SYNC before the reads, so a fault-free run never counts it; dropped frames count at once."""

from __future__ import annotations

import json
from pathlib import Path

from teleop.cli import main

ROOT = Path(__file__).resolve().parents[1]
VCAN = ROOT / "configs" / "vcan_mva.yaml"
PROXIES = ("master_robot", "slave_robot", "master_sensor", "slave_sensor", "heart_tracker")


def _health(tmp_path: Path, *overrides: str) -> dict:
    args = ["run", str(VCAN), "--out", str(tmp_path), "--no-progress", "--no-plots"]
    for override in overrides:
        args += ["--set", override]
    main(args)
    return json.loads((tmp_path / "health.json").read_text())


def test_a_fault_free_run_never_counts_a_missing_reply(tmp_path):
    health = _health(tmp_path, "duration_s=2")
    for name in PROXIES:
        counters = health[name]["counters"]
        assert counters["rx_ok"] >= 2000, (name, counters)
        assert "rx_no_reply" not in counters and "rx_timeout" not in counters, (name, counters)


def test_dropped_frames_count_as_no_reply(tmp_path):
    health = _health(tmp_path, "duration_s=0.5", "faults=[{kind: drop, device: slave_sensor, at_s: 0.3, probability: 0.5}]")
    dropped = health["firmware"]["counters"]["slave_sensor.injected_drop"]
    no_reply = health["slave_sensor"]["counters"]["rx_no_reply"]
    # one wrench frame per cycle on CAN FD, read once a cycle; a dropped heartbeat (every 0.1 s) is no part of it
    assert dropped - 3 <= no_reply <= dropped and no_reply > 10
    for name in PROXIES:
        if name != "slave_sensor":
            assert "rx_no_reply" not in health[name]["counters"], name
