"""The supervisor's false alarms over long fault-free runs: every shipped config without a fault,
over many seeds, counting the faults it latched (there must be none).

    python benchmarks/false_alarms.py [--seeds N] [--jobs J]

Each config runs to its full duration once per seed (1..N), telemetry off, its devices as the
config has them (over the virtual CAN bus where it says so; the hardware example on its simulated
devices). A seed changes the sensor noise, the CAN frame timing is the same. Prints, per config,
the runs, the simulated time and the faults, then the total simulated time: the detection limits
(README, Safety) were chosen so that it stays zero over more than an hour of simulated time.
"""

from __future__ import annotations

import argparse
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: the shipped configs that inject no fault, and whether they run on their simulated devices
CONFIGS = {
    "sim_mva.yaml": False, "sim_stc.yaml": False, "vcan_mva.yaml": False, "exp_mva.yaml": False,
    "exp_stc.yaml": False, "study_line.yaml": False, "hardware_socketcan.example.yaml": True,
}


def run_one(config: str, seed: int, simulate: bool) -> tuple[str, int, float, list[str]]:
    from teleop.config import load_config
    from teleop.service import Service

    loaded = load_config(ROOT / "configs" / config, [f"seed={seed}", "telemetry.enabled=false"], simulate=simulate)
    with Service(loaded) as service:
        result = service.run(None)
    return config, seed, result.sim_time_s, [str(f) for f in result.faults]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=12, help="runs per config, seeds 1..N (default 12)")
    parser.add_argument("--jobs", type=int, default=2, help="runs at once, one process each (default 2)")
    parser.add_argument("--configs", nargs="*", default=sorted(CONFIGS), help="which shipped configs")
    args = parser.parse_args()
    start = time.perf_counter()
    totals: dict[str, list[float]] = {name: [0, 0.0, 0] for name in args.configs}  # runs, simulated s, faults
    alarms: list[str] = []
    with ProcessPoolExecutor(args.jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(run_one, name, seed, CONFIGS[name]) for name in args.configs
                   for seed in range(1, args.seeds + 1)]
        for future in futures:
            config, seed, sim_s, faults = future.result()
            entry = totals[config]
            entry[0] += 1
            entry[1] += sim_s
            entry[2] += len(faults)
            alarms += [f"{config} seed {seed}: {fault}" for fault in faults]
    print("| config | runs | simulated time | faults latched |")
    print("|---|---|---|---|")
    for name, (runs, sim_s, faults) in totals.items():
        print(f"| `{name}` | {runs:.0f} | {sim_s:.0f} s | {faults:.0f} |")
    simulated = sum(entry[1] for entry in totals.values())
    print(f"total: {simulated:.0f} s ({simulated / 3600:.2f} h) of simulated time, {len(alarms)} false alarms "
          f"({time.perf_counter() - start:.0f} s wall)")
    for alarm in alarms:
        print(f"  {alarm}")


if __name__ == "__main__":
    main()
