"""One point of a sweep, run in a worker as ``teleop run`` runs it (``teleop.cli.execute_run``).

The worker gets the point's resolved configuration mapping, not a file: a worker on another machine
needs none of the client's files. The run's record goes to a scratch directory, deleted after, and
its telemetry is kept in memory (``teleop.telemetry.MemoryTelemetryWriter``), from which its
metrics are computed as ``teleop run`` computes them from its file, to the last bit, without
formatting a CSV and parsing it back: a sweep keeps one row per point, not gigabytes. With
``--keep-telemetry`` the run's directory, telemetry file included, is kept under ``DIR/telemetry/``.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

from teleop.sweep.engine import limit_blas_threads

OK, REFUSED, FAILED, SAFETY = "ok", "refused", "failed", "safety"
STATUSES = (OK, REFUSED, FAILED, SAFETY)
#: metrics.json's wall time of the loop, renamed: the row's ``wall_s`` is the whole point's
LOOP_WALL = "loop_wall_s"


def numeric_metrics(metrics: dict[str, Any]) -> dict[str, float | int | None]:
    """Every metric that is a number (not a flag, a name, a list), as metrics.json has it: a
    non-finite one (NaN: no contact, no HFCS) is null there, and here."""
    import numpy as np

    from teleop.analysis import metrics_to_json

    as_json = metrics_to_json(metrics)
    out: dict[str, float | int | None] = {}
    for key, value in metrics.items():
        if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_)):
            out[LOOP_WALL if key == "wall_s" else key] = as_json[key]
    return out


def run_point(raw: dict[str, Any], point_id: str, telemetry_dir: str | None) -> dict[str, Any]:
    """Run one point; its row: ``status``, ``exit_code``, ``message``, the numeric metrics, ``wall_s``.

    ``telemetry_dir``: where to keep the run's directory (None: a scratch directory, deleted).
    Nothing raises out of here but what stops the worker itself: every outcome is a row.
    """
    from teleop.cli import EXIT_INVALID_CONFIG, EXIT_OK, EXIT_RUNTIME, EXIT_SAFETY_FAULT, execute_run
    from teleop.config import ConfigError, load_config
    from teleop.sweep.spec import point_identity

    limit_blas_threads()
    start = time.perf_counter()
    row: dict[str, Any] = {"point_id": point_id, "worker_pid": os.getpid()}
    scratch = telemetry_dir is None
    out = Path(tempfile.mkdtemp(prefix="teleop-sweep-")) if scratch else Path(telemetry_dir or "")
    captured = io.StringIO()
    try:
        with contextlib.redirect_stdout(captured), contextlib.redirect_stderr(captured):
            loaded = load_config(raw)
            identity = point_identity(loaded, loaded.run.seed)
            if identity != point_id:  # a worker whose code resolves the configuration otherwise
                raise RuntimeError(f"the worker resolves this point to {identity}, the client to {point_id}: "
                                   "run the same version of the project on every machine")
            if not scratch:
                shutil.rmtree(out, ignore_errors=True)  # a rerun of a point stopped part way
            out.mkdir(parents=True, exist_ok=True)
            outcome = execute_run(loaded, out, f"sweep point {point_id}", progress=False, plots=False,
                                  keep_telemetry=not scratch)
        code, message = outcome.exit_code, outcome.message
        row.update(numeric_metrics(outcome.metrics or {}))
    except ConfigError as exc:  # refused at the run's start (a realtime option), not by the sweep's checks
        code, message = EXIT_INVALID_CONFIG, "; ".join(str(issue) for issue in exc.issues)
    except Exception as exc:  # noqa: BLE001 - a point that fails is a row, the sweep goes on
        code, message = EXIT_RUNTIME, f"{type(exc).__name__}: {exc}"
    finally:
        if scratch:
            shutil.rmtree(out, ignore_errors=True)
    status = {EXIT_OK: OK, EXIT_SAFETY_FAULT: SAFETY, EXIT_INVALID_CONFIG: REFUSED}.get(code, FAILED)
    row.update(status=status, exit_code=code, message=message, wall_s=time.perf_counter() - start)
    return row


def failed_row(point_id: str, error: BaseException) -> dict[str, Any]:
    """The row of a point whose task itself failed (its workers killed more than Dask allows)."""
    return {"point_id": point_id, "status": FAILED, "exit_code": 1, "message": f"{type(error).__name__}: {error}",
            "wall_s": math.nan}
