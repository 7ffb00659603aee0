"""Run every fault-injection config and print the README's safety table.

    python benchmarks/fault_table.py [--out DIR]

Each configs/faults/*.yaml is the paper's scenario 1 over the virtual CAN bus with one fault
injected at 12 s, in firm contact. For each: what the supervisor detected it as, after how many
cycles, the peak true tissue force from the injection to the end, the final safety state, and how
far the slave ends from the heart's nearest approach over the last second.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import tempfile
from pathlib import Path

import numpy as np

from teleop.analysis import load_telemetry
from teleop.cli import main as teleop

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", type=Path, default=None, help="keep the runs here (default: a temporary directory)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        print("| fault injected (at 12 s, in contact) | detected as | latency | peak tissue force after | final state "
              "| slave clearance at end | exit |")
        print("|---|---|---|---|---|---|---|")
        for config in sorted((ROOT / "configs" / "faults").glob("*.yaml")):
            run_dir = out / config.stem
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                code = teleop(["run", str(config), "--out", str(run_dir), "--no-progress", "--no-plots"])
            metrics = json.loads((run_dir / "metrics.json").read_text())
            [injected] = metrics["injected_faults"]
            table = load_telemetry(run_dir / "telemetry.csv")
            t = np.asarray(table["time_s"])
            after = t >= injected["injected_s"]
            last = t >= t[-1] - 1.0
            tissue = np.asarray(table["truth_tissue_force_n"])
            clearance = np.min(np.asarray(table["truth_heart_position_m"])[last]) - np.max(np.asarray(table["slave_position_x_m"])[last])
            latency = (f"{injected['latency_cycles']} cycles ({1e3 * injected['latency_s']:.0f} ms)"
                       if injected["latency_cycles"] is not None else "not detected")
            print(f"| {injected['kind']} ({injected['device']}) | {injected['detected_as']} ({injected['detected_on']}) "
                  f"| {latency} | {tissue[after].max():.2f} N | {metrics['safety_state']} | {1e3 * clearance:.1f} mm | {code} |")


if __name__ == "__main__":
    main()
