"""Run every fault-injection config and print the README's safety table.

    python benchmarks/fault_table.py [--out DIR]

Each configs/faults/*.yaml is the paper's scenario 1 over the virtual CAN bus with one fault
injected at 12 s, in firm contact. For each: what the supervisor detected it as, after how many
cycles from the injection; when the fault first hit a frame (frame and node faults act on a
node's frames, the random ones not necessarily on the first: the node keeps the time of its first
hit, ``<device>.first_injected_at_us`` in the firmware's counters in health.json) and the latency
from that frame; the peak true tissue force from the injection to the end; the final safety state
(and which robots their own drive braked: a robot whose node is silent cannot be commanded, and
its drive's command watchdog stops it);
and how far the slave ends from the heart's nearest approach over the last second, or, if it
still touches the tissue then, the peak force of that touch.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import tempfile
from pathlib import Path

import numpy as np
import yaml

from teleop.analysis import load_telemetry
from teleop.cli import main as teleop

ROOT = Path(__file__).resolve().parents[1]


def _cycles(seconds: float, period_s: float) -> str:
    cycles = round(seconds / period_s)
    return f"{cycles} cycles ({1e3 * cycles * period_s:.0f} ms)"


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", type=Path, default=None, help="keep the runs here (default: a temporary directory)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        print("| fault injected (at 12 s, in contact) | detected as | latency | first frame hit | latency from it "
              "| peak tissue force after | final state | slave clearance at end | exit |")
        print("|---|---|---|---|---|---|---|---|---|")
        for config in sorted((ROOT / "configs" / "faults").glob("*.yaml")):
            run_dir = out / config.stem
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                code = teleop(["run", str(config), "--out", str(run_dir), "--no-progress", "--no-plots"])
            metrics = json.loads((run_dir / "metrics.json").read_text())
            [injected] = metrics["injected_faults"]
            resolved = yaml.safe_load((run_dir / "config.resolved.yaml").read_text())
            period_s = 1.0 / float(resolved["controller"]["rate_hz"])
            firmware = json.loads((run_dir / "health.json").read_text()).get("firmware", {}).get("counters", {})
            table = load_telemetry(run_dir / "telemetry.csv")
            t = np.asarray(table["time_s"])
            after = t >= injected["injected_s"]
            last = t >= t[-1] - 1.0
            tissue = np.asarray(table["truth_tissue_force_n"])
            detected = injected["latency_cycles"] is not None
            latency = f"{injected['latency_cycles']} cycles ({1e3 * injected['latency_s']:.0f} ms)" if detected else "not detected"
            first_us = firmware.get(f"{injected['device']}.first_injected_at_us")
            if first_us is None:  # a sensor fault: it acts on the readings from the injection on
                first, from_first = "— (readings)", "—"
            else:
                first_s = first_us * 1e-6
                first = f"+{_cycles(first_s - injected['injected_s'], period_s)}"
                from_first = _cycles(injected["detected_s"] - first_s, period_s) if detected else "—"
            state = metrics["safety_state"]
            braked = sorted(k.removesuffix(".brake_engaged") for k, v in firmware.items() if k.endswith(".brake_engaged") and v)
            if braked:
                state += f" ({', '.join(braked)} braked by its drive)"
            if tissue[last].max() > 0.0:
                clearance = f"touching (up to {tissue[last].max():.2f} N)"
            else:
                gap = np.min(np.asarray(table["truth_heart_position_m"])[last]) - np.max(np.asarray(table["slave_position_x_m"])[last])
                clearance = f"{1e3 * gap:.1f} mm"
            print(f"| {injected['kind']} ({injected['device']}) | {injected['detected_as']} ({injected['detected_on']}) "
                  f"| {latency} | {first} | {from_first} | {tissue[after].max():.2f} N | {state} | {clearance} | {code} |")


if __name__ == "__main__":
    main()
