"""Where the work runs: a Dask local cluster on 127.0.0.1, or a running scheduler when one is named.

``Pool`` is what ``teleop sweep`` and ``teleop study`` submit to: ``submit(fn, *args)`` returns a
Dask future (``pure=False``: two equal submissions are two runs), and ``as_completed`` yields them
as they finish. By default a ``LocalCluster`` of worker processes, one per CPU, each with one
thread and one BLAS and polars thread (:data:`LOCAL_CLUSTER_CONFIG`: without the Dask defaults
that cost a point time), every server of it (scheduler, workers, nannies, HTTP endpoints) on
127.0.0.1; with ``scheduler`` (or ``DASK_SCHEDULER_ADDRESS``) the client connects to that
scheduler instead, whose workers were started with ``dask worker``. A worker that dies while it
runs a task (killed, out of memory) loses nothing: the scheduler reruns its task on another worker,
up to ``distributed.scheduler.allowed-failures`` times (3 by default), after which the task's
future raises ``KilledWorker``.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from typing import Any

import dask
from distributed import Client, Future, LocalCluster
from distributed import as_completed as as_completed  # re-exported: the pool's futures finish through it

#: one BLAS/OpenMP thread per worker: the workers are the parallelism, one per CPU
BLAS_THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
#: what a worker's environment sets before it starts: one BLAS thread, and one polars thread (a
#: point with --keep-telemetry formats its CSV with polars, which would use a pool per CPU)
WORKER_ENV = {**BLAS_THREAD_ENV, "POLARS_MAX_THREADS": "1"}
#: The local cluster's Dask settings, where its defaults cost a point time (measured in a worker,
#: the interpreted build, README "Design-space sweeps"): the worker's profiler samples every
#: thread's stack every 10 ms and its event loop ticks every 20 ms, each time holding the GIL the
#: point's loop runs under (the worker's event loop took 6 % of a core during the points, 2 %
#: without); and Dask's MALLOC_TRIM_THRESHOLD_ (malloc gives freed memory back to the system at
#: once) made every point's large buffers new pages again (3x the page faults). The nanny passes
#: these to the worker processes it starts and restarts.
LOCAL_CLUSTER_CONFIG: dict[str, Any] = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.nanny.pre-spawn-environ": dict(BLAS_THREAD_ENV),
}
#: how long to wait for a named scheduler to answer
CONNECT_TIMEOUT_S = 30


def scheduler_address(option: str | None) -> str | None:
    """The scheduler to use: the option, else ``DASK_SCHEDULER_ADDRESS``, else None (a local cluster)."""
    return option or os.environ.get("DASK_SCHEDULER_ADDRESS") or None


def limit_blas_threads() -> None:
    """One BLAS thread (and one polars thread) in this process: :data:`WORKER_ENV`. The local
    cluster's workers start with the environment set (effective before numpy loads its BLAS); a
    worker started by hand gets the variables here, for the libraries it has not loaded yet (start
    ``dask worker`` with them set to be sure)."""
    for name, value in WORKER_ENV.items():
        os.environ.setdefault(name, value)


def warm_up() -> int:
    """Import what a point imports (the controller, every backend and transport, the configuration
    checks, the analysis, the report): run in each worker as the pool starts, in parallel, so that
    no point pays a worker's first imports. Returns the pid."""
    limit_blas_threads()
    import teleop.analysis  # noqa: F401 - imported for its side effect: loaded once, here
    import teleop.cli  # noqa: F401
    import teleop.paper  # noqa: F401 - the report's table
    import teleop.service  # noqa: F401
    import teleop.stability  # noqa: F401 - the configuration's checks
    import teleop.sweep.point  # noqa: F401
    from drivers.registry import available_backends
    from drivers.transport import transport_classes

    for spec in available_backends().values():
        spec.load()
    transport_classes()
    return os.getpid()


class SchedulerError(Exception):
    """The scheduler named (``--scheduler`` or ``DASK_SCHEDULER_ADDRESS``) is not one: malformed, or
    nothing answers there. The message names where the address came from."""


class Pool:
    """A Dask client, with a local cluster of its own unless ``scheduler`` names one (a context manager)."""

    def __init__(self, *, max_workers: int | None = None, scheduler: str | None = None) -> None:
        self.workers = max(1, max_workers if max_workers is not None else (os.cpu_count() or 1))
        self.address = scheduler_address(scheduler)
        self.address_source = "--scheduler" if scheduler else "DASK_SCHEDULER_ADDRESS"
        self.cluster: LocalCluster | None = None
        self.client: Client | None = None

    def __enter__(self) -> Pool:
        try:
            if self.address is not None:
                try:
                    self.client = Client(self.address, timeout=CONNECT_TIMEOUT_S)
                except (ValueError, OSError, TimeoutError) as exc:
                    raise SchedulerError(
                        f"{self.address_source} {self.address!r}: no Dask scheduler there ({exc}); give a running "
                        "one's address (tcp://HOST:PORT, from `dask scheduler`), or none for a local cluster") from None
            else:
                with dask.config.set(LOCAL_CLUSTER_CONFIG):
                    self.cluster = LocalCluster(
                        n_workers=self.workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                        # its HTTP endpoints (health, metrics; the dashboard if bokeh is installed) on a
                        # free loopback port: a fixed one would collide with a second sweep's
                        dashboard_address="127.0.0.1:0", worker_dashboard_address=None,
                        silence_logs=logging.CRITICAL, env=dict(WORKER_ENV))
                self.client = Client(self.cluster)
            self.client.run(warm_up)
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None
        if self.cluster is not None:
            self.cluster.close()
            self.cluster = None

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        assert self.client is not None, "submit inside `with Pool(...)`"
        return self.client.submit(fn, *args, pure=False)

    def describe(self) -> str:
        """Where the work runs, for the user."""
        if self.address is not None:
            assert self.client is not None
            n = len(self.client.nthreads())
            return f"scheduler {self.address} ({n} workers)"
        return f"local cluster of {self.workers} worker process{'es' if self.workers != 1 else ''} on 127.0.0.1"
