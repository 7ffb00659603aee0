"""teleop sweep on Dask: a scheduler and two workers started here as subprocesses (127.0.0.1, a free
port, no dashboard, stopped by their process ids), and the local cluster. The same points give the
same metrics, to the last bit, on both and in a plain ``teleop run``; refused, failed and safety
points are rows and the sweep goes on; a rerun runs nothing twice; a killed worker's point is rerun.
"""

from __future__ import annotations

import ctypes
import glob
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import polars as pl
import psutil
import pytest
import yaml

from teleop.cli import main
from teleop.sweep import engine, run_sweep

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "tests" / "fixtures" / "sweep_base.yaml"
#: what differs between two runs of the same point: how long they took
TIMING = {"wall_s", "loop_wall_s", "worker_pid"}
START_TIMEOUT_S = 60.0


def _dask(*args: str, log: Path) -> subprocess.Popen[bytes]:
    env = {**os.environ, **engine.BLAS_THREAD_ENV}
    with log.open("wb") as out:
        return subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_" + args[0], *args[1:]],
                                stdout=out, stderr=subprocess.STDOUT, env=env, cwd=ROOT)


def _stop(process: subprocess.Popen[bytes]) -> None:
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=15)


@pytest.fixture(scope="module")
def scheduler(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A `dask scheduler` and two `dask worker`s (one process, one thread each) on 127.0.0.1."""
    from distributed import Client

    where = tmp_path_factory.mktemp("dask")
    address_file = where / "scheduler.json"
    # --no-dashboard leaves the HTTP endpoints (health, metrics), on every interface unless told
    loopback = ("--no-dashboard", "--dashboard-address", "127.0.0.1:0")
    processes = [_dask("scheduler", "--host", "127.0.0.1", "--port", "0", *loopback,
                       "--scheduler-file", str(address_file), log=where / "scheduler.log")]
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while not address_file.exists() or not address_file.read_text().strip():
            assert processes[0].poll() is None, (where / "scheduler.log").read_text()
            assert time.monotonic() < deadline, "the scheduler did not start"
            time.sleep(0.2)
        address = json.loads(address_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for i in range(2):
            processes.append(_dask("worker", address, "--host", "127.0.0.1", "--nworkers", "1", "--nthreads", "1",
                                   *loopback, "--death-timeout", "60", log=where / f"worker{i}.log"))
        with Client(address, timeout=START_TIMEOUT_S) as client:
            client.wait_for_workers(2, timeout=START_TIMEOUT_S)
        yield address
    finally:
        for process in reversed(processes):
            _stop(process)


def write_sweep(path: Path, **spec: object) -> Path:
    path.write_text(yaml.safe_dump({"base": str(BASE), **spec}, sort_keys=False))
    return path


def _metrics(frame: pl.DataFrame) -> dict[tuple, dict]:
    """Each row's numbers, by (parameter values, seed), timing left out."""
    out = {}
    for row in frame.iter_rows(named=True):
        key = (row["controller.force_scale"], row["seed"])
        out[key] = {k: v for k, v in row.items() if k not in TIMING}
    return out


def test_the_same_points_give_bit_identical_metrics_on_a_scheduler_a_local_cluster_and_teleop_run(
        tmp_path: Path, scheduler: str) -> None:
    sweep = write_sweep(tmp_path / "s.yaml", set={"world.noise.variance_n2": 0.01},
                        grid={"controller.force_scale": [0.5, 0.8]}, seeds=[3])
    remote = run_sweep(sweep, tmp_path / "remote", scheduler=scheduler, maps_too=False)
    local = run_sweep(sweep, tmp_path / "local", workers=2, maps_too=False)
    assert remote.ran == local.ran == 2 and remote.counts["ok"] == local.counts["ok"] == 2
    a = _metrics(pl.read_parquet(tmp_path / "remote" / "results.parquet"))
    b = _metrics(pl.read_parquet(tmp_path / "local" / "results.parquet"))
    assert a == b  # every column, floats compared exactly
    assert a[(0.5, 3)]["point_id"] != a[(0.8, 3)]["point_id"]

    assert main(["run", str(BASE), "--set", "world.noise.variance_n2=0.01", "--set", "controller.force_scale=0.8",
                 "--seed", "3", "--out", str(tmp_path / "plain"), "--no-plots", "--no-progress"]) == 0
    plain = json.loads((tmp_path / "plain" / "metrics.json").read_text())
    row = a[(0.8, 3)]
    numbers = {k: v for k, v in plain.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    assert numbers.keys() - {"wall_s"} <= row.keys()
    for key, value in numbers.items():
        if key != "wall_s":
            assert row[key] == value, key  # exactly: the same run, in another process
    assert isinstance(row["master_tracking_mae_m"], float) and math.isfinite(row["master_tracking_mae_m"])


def test_refused_failed_and_safety_points_are_rows_and_a_rerun_runs_only_new_points(
        tmp_path: Path, scheduler: str) -> None:
    """rate 5000 Hz: the checks refuse it (no run); a NaN injected into the slave's sensor: the
    supervisor latches (safety); a duration (1e5 s) whose telemetry (about 1.5 TB) cannot fit on the
    disk (nor in memory, so a point records it to its file): valid, and the run fails before its
    first cycle (failed). The sweep goes on past each."""
    nan_fault = [{"kind": "nan", "device": "slave_sensor", "at_s": 0.25}]
    spec = dict(grid={"controller.rate_hz": [5000, 10000], "faults": [[], nan_fault], "duration_s": [0.5, 1.0e5]})
    sweep = write_sweep(tmp_path / "s.yaml", **spec)
    out = tmp_path / "out"
    first = run_sweep(sweep, out, scheduler=scheduler)
    assert (first.planned, first.skipped, first.ran) == (8, 0, 4)
    assert first.counts == {"ok": 1, "refused": 4, "failed": 2, "safety": 1}
    table = pl.read_parquet(out / "results.parquet")
    by = {(r["controller.rate_hz"], r["faults"] != "[]", r["duration_s"]): r for r in table.iter_rows(named=True)}
    refused = by[(5000, False, 0.5)]
    assert refused["status"] == "refused" and refused["exit_code"] == 2 and "unstable" in refused["message"]
    assert refused["wall_s"] == 0.0 and refused["cycles"] is None  # no simulation
    safety = by[(10000, True, 0.5)]
    assert safety["status"] == "safety" and safety["exit_code"] == 3 and "non_finite on slave_sensor" in safety["message"]
    assert safety["cycles"] == 5000 and safety["max_fe_n"] is not None
    failed = by[(10000, False, 1.0e5)]
    assert failed["status"] == "failed" and failed["exit_code"] == 1 and "ResultsError" in failed["message"]
    assert by[(10000, False, 0.5)]["status"] == "ok"
    assert (out / "sweep.md").read_text().count("refused") >= 1 and (out / "map_hfcs_ratio.png").exists()

    again = run_sweep(sweep, out, scheduler=scheduler, maps_too=False)
    assert (again.skipped, again.ran) == (8, 0)
    assert pl.read_parquet(out / "results.parquet").height == 8  # nothing ran twice

    write_sweep(tmp_path / "s.yaml", **spec, seeds=[1, 2])  # the base's seed is 1: only seed 2 is new
    changed = run_sweep(sweep, out, scheduler=scheduler, maps_too=False)
    assert (changed.planned, changed.skipped, changed.ran) == (16, 8, 4)
    table = pl.read_parquet(out / "results.parquet")
    assert table.height == 16 and table["point_id"].n_unique() == 16
    assert sorted(table.group_by("seed").len().rows()) == [(1, 8), (2, 8)]


def test_a_killed_workers_point_is_rerun_by_the_engine(tmp_path: Path, scheduler: str) -> None:
    """One point of 12 s (a few seconds of work, compiled: long enough to be killed inside); its
    worker process is killed (SIGKILL, by its pid) while it runs: Dask reruns it on a worker that
    lives, and the sweep ends with its row, ok."""
    from distributed import Client

    sweep = write_sweep(tmp_path / "s.yaml", set={"duration_s": 12.0}, grid={"controller.force_scale": [0.63]})
    result: dict = {}
    thread = threading.Thread(target=lambda: result.update(summary=run_sweep(
        sweep, tmp_path / "out", scheduler=scheduler, maps_too=False)))
    killed = None
    with Client(scheduler, timeout=START_TIMEOUT_S) as client:
        thread.start()
        deadline = time.monotonic() + START_TIMEOUT_S
        while killed is None and time.monotonic() < deadline:
            busy = [worker for worker, tasks in client.processing().items() if tasks]
            if busy:
                time.sleep(0.5)  # inside the run, not before it
                killed = client.run(os.getpid, workers=busy)[busy[0]]
                os.kill(killed, signal.SIGKILL)
            time.sleep(0.1)
        thread.join(timeout=120)
        assert killed is not None and not thread.is_alive()
        client.wait_for_workers(2, timeout=START_TIMEOUT_S)  # the nanny restarted it, for the tests after
    summary = result["summary"]
    assert summary.ran == 1 and summary.counts["ok"] == 1
    [row] = pl.read_parquet(tmp_path / "out" / "results.parquet").iter_rows(named=True)
    assert row["status"] == "ok" and row["cycles"] == 120000 and row["worker_pid"] != killed


def _blas_threads() -> int:
    """The threads numpy's own OpenBLAS uses in this process."""
    import numpy

    [library] = glob.glob(os.path.join(os.path.dirname(numpy.__file__), "..", "numpy.libs", "lib*openblas*.so*"))
    blas = ctypes.CDLL(library)
    for name in ("scipy_openblas_get_num_threads64_", "openblas_get_num_threads64_", "openblas_get_num_threads"):
        if hasattr(blas, name):
            return int(getattr(blas, name)())
    raise AssertionError(f"{library}: no openblas_get_num_threads")


def _worker_settings() -> tuple:
    import dask
    import polars

    return (os.environ.get("POLARS_MAX_THREADS"), os.environ.get("MALLOC_TRIM_THRESHOLD_"),
            dask.config.get("distributed.worker.profile.enabled"), dask.config.get("distributed.admin.tick.interval"),
            polars.thread_pool_size())


def _point_and_its_new_modules(raw: dict, point_id: str) -> tuple[str, list[str]]:
    from teleop.sweep.point import run_point

    before = set(sys.modules)
    row = run_point(raw, point_id, None)
    return row["status"], sorted(set(sys.modules) - before)


def test_a_workers_first_point_imports_nothing_the_warm_up_did_not(tmp_path: Path) -> None:
    """engine.warm_up imports what a point imports (the transports, the checks, the report's table
    included), so that no point pays a worker's first imports."""
    from teleop.sweep.spec import load_sweep, plan_points

    [point] = plan_points(load_sweep(write_sweep(tmp_path / "s.yaml", set={"duration_s": 0.05},
                                                 grid={"controller.force_scale": [0.63]})))
    with engine.Pool(max_workers=1) as pool:
        status, new = pool.submit(_point_and_its_new_modules, point.raw, point.point_id).result()
    assert status == "ok" and new == []


def test_the_local_cluster_listens_on_loopback_with_one_blas_thread_per_worker(scheduler: str) -> None:
    """Every server this test session started listens on 127.0.0.1: the local cluster's, and the
    scheduler's and workers' of the fixture (the `dask` commands as the README gives them)."""
    with engine.Pool(max_workers=2) as pool:
        assert pool.client is not None
        info = pool.client.scheduler_info()
        assert info["address"].startswith("tcp://127.0.0.1:")
        assert all(address.startswith("tcp://127.0.0.1:") for address in info["workers"])
        assert pool.client.run(lambda: os.environ.get("OMP_NUM_THREADS")) and set(
            pool.client.run(lambda: os.environ.get("OMP_NUM_THREADS")).values()) == {"1"}
        assert set(pool.client.run(_blas_threads).values()) == {1}
        assert pool.client.nthreads() and set(pool.client.nthreads().values()) == {1}
        # one polars thread, no profiler, slow ticks, no malloc trimming (engine.LOCAL_CLUSTER_CONFIG)
        assert set(pool.client.run(_worker_settings).values()) == {("1", None, False, "1s", 1)}
        me = psutil.Process()
        listening = [c.laddr for p in [me, *me.children(recursive=True)] for c in p.net_connections(kind="inet")
                     if c.status == psutil.CONN_LISTEN]
        assert len(listening) >= 3 and {address.ip for address in listening} == {"127.0.0.1"}
