"""The sweep engine's throughput and overhead (teleop sweep, teleop.sweep).

    python benchmarks/bench_sweep.py [--points 16] [--duration 2.0]

The same points (the paper's scenario 1, cut to ``--duration`` s, ``controller.force_scale`` varied
over ``--points`` values) three ways: one after another in this process (``run_point``, the
function a worker runs, called directly, after one untimed point for its first imports), then
as a sweep on a local cluster of 1 and of 2 workers (whose start-up imports the same, in each
worker: ``engine.warm_up``). Printed: points per minute of each, the 2-worker speed-up over 1 (the target: >= 1.8x),
the cluster's start-up, and the engine's overhead per point: the 1-worker sweep's time, start-up
excluded, against the in-process one's (the target: <= 5 %). No assertion: the figures depend on
the machine, and on what else it runs.
"""

from __future__ import annotations

import argparse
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


def cluster_start_s(workers: int) -> float:
    start = time.perf_counter()
    with engine.Pool(max_workers=workers) as pool:
        assert pool.client is not None
        pool.client.wait_for_workers(workers)
        started = time.perf_counter() - start
    return started


def on_cluster(sweep: Path, out: Path, workers: int) -> float:
    start = time.perf_counter()
    summary = run_sweep(sweep, out, workers=workers, maps_too=False)
    assert summary.counts["ok"] == summary.ran, summary.counts
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=16)
    parser.add_argument("--duration", type=float, default=2.0, help="simulated seconds per point (default 2.0)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as scratch:
        directory = Path(scratch)
        sweep = write_sweep(directory, args.points, args.duration)
        start = time.perf_counter()
        plan_points(load_sweep(sweep))
        planning = time.perf_counter() - start  # a sweep validates every point first: part of its time
        sequential = in_process(sweep)
        startup = {n: cluster_start_s(n) for n in (1, 2)}
        total = {n: on_cluster(sweep, directory / f"out{n}", n) for n in (1, 2)}
    n = args.points
    print(f"{n} points of {args.duration:g} s simulated (configs/sim_mva.yaml, controller.force_scale varied)")
    print(f"  in one process, one after another: {sequential:7.1f} s  {60 * n / sequential:6.1f} points/min")
    for workers in (1, 2):
        work = total[workers] - startup[workers]
        print(f"  sweep, {workers} worker{'s' if workers > 1 else ' '}: {total[workers]:7.1f} s  "
              f"{60 * n / total[workers]:6.1f} points/min ({60 * n / work:6.1f} without the cluster's "
              f"{startup[workers]:.1f} s start-up)")
    print(f"  speed-up, 2 workers over 1: {total[1] / total[2]:.2f}x "
          f"({(total[1] - startup[1]) / (total[2] - startup[2]):.2f}x without start-up; target >= 1.8x)")
    for label, extra in (("", 0.0), (", and the validation of every point before the sweep", planning)):
        overhead = (total[1] - startup[1] - extra - sequential) / n
        print(f"  engine overhead per point (1 worker, against in-process; start-up{label} excluded): "
              f"{overhead * 1e3:+.0f} ms, {100 * overhead / (sequential / n):+.1f} % of a point (target <= 5 %)")


if __name__ == "__main__":
    main()
