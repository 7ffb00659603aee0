"""The sweep engine's throughput and overhead (teleop sweep, teleop.sweep).

    python benchmarks/bench_sweep.py [--points 16] [--duration 2.0]

The same points (the paper's scenario 1, cut to ``--duration`` s, ``controller.force_scale`` varied
over ``--points`` values) three ways: one after another in this process (``run_point``, the
function a worker runs, called directly, after one untimed point for its first imports), then
as a sweep on a local cluster of 1 and of 2 workers (whose start-up imports the same, in each
worker: ``engine.warm_up``). Printed: points per minute of each, the 2-worker speed-up over 1 (the
target: >= 1.8x), the cluster's start-up and shut-down (those of the sweep's own cluster, timed as
it runs), and the engine's overhead per point: the 1-worker sweep's time, start-up and shut-down
excluded, against the in-process one's (the target: <= 5 %), with and without the validation of
every point the sweep makes first (timed in this process once warm, as the sweep's is). Then the
machine's own speed-up, a fixed pure-Python loop in two processes at once against one: the
ceiling of the sweep's (a VM's second CPU may be shared with other guests). The load
average before and after is printed too: on a machine that runs something else the figures say
little. No assertion: the figures depend on the machine, and on what else it runs.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from teleop.sweep import engine, run_sweep  # noqa: E402
from teleop.sweep.point import run_point  # noqa: E402
from teleop.sweep.spec import load_sweep, plan_points  # noqa: E402


def write_sweep(directory: Path, points: int, duration_s: float) -> Path:
    scales = [round(0.40 + 0.5 * i / max(1, points - 1), 6) for i in range(points)]
    path = directory / "bench.yaml"
    path.write_text(yaml.safe_dump({"base": str(ROOT / "configs" / "sim_mva.yaml"), "set": {"duration_s": duration_s},
                                    "grid": {"controller.force_scale": scales}}, sort_keys=False))
    return path


def in_process(sweep: Path) -> float:
    points = plan_points(load_sweep(sweep))
    run_point(points[0].raw, points[0].point_id, None)  # its first imports, as a worker's at its start: untimed
    start = time.perf_counter()
    for point in points:
        row = run_point(point.raw, point.point_id, None)
        assert row["status"] == "ok", row
    return time.perf_counter() - start


class PoolTimes:
    """The start-up (``Pool.__enter__``: the cluster, its workers, their warm-up) and the shut-down
    (``Pool.close``) of the pools a sweep makes, timed around the engine's own methods."""

    def __init__(self) -> None:
        self.start_s = self.close_s = 0.0

    def __enter__(self) -> PoolTimes:
        self._enter, self._close = engine.Pool.__enter__, engine.Pool.close
        times = self

        def enter(pool: engine.Pool) -> engine.Pool:
            start = time.perf_counter()
            try:
                return times._enter(pool)
            finally:
                times.start_s += time.perf_counter() - start

        def close(pool: engine.Pool) -> None:
            start = time.perf_counter()
            try:
                times._close(pool)
            finally:
                times.close_s += time.perf_counter() - start

        setattr(engine.Pool, "__enter__", enter)
        setattr(engine.Pool, "close", close)
        return self

    def __exit__(self, *exc: object) -> None:
        setattr(engine.Pool, "__enter__", self._enter)
        setattr(engine.Pool, "close", self._close)


def on_cluster(sweep: Path, out: Path, workers: int) -> tuple[float, PoolTimes]:
    with PoolTimes() as pool_times:
        start = time.perf_counter()
        summary = run_sweep(sweep, out, workers=workers, maps_too=False)
        total = time.perf_counter() - start
    assert summary.counts["ok"] == summary.ran, summary.counts
    return total, pool_times


#: a fixed piece of pure-Python work, for the machine's own scaling from one process to two
_SPIN = "import time\nt = time.perf_counter()\nx = 0\nfor i in range(20_000_000):\n    x += i * i\nprint(time.perf_counter() - t)"


def machine_speed_up() -> float:
    """What this machine gives two CPU-bound processes at once against one: the ceiling of any
    two-worker speed-up here (a 2-vCPU VM whose second CPU is shared gives less than 2x)."""
    def spin(copies: int) -> float:
        start = time.perf_counter()
        processes = [subprocess.Popen([sys.executable, "-c", _SPIN], stdout=subprocess.DEVNULL) for _ in range(copies)]
        for process in processes:
            process.wait(timeout=300)
        return time.perf_counter() - start
    return 2 * spin(1) / spin(2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=16)
    parser.add_argument("--duration", type=float, default=2.0, help="simulated seconds per point (default 2.0)")
    args = parser.parse_args()
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as scratch:
        directory = Path(scratch)
        sweep = write_sweep(directory, args.points, args.duration)
        sequential = in_process(sweep)
        start = time.perf_counter()
        plan_points(load_sweep(sweep))
        planning = time.perf_counter() - start  # a sweep validates every point first: part of its time
        runs = {n: on_cluster(sweep, directory / f"out{n}", n) for n in (1, 2)}
        ceiling = machine_speed_up()
    load_after = os.getloadavg()
    n = args.points
    total = {workers: run[0] for workers, run in runs.items()}
    work = {workers: run[0] - run[1].start_s - run[1].close_s for workers, run in runs.items()}
    print(f"{n} points of {args.duration:g} s simulated (configs/sim_mva.yaml, controller.force_scale varied); "
          f"load average {load_before[0]:.2f} before, {load_after[0]:.2f} after ({os.cpu_count()} CPUs)")
    print(f"  in one process, one after another: {sequential:7.1f} s  {60 * n / sequential:6.1f} points/min")
    for workers, (elapsed, pool_times) in runs.items():
        print(f"  sweep, {workers} worker{'s' if workers > 1 else ' '}: {elapsed:7.1f} s  "
              f"{60 * n / elapsed:6.1f} points/min ({60 * n / work[workers]:6.1f} without the cluster's "
              f"{pool_times.start_s:.1f} s start-up and {pool_times.close_s:.1f} s shut-down)")
    print(f"  speed-up, 2 workers over 1: {total[1] / total[2]:.2f}x "
          f"({work[1] / work[2]:.2f}x without start-up and shut-down; target >= 1.8x); the machine's own, "
          f"two CPU-bound processes against one: {ceiling:.2f}x")
    for label, extra in (("", 0.0), (", and the validation of every point before the sweep", planning)):
        overhead = (work[1] - extra - sequential) / n
        print(f"  engine overhead per point (1 worker, against in-process; start-up, shut-down{label} excluded): "
              f"{overhead * 1e3:+.0f} ms, {100 * overhead / (sequential / n):+.1f} % of a point (target <= 5 %)")


if __name__ == "__main__":
    main()
