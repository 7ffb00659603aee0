"""``teleop``: list backends, validate configurations, run the controller, report on a run, run a study.

Exit status: 0 success; 2 the configuration is invalid (every issue is printed with its field
path); 1 the run failed at run time; 3 the safety supervisor latched a fault (the run went on to
its end in the safe state; the fault is named on stderr and in metrics.json); 130 interrupted by
SIGINT, 143 by SIGTERM (devices are shut down and the telemetry flushed first).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import yaml

from teleop.native import stale_extensions, stale_message

EXIT_OK = 0
EXIT_RUNTIME = 1
EXIT_INVALID_CONFIG = 2
EXIT_SAFETY_FAULT = 3
EXIT_SIGNAL = {"SIGINT": 130, "SIGTERM": 143}


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    stale = stale_extensions()
    if stale:
        print(f"teleop: {stale_message(stale)}", file=sys.stderr)
        return EXIT_RUNTIME
    return int(args.handler(args))


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="teleop", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(required=True, metavar="COMMAND")

    p = sub.add_parser("devices", help="list every registered backend and the interface it implements")
    p.set_defaults(handler=cmd_devices)

    p = sub.add_parser("validate", help="check a configuration; exit 2 with every issue if it is invalid")
    p.add_argument("config", type=Path)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="PATH=VALUE")
    _backend_option(p)
    p.set_defaults(handler=cmd_validate)

    p = sub.add_parser("bus-load", help="worst-case utilization of every CAN bus of a configuration, per frame")
    p.add_argument("config", type=Path)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="PATH=VALUE")
    p.set_defaults(handler=cmd_bus_load)

    p = sub.add_parser("run", help="run the controller with the configured devices")
    p.add_argument("config", type=Path)
    p.add_argument("--out", type=Path, default=None, help="results directory (default runs/NAME)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="PATH=VALUE",
                   help="override a value, e.g. --set controller.force_scale=0.8 (repeatable)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-plots", action="store_true")
    _backend_option(p)
    p.set_defaults(handler=cmd_run)

    p = sub.add_parser("report", help="recompute the metrics and plots of a recorded run")
    p.add_argument("run_dir", type=Path)
    p.add_argument("--no-plots", action="store_true")
    p.set_defaults(handler=cmd_report)

    p = sub.add_parser("study", help="the user study: paired drawing trials with and without motion compensation")
    p.add_argument("config", type=Path)
    p.add_argument("--trials", type=int, default=None, help="trials per condition (default: the config's study.trials)")
    p.add_argument("--out", type=Path, default=None, help="results directory (default runs/NAME_study)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="PATH=VALUE")
    p.add_argument("--jobs", type=int, default=None, help="trials run at once, one process each (default: CPUs)")
    p.add_argument("--keep-telemetry", action="store_true",
                   help="keep every trial's telemetry (default: the first seed's pair only, for the figures)")
    p.add_argument("--no-progress", action="store_true")
    _backend_option(p)
    p.set_defaults(handler=cmd_study)
    return parser


def cmd_devices(args: argparse.Namespace) -> int:
    from drivers.registry import available_backends

    rows = [(name, spec.interface, spec.target, spec.origin) for name, spec in available_backends().items()]
    widths = [max(len(r[i]) for r in rows + [("backend", "interface", "class", "from")]) for i in range(4)]
    for row in [("backend", "interface", "class", "from"), *rows]:
        print("  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip())
    return EXIT_OK


def _backend_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--backend", choices=["sim"], default=None,
                        help="sim: every device on its simulated: backend, in-process, no bus (same parameters)")


def _load(config: Path, overrides: list[str], simulate: bool = False) -> Any:
    from teleop.config import ConfigError, load_config

    try:
        loaded = load_config(config, overrides, simulate=simulate)
    except ConfigError as exc:
        print(str(exc), file=sys.stderr)
        return None
    for warning in loaded.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    return loaded


def cmd_validate(args: argparse.Namespace) -> int:
    loaded = _load(args.config, args.overrides, simulate=args.backend == "sim")
    if loaded is None:
        return EXIT_INVALID_CONFIG
    run = loaded.run
    print(f"{args.config}: valid ({run.name}: {len(run.devices)} devices, {run.controller.rate_hz:g} Hz, {run.duration_s:g} s)")
    for name, load in loaded.bus_loads.items():
        print(f"  bus {name}: worst-case utilization {100 * load.utilization:.1f}%")
    return EXIT_OK


def cmd_bus_load(args: argparse.Namespace) -> int:
    """Print the tables even when the load makes the configuration invalid: they say why."""
    from teleop.config import ConfigError, load_config

    try:
        loaded = load_config(args.config, args.overrides)
        loads, problems = loaded.bus_loads, None
    except ConfigError as exc:
        loads, problems = exc.bus_loads, exc
    if problems is not None and not loads:
        print(str(problems), file=sys.stderr)
        return EXIT_INVALID_CONFIG
    if not loads:
        print(f"{args.config}: no device is on a CAN bus")
    for load in loads.values():
        print(load.table())
    if loads:
        print("(worst-case bit stuffing; drivers/can/busload.py gives the frame-length formulas)")
    if problems is not None:
        print(str(problems), file=sys.stderr)
        return EXIT_INVALID_CONFIG
    return EXIT_OK


def cmd_run(args: argparse.Namespace) -> int:
    overrides = list(args.overrides) + ([f"seed={args.seed}"] if args.seed is not None else [])
    loaded = _load(args.config, overrides, simulate=args.backend == "sim")
    if loaded is None:
        return EXIT_INVALID_CONFIG
    from teleop.service import Service

    run = loaded.run
    out = args.out if args.out is not None else Path("runs") / (run.name + ("_sim" if args.backend == "sim" else ""))
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.resolved.yaml").write_text(yaml.safe_dump(loaded.raw, sort_keys=False))
    service = Service(loaded, output_dir=out)
    progress = None if args.no_progress else _progress_bar(run.name)
    try:
        service.build()
        service.start()
        result = service.run(out / "telemetry.csv", progress)
    except Exception as exc:
        print(f"run failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_RUNTIME
    finally:
        _write_health(service, out / "health.json")
        try:
            service.shutdown()
        except Exception as exc:  # noqa: BLE001 - every step ran; report the first failure, keep the run's result
            print(f"shutdown incomplete: {type(exc).__name__}: {exc}", file=sys.stderr)
        if progress is not None:
            progress.close()  # type: ignore[attr-defined]
    _write_safety(result, loaded, out / "safety.json")
    metrics = _report(out, loaded.raw, result.wall_s, plots=not args.no_plots)
    print(f"results in {out}/ ({result.cycles} cycles, {result.sim_time_s:.1f} s simulated in {result.wall_s:.1f} s)")
    if result.stopped_by is not None:
        print(f"stopped early by {result.stopped_by}", file=sys.stderr)
        return EXIT_SIGNAL.get(result.stopped_by, EXIT_RUNTIME)
    if result.faults:
        print(f"safety fault latched ({result.safety_state}): {result.faults[0]}", file=sys.stderr)
        for fault in result.faults[1:]:
            print(f"  then: {fault}", file=sys.stderr)
        return EXIT_SAFETY_FAULT
    return EXIT_OK if metrics is not None else EXIT_RUNTIME


def _write_safety(result: Any, loaded: Any, path: Path) -> None:
    from teleop import safety

    run = loaded.run
    limit = run.safety.force_limit_n if run.safety.enabled else None
    report = safety.report(result.safety_state, result.faults, run.faults, run.controller.period_s, limit)
    path.write_text(json.dumps(report, indent=2) + "\n")


def _write_health(service: Any, path: Path) -> None:
    """Every built device's state, faults and counters (CAN frames lost, stale, rejected, ...)."""
    try:
        health = service.health()
    except Exception as exc:  # noqa: BLE001 - a failed build leaves devices half made; say so, do not mask the error
        health = {}
        print(f"health report incomplete: {type(exc).__name__}: {exc}", file=sys.stderr)
    report = {
        name: {
            "state": h.state.value,
            "faults": [{"kind": f.kind, "message": f.message, "timestamp_s": f.timestamp_s} for f in h.faults],
            "counters": dict(sorted(h.counters.items())),
        }
        for name, h in health.items()
    }
    path.write_text(json.dumps(report, indent=2) + "\n")


def cmd_report(args: argparse.Namespace) -> int:
    config_path = args.run_dir / "config.resolved.yaml"
    if not config_path.exists():
        print(f"{args.run_dir}: no config.resolved.yaml; is this a run directory?", file=sys.stderr)
        return EXIT_RUNTIME
    raw = yaml.safe_load(config_path.read_text())
    previous = args.run_dir / "metrics.json"
    wall_s = json.loads(previous.read_text()).get("wall_s") if previous.exists() else None
    return EXIT_OK if _report(args.run_dir, raw, wall_s, plots=not args.no_plots) is not None else EXIT_RUNTIME


def _report(out: Path, raw: dict[str, Any], wall_s: float | None, plots: bool) -> dict[str, Any] | None:
    from teleop import analysis, paper

    telemetry = out / "telemetry.csv"
    if not telemetry.exists():
        print(f"{out}: no telemetry.csv to report on", file=sys.stderr)
        return None
    controller = raw["controller"]
    heart = (raw.get("world") or {}).get("heart") or {}
    table = analysis.load_telemetry(telemetry)
    metrics = analysis.compute_metrics(
        table, float(controller["force_scale"]), axis=controller.get("axis", "x"),
        heart_frequency_rad_s=heart.get("frequency_rad_s"), heart_amplitude_m=heart.get("amplitude_m"), wall_s=wall_s,
    )
    safety_path = out / "safety.json"
    if safety_path.exists():  # the supervisor's record of the run (teleop run writes it)
        metrics.update(json.loads(safety_path.read_text()))
    analysis.write_metrics_json(metrics, out / "metrics.json")
    scenario = raw.get("paper_scenario")
    print(paper.comparison_table(metrics, scenario) if scenario else json.dumps(analysis.metrics_to_json(metrics), indent=2))
    if plots:
        from teleop import plots as plotting

        axis = controller.get("axis", "x")
        plotting.plot_positions(table, float(controller["force_scale"]), axis, out / "positions.png")
        plotting.plot_forces(table, float(controller["force_scale"]), axis, out / "forces.png")
    return metrics


def cmd_study(args: argparse.Namespace) -> int:
    import os

    from teleop import study
    from teleop.config import ConfigError

    loaded = _load(args.config, args.overrides, simulate=args.backend == "sim")
    if loaded is None:
        return EXIT_INVALID_CONFIG
    out = args.out if args.out is not None else Path("runs") / f"{loaded.run.name}_study"
    jobs = args.jobs if args.jobs is not None else (os.cpu_count() or 1)
    bar: Any = None

    def progress(done: int, total: int) -> None:
        nonlocal bar  # opened when the trials start: an invalid study prints only its error
        if bar is None:
            bar = _progress_bar(f"{loaded.run.name}: {total} trials")
        bar(done, total)

    try:
        result = study.run_study(args.config, args.trials, out, overrides=tuple(args.overrides),
                                 simulate=args.backend == "sim", jobs=jobs, keep_telemetry=args.keep_telemetry,
                                 progress=None if args.no_progress else progress)
    except ConfigError as exc:
        print(str(exc), file=sys.stderr)
        return EXIT_INVALID_CONFIG
    except Exception as exc:  # noqa: BLE001 - a trial failed: say so, and where the finished ones are
        print(f"study failed: {type(exc).__name__}: {exc}; the trials that finished are in {out / 'trials.jsonl'}",
              file=sys.stderr)
        return EXIT_RUNTIME
    finally:
        if bar is not None:
            bar.close()
    print(study.markdown_tables(result))
    print(f"results in {out}/ (study.json, study.md, fig10_baseline.png, fig11_compensated.png)")
    return EXIT_OK


def _progress_bar(name: str) -> Any:
    from tqdm import tqdm

    bar = tqdm(total=100, desc=name, unit="%", leave=True, bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed}<{remaining}")

    def update(done: int, total: int) -> None:
        target = int(100 * done / max(total, 1))
        if target > bar.n:
            bar.update(target - bar.n)

    update.close = bar.close  # type: ignore[attr-defined]
    return update


if __name__ == "__main__":
    sys.exit(main())
