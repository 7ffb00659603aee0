"""The whole sweep: validate every point, skip those already in the table, run the others on the
engine, append each row as it finishes, then draw the maps and write ``sweep.md``."""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from teleop.results import ResultsError
from teleop.sweep import engine, maps
from teleop.sweep.point import FAILED, OK, REFUSED, SAFETY, failed_row, run_point
from teleop.sweep.spec import Point, Sweep, load_sweep, plan_points
from teleop.sweep.table import TABLE, ResultsTable

#: called with the counts of the points run so far (done, and each status) and how many there are to run
Progress = Callable[[dict[str, int], int], None]


@dataclass(frozen=True)
class SweepSummary:
    sweep: Sweep
    out: Path
    #: points (and seeds) in the design, already in the table before this run, run now
    planned: int
    skipped: int
    ran: int
    #: statuses of this design's rows, in the table after the run
    counts: dict[str, int]
    images: tuple[Path, ...]


def prepare_sweep_dir(out: Path) -> None:
    """A new or empty directory, or one holding a sweep's results (resumed); anything else is refused."""
    if out.exists() and not out.is_dir():
        raise ResultsError(f"--out {out}: is a file, not a directory")
    if out.is_dir() and any(out.iterdir()) and not (out / TABLE).exists():
        raise ResultsError(f"--out {out}: holds files and no {TABLE}: it is not a sweep's directory; give another "
                           "with --out")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ResultsError(f"--out {out}: cannot write there: {exc.strerror or exc}") from None


def _row(point: Point, sweep: Sweep, result: dict[str, Any]) -> dict[str, Any]:
    return {**{name: point.values[name] for name in sweep.parameters}, "seed": point.seed, **point.analytic, **result}


def run_sweep(sweep_path: Path, out: Path, *, workers: int | None = None, scheduler: str | None = None,
              keep_telemetry: bool = False, progress: Progress | None = None, maps_too: bool = True,
              run_points: bool = True, announce: Callable[[str], None] | None = None) -> SweepSummary:
    """Run the sweep ``sweep_path`` into ``out`` (resuming it); ``ConfigError`` before anything runs
    if the sweep is invalid, ``ResultsError`` if ``out`` is not a sweep's directory.
    ``run_points=False``: run nothing, draw the maps of the rows already in the table."""
    sweep = load_sweep(sweep_path)
    points = plan_points(sweep)
    prepare_sweep_dir(out)
    table = ResultsTable(out)
    done = table.point_ids
    todo = [p for p in points if p.point_id not in done] if run_points else []
    refused = [p for p in todo if p.refused is not None]
    table.append([_row(p, sweep, {"point_id": p.point_id, "status": REFUSED, "exit_code": 2, "message": p.refused,
                                  "wall_s": 0.0}) for p in refused])  # recorded, and cost no simulation
    runnable = [p for p in todo if p.refused is None]
    counts = {"done": 0, OK: 0, REFUSED: len(refused), FAILED: 0, SAFETY: 0}
    if progress is not None:
        progress(counts, len(runnable))
    if runnable:
        with engine.Pool(max_workers=workers, scheduler=scheduler) as pool:
            if announce is not None:
                announce(f"{sweep.path}: {len(runnable)} runs on the {pool.describe()} "
                         f"({len(points) - len(todo)} already in {out / TABLE}, {len(refused)} refused)")
            futures = {pool.submit(run_point, p.raw, p.point_id,
                                   str((out / "telemetry" / p.point_id).resolve()) if keep_telemetry else None): p
                       for p in runnable}
            for future in engine.as_completed(futures):
                point = futures[future]
                try:
                    result = future.result()
                except Exception as exc:  # noqa: BLE001 - the task itself failed (KilledWorker): a row, go on
                    result = failed_row(point.point_id, exc)
                finally:
                    future.release()
                table.append([_row(point, sweep, result)])
                counts["done"] += 1
                counts[result["status"]] += 1
                if progress is not None:
                    progress(counts, len(runnable))
    ids = {p.point_id for p in points}
    frame = table.frame.filter(table.frame["point_id"].is_in(list(ids)))
    images: tuple[Path, ...] = ()
    if maps_too and frame.height:
        images = tuple(maps.write_maps(frame, sweep.parameters, sweep.spec.maps, out, _boundary_config(points)))
        (out / "sweep.md").write_text(maps.markdown(frame, sweep.parameters, sweep.spec.maps,
                                                    title=f"Sweep {sweep.path.name} (base {sweep.base.name})",
                                                    bands=dict(sweep.spec.bands), images=images))
    statuses = frame["status"].to_list() if frame.height else []
    in_table = sum(1 for p in points if p.point_id in done)
    return SweepSummary(sweep, out, len(points), in_table, len(runnable),
                        {s: statuses.count(s) for s in (OK, REFUSED, FAILED, SAFETY)}, images)


def _boundary_config(points: list[Point]) -> dict[str, Any] | None:
    """A point's configuration to vary for the analytic boundary, if the points have a pole radius."""
    with_radius = [p for p in points if maps.RADIUS in p.analytic]
    return with_radius[0].raw if with_radius else None


def print_progress_bar(total_label: str) -> tuple[Progress, Callable[[], None]]:
    """A progress bar on stderr: runs done of those to run, refused, failed, safety, and an ETA."""
    from tqdm import tqdm

    bar: Any = None

    def update(counts: dict[str, int], total: int) -> None:
        nonlocal bar
        if bar is None:
            bar = tqdm(total=total, desc=total_label, unit="run", file=sys.stderr, leave=True,
                       bar_format="{desc}: {n}/{total} |{bar}| {postfix} {elapsed} elapsed, ETA {remaining}")
        bar.set_postfix_str(f"ok {counts[OK]}, refused {counts[REFUSED]}, failed {counts[FAILED]}, "
                            f"safety {counts[SAFETY]}", refresh=False)
        bar.update(counts["done"] - bar.n)

    def close() -> None:
        if bar is not None:
            bar.close()

    return update, close
