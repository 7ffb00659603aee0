"""``teleop``: list backends, validate configurations, run the controller, report on a run, run a study.

Exit status: 0 success; 2 a user's mistake: the configuration is invalid (every issue is printed
with its field path), an option value, a results directory or file refused (named, with the
rule); 1 the run failed at run time (what it recorded is kept, ``stopped_by`` in metrics.json); 3 the safety supervisor latched a fault (the run went on to
its end in the safe state; the fault is named on stderr and in metrics.json); 130 interrupted by
SIGINT, 143 by SIGTERM (devices are shut down and the telemetry flushed first).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

import yaml

from teleop.native import stale_extensions, stale_message

EXIT_OK = 0
EXIT_RUNTIME = 1
EXIT_INVALID_CONFIG = 2  # also: a results directory or file the tools refuse, a bad option value
EXIT_SAFETY_FAULT = 3
EXIT_SIGNAL = {"SIGINT": 130, "SIGTERM": 143}


def main(argv: list[str] | None = None) -> int:
    """The CLI. A user's mistake (a configuration, an option, a results directory) is one message
    and exit 2; a failure of the tool itself one line and exit 1, its traceback only with
    ``TELEOP_DEBUG=1``: a traceback is no message for a person at a surgical robot."""
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, or a malformed option (argparse printed why: exit 2)
        return exc.code if isinstance(exc.code, int) else EXIT_INVALID_CONFIG
    stale = stale_extensions()
    if stale:
        print(f"teleop: {stale_message(stale)}", file=sys.stderr)
        return EXIT_RUNTIME
    # A run makes its objects once (the imports, the configuration, the devices) and no reference
    # cycles in its loop: the cyclic collector's passes over the growing heap while it imports and
    # builds cost 0.1 s of a run's start and find nothing to free. Paused for a run (the loop
    # pauses it anyway), restored after. Not for the longer-lived commands (a sweep, a study).
    collecting = gc.isenabled()
    if args.handler is cmd_run:
        gc.disable()
    try:
        return _handle(args)
    finally:
        if collecting:
            gc.enable()


def console_main() -> NoReturn:
    """The ``teleop`` program (and ``python -m teleop.cli``): :func:`main`, then the interpreter's
    exit, which tears down every module and collects what is left. Everything the process made
    is frozen first (``gc.freeze``): the last collections then skip it, which saves 0.1-0.3 s of
    a run's exit (numpy's, polars', pydantic's objects) and frees nothing that matters (the
    process ends; every file was closed, and objects not in cycles are freed as before)."""
    code = main()
    gc.freeze()
    sys.exit(code)


def _handle(args: argparse.Namespace) -> int:
    """Run the chosen command; its errors as the exit statuses :func:`main` documents."""
    from teleop.config import ConfigError
    from teleop.results import ResultsError

    try:
        return int(args.handler(args))
    except (ConfigError, ResultsError) as exc:
        print(str(exc), file=sys.stderr)
        return EXIT_INVALID_CONFIG
    except KeyboardInterrupt:
        print("teleop: interrupted", file=sys.stderr)
        return EXIT_SIGNAL["SIGINT"]
    except Exception as exc:
        if os.environ.get("TELEOP_DEBUG") == "1":
            raise
        print(f"teleop: internal error: {type(exc).__name__}: {exc} (TELEOP_DEBUG=1 shows where)", file=sys.stderr)
        return EXIT_RUNTIME


def _whole_number(text: str, low: int, high: int, what: str) -> int:
    """An option's whole number within ``low..high``, or argparse's error (exit 2) saying which rule."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not low <= value <= high:
        raise argparse.ArgumentTypeError(f"{value} is outside {low}..{high} ({what})")
    return value


def _non_negative_seed(text: str) -> int:
    return _whole_number(text, 0, 2**32 - 1, "the random generators' seeds")


def _live_address(text: str) -> tuple[str, int, bool]:
    """``--live [HOST:]PORT`` (teleop.live.parse_address); a bad one is argparse's exit 2 naming the option."""
    from teleop.live import parse_address

    try:
        return parse_address(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _positive_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not 0.0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r}: must be a finite number of seconds above 0")
    return value


def _positive_int(text: str) -> int:
    return _whole_number(text, 1, 2**31 - 1, "at least 1")


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    from teleop import native

    try:
        release = version("beating-heart-teleop")
    except PackageNotFoundError:
        release = "unknown (not installed)"
    return f"teleop {release}, {native.build_description()}"


class _VersionAction(argparse.Action):
    """--version, worked out only when asked: telling the build imports every compiled module."""

    def __init__(self, option_strings: list[str], dest: str, help: str | None = None) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, help=help)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: object,
                 option_string: str | None = None) -> None:
        print(_version())
        parser.exit()


def _config_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", type=Path, help="the run configuration, a YAML file (see configs/)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="PATH=VALUE",
                        help="override one value of the configuration, parsed as YAML, e.g. --set "
                             "controller.force_scale=0.8 (repeatable; a misspelt path is refused by name)")


def _force_option(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument("--force", action="store_true",
                        help=f"replace the previous {what} in the results directory (its files are deleted "
                             f"first); without it a directory that holds results is refused")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="teleop", description="List backends, validate configurations, run the controller, report on a run, "
                                   "run the user study.")
    parser.add_argument("--version", action=_VersionAction,
                        help="print the version and which build (compiled or interpreted) is installed")
    sub = parser.add_subparsers(required=True, metavar="COMMAND")

    p = sub.add_parser("devices", help="list every registered backend and the interface it implements",
                       description="List every registered backend and the interface it implements.")
    p.set_defaults(handler=cmd_devices)

    p = sub.add_parser("validate", help="check a configuration; exit 2 with every issue if it is invalid",
                       description="Check a configuration without running it (no hardware is opened); exit 2 "
                                   "with every issue, each naming its field and the rule, if it is invalid.")
    _config_argument(p)
    _backend_option(p)
    p.set_defaults(handler=cmd_validate)

    p = sub.add_parser("bus-load", help="worst-case utilization of every CAN bus of a configuration, per frame",
                       description="Worst-case utilization of every CAN bus of a configuration, per frame.")
    _config_argument(p)
    p.set_defaults(handler=cmd_bus_load)

    p = sub.add_parser("probe", help="bring one device up on its own and print its readings",
                       description="Bring one device of a configuration up on its own (configure, activate), "
                                   "print its readings in SI units, and take it down: a robot's positions and "
                                   "velocities per axis (it is commanded zero effort), a sensor's fx fy fz tx ty "
                                   "tz in N and N m, a tracker's positions. A hardware device is opened alone; "
                                   "a simulated one runs in its simulated world.")
    _config_argument(p)
    p.add_argument("device", help="the device, by its name under devices:")
    p.add_argument("--samples", type=_positive_int, default=10, help="readings to take, at the control rate (default 10)")
    p.add_argument("--json", action="store_true", help="one JSON object per reading, per line (t_s and the values)")
    _backend_option(p)
    p.set_defaults(handler=cmd_probe)

    p = sub.add_parser("dbc", help="write the DBC of each CAN bus of a configuration: every frame at its on-bus id",
                       description="Write the network's own DBC of each CAN bus of a configuration, so that cantools, "
                                   "SavvyCAN or CANalyzer decode a recording of that bus: every frame at its on-bus id "
                                   "(base id + node id), named FRAME__DEVICE, the controller and each device a node.")
    _config_argument(p)
    p.add_argument("--out", type=Path, default=None,
                   help="the .dbc file to write (default: the configuration's name with .dbc, in the current "
                        "directory); with several buses and no --bus, one file per bus: STEM_BUS.dbc")
    p.add_argument("--bus", default=None,
                   help="write only this bus's DBC: a name under buses:, or DEVICE.bus for a device's own bus")
    p.add_argument("--force", action="store_true", help="replace an existing DBC file; without it one is refused")
    p.set_defaults(handler=cmd_dbc)

    p = sub.add_parser("run", help="run the controller with the configured devices",
                       description="Run the controller with the configured devices; write telemetry, metrics "
                                   "and plots to the results directory.")
    _config_argument(p)
    p.add_argument("--out", type=Path, default=None,
                   help="results directory (default runs/NAME, runs/NAME_sim with --backend sim); it must be "
                        "empty or new, unless --force")
    _force_option(p, "run")
    p.add_argument("--seed", type=_non_negative_seed, default=None,
                   help="the random generators' seed, 0..4294967295 (default: the configuration's seed)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-plots", action="store_true", help="do not write positions.png and forces.png")
    p.add_argument("--live", type=_live_address, default=None, metavar="[HOST:]PORT",
                   help="serve the run live over the Foxglove WebSocket protocol (data only, no commands) on "
                        "HOST (default 127.0.0.1; another host serves the data to the network) and PORT (0: a "
                        "free one); the ws:// URL is printed on stderr")
    _backend_option(p)
    p.set_defaults(handler=cmd_run)

    p = sub.add_parser("rig", help="run the simulated side of a configuration in this process, for a host on its "
                                   "remote buses", description=(
        "Run the simulated side of a configuration (its world, and each bus device's simulated: device behind its "
        "firmware node) in this process on the wall clock, serving every bus with interface: remote at its "
        "channel's address (loopback unless configured otherwise, with mutual TLS), for `teleop run CONFIG` in "
        "another process. Ends on SIGINT or SIGTERM, or when the host has gone, and says how many frames it "
        "exchanged."))
    _config_argument(p)
    p.add_argument("--host-timeout", type=_positive_seconds, default=2.0, metavar="S",
                   help="end when no frame has come from the host for S seconds, once it has started (default 2)")
    p.add_argument("--wait-for-host", type=_positive_seconds, default=None, metavar="S",
                   help="end if no host has come within S seconds (default: wait until stopped)")
    p.set_defaults(handler=cmd_rig)

    p = sub.add_parser("report", help="recompute the metrics and plots of a recorded run",
                       description="Recompute the metrics and plots of a recorded run, in place, or into --out. "
                                   "A truncated recording is refused in place (its fragment's metrics would "
                                   "replace the run's), and reported into --out.")
    p.add_argument("run_dir", type=Path, help="a run's results directory (it holds config.resolved.yaml)")
    p.add_argument("--out", type=Path, default=None,
                   help="write metrics.json and the plots here instead of into the run's directory")
    _force_option(p, "report")
    p.add_argument("--no-plots", action="store_true", help="do not write positions.png and forces.png")
    p.set_defaults(handler=cmd_report)

    p = sub.add_parser("study", help="the user study: paired drawing trials with and without motion compensation",
                       description="The user study (Sec. 5.2): paired drawing trials with and without motion "
                                   "compensation; Tables 6 and 7 and Figs. 10 and 11.")
    _config_argument(p)
    p.add_argument("--trials", type=_positive_int, default=None,
                   help="trials per condition, at least 2 (default: the configuration's study.trials)")
    p.add_argument("--out", type=Path, default=None,
                   help="results directory (default runs/NAME_study); it must be empty or new, unless --force")
    _force_option(p, "study")
    _engine_options(p, "trials", extra_flags=("--jobs",))
    p.add_argument("--keep-telemetry", action="store_true",
                   help="keep every trial's telemetry (default: the first seed's pair only, for the figures)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _backend_option(p)
    p.set_defaults(handler=cmd_study)

    p = sub.add_parser("sweep", help="run a design of points (grid or random) over seeds, on Dask; maps of the metrics",
                       description="Run every point of a sweep file (a base configuration, fixed overrides, a grid "
                                   "or random design of dotted paths, seeds) on a Dask local cluster or scheduler; "
                                   "DIR/results.parquet gets one row per point and seed as each finishes (a rerun "
                                   "runs only the points not yet in it), then the maps and DIR/sweep.md.")
    p.add_argument("sweep", type=Path, help="the sweep file, a YAML file (see sweeps/)")
    p.add_argument("--out", type=Path, default=None,
                   help="results directory (default runs/NAME_sweep, NAME the sweep file's); new, empty, or a "
                        "previous run of a sweep, which is resumed")
    _engine_options(p, "points")
    p.add_argument("--keep-telemetry", action="store_true",
                   help="keep every point's run directory (telemetry, metrics) under DIR/telemetry/ (default: "
                        "each is deleted once its metrics are in the table)")
    p.add_argument("--no-maps", action="store_true", help="do not draw the maps and sweep.md")
    p.add_argument("--maps-only", action="store_true",
                   help="run nothing: draw the maps and sweep.md of the rows already in DIR/results.parquet")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(handler=cmd_sweep)

    p = sub.add_parser("tune", help="PID gains for a control rate from the robots' models; --write a configuration "
                                    "that extends CONFIG with them",
                       description="Choose PID gains for a control rate from each robot's nominal transfer "
                                   "function (discrete closed loop: pole radius, gain and phase margins; the "
                                   "tightest tracking they allow), check the slave's contact loop, propose the "
                                   "lightest contact model it needs, and print why (teleop/tune.py). Exit 2 for a "
                                   "rate that no gains serve.")
    p.add_argument("config", type=Path, help="the run configuration, a YAML file (see configs/)")
    p.add_argument("--rate", type=_rate_hz, required=True, metavar="HZ", help="the control rate to tune for, in Hz")
    p.add_argument("--write", type=Path, default=None, metavar="NEW.yaml",
                   help="write a configuration that extends CONFIG with the rate and the gains (never over an "
                        "existing file, unless --force)")
    p.add_argument("--force", action="store_true", help="replace an existing --write file")
    _backend_option(p)
    p.set_defaults(handler=cmd_tune)
    return parser


def _engine_options(parser: argparse.ArgumentParser, what: str, extra_flags: tuple[str, ...] = ()) -> None:
    parser.add_argument("--workers", *extra_flags, dest="workers", type=_positive_int, default=None,
                        help=f"{what} run at once on the local Dask cluster, one worker process each (default: one "
                             "per CPU); ignored with a scheduler")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="a running Dask scheduler (tcp://HOST:PORT, started with `dask scheduler`) to submit "
                             f"the {what} to, instead of a local cluster (default: DASK_SCHEDULER_ADDRESS if set)")


def _rate_hz(text: str) -> float:
    """--rate: a number of Hz within the control rates a loop can run, or argparse's error (exit 2)."""
    from teleop.config.checks import CONTROL_RATE_RANGE_HZ

    low, high = CONTROL_RATE_RANGE_HZ
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number (a control rate in Hz)") from None
    if not low <= value <= high:  # NaN fails too
        raise argparse.ArgumentTypeError(f"{text} Hz is outside {low:g}..{high:g} Hz (the control rates a loop can run)")
    return value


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
    """The validated configuration (a ``ConfigError`` goes to ``main``: exit 2); its warnings printed."""
    from teleop.config import load_config

    loaded = load_config(config, overrides, simulate=simulate)
    for warning in loaded.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    return loaded


def cmd_validate(args: argparse.Namespace) -> int:
    from teleop.service import Service

    loaded = _load(args.config, args.overrides, simulate=args.backend == "sim")
    # The backends' constructors are the last judges of their sections; no bus but the in-process
    # virtual ones is opened, so a hardware configuration validates without its hardware.
    service = Service(loaded, source=str(args.config))
    try:
        service.build(open_buses=False)
    finally:
        service.shutdown()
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
        raise problems
    if not loads:
        print(f"{args.config}: no device is on a CAN bus")
    for load in loads.values():
        print(load.table())
    if loads:
        print("(worst-case bit stuffing; drivers/can/busload.py gives the frame-length formulas)")
    if problems is not None:
        raise problems
    return EXIT_OK


def cmd_probe(args: argparse.Namespace) -> int:
    from teleop.probe import format_table, probe

    loaded = _load(args.config, args.overrides, simulate=args.backend == "sim")
    readings = []
    for reading in probe(loaded, args.device, args.samples, str(args.config)):
        if args.json:
            print(reading.as_json(), flush=True)
        readings.append(reading)
    if not args.json:
        print(format_table(args.device, readings))
    return EXIT_OK


def cmd_rig(args: argparse.Namespace) -> int:
    from teleop.rig import run_rig

    def say(line: str) -> None:
        print(line, flush=True)

    result = run_rig(args.config, args.overrides, host_timeout_s=args.host_timeout,
                     wait_for_host_s=args.wait_for_host, say=say)
    return EXIT_SIGNAL.get(result.stopped_by, EXIT_OK)


def cmd_dbc(args: argparse.Namespace) -> int:
    """One DBC per CAN bus (drivers/can/network_dbc.py), all checked before any is written; an
    existing file is refused without --force."""
    from drivers.can import network_dbc
    from teleop.results import ResultsError

    loaded = _load(args.config, args.overrides)
    on_bus = network_dbc.devices_by_bus(loaded.devices, loaded.run.buses)
    if not on_bus:
        print(f"{args.config}: no device is on a CAN bus: there is no network to write a DBC of", file=sys.stderr)
        return EXIT_INVALID_CONFIG
    if args.bus is not None:
        if args.bus not in on_bus:
            print(f"--bus {args.bus}: no device of {args.config} is on it (its CAN buses: {', '.join(on_bus)})",
                  file=sys.stderr)
            return EXIT_INVALID_CONFIG
        on_bus = {args.bus: on_bus[args.bus]}
    option = _out_option(args)
    out = args.out if args.out is not None else Path(args.config.stem + network_dbc.DBC_SUFFIX)
    if out.suffix.lower() != network_dbc.DBC_SUFFIX:
        raise ResultsError(f"{option} {out}: a DBC file must end in {network_dbc.DBC_SUFFIX} (tools pick the format by it)")
    try:
        databases = {name: network_dbc.network_database(devices, bus, loaded.run.controller.rate_hz, bus_name=name)
                     for name, (bus, devices) in on_bus.items()}
    except ValueError as exc:  # two device names that make one DBC node name
        print(f"{args.config}: {exc}", file=sys.stderr)
        return EXIT_INVALID_CONFIG
    targets = network_dbc.dbc_paths(out, databases)
    existing = [path for path in targets.values() if path.exists()]
    if existing and not args.force:
        raise ResultsError(f"{option} {existing[0]}: already exists; teleop dbc never overwrites a file: pass --force "
                           "to replace it, or give another file with --out")
    for name, path in targets.items():
        database = databases[name]
        try:
            network_dbc.write_dbc(path, database, overwrite=args.force)
        except OSError as exc:
            raise ResultsError(f"{option} {path}: cannot write there: {exc.strerror or exc}") from None
        nodes = [node.name for node in database.nodes]
        print(f"wrote {path}: bus {name}, {len(database.messages)} messages, {len(nodes)} nodes ({', '.join(nodes)})")
        for message in database.messages:
            print(f"  0x{message.frame_id:03X}  {message.name:<40} from {', '.join(message.senders)}")
    return EXIT_OK


def cmd_run(args: argparse.Namespace) -> int:
    from teleop import results

    overrides = list(args.overrides) + ([f"seed={args.seed}"] if args.seed is not None else [])
    loaded = _load(args.config, overrides, simulate=args.backend == "sim")
    run = loaded.run
    out = args.out if args.out is not None else Path("runs") / (run.name + ("_sim" if args.backend == "sim" else ""))
    results.prepare_output_dir(out, option=_out_option(args), force=args.force, marker=results.RUN_MARKER, what="run")
    return execute_run(loaded, out, str(args.config), progress=not args.no_progress, plots=not args.no_plots,
                       live=args.live).exit_code


@dataclass(frozen=True)
class RunOutcome:
    """How a run ended: its exit status, its metrics (None if none were computed), and why it did
    not end well ('' when it did): the failure, what stopped it, or the first safety fault."""

    exit_code: int
    metrics: dict[str, Any] | None
    message: str = ""


def execute_run(loaded: Any, out: Path, source: str, *, progress: bool = True, plots: bool = True,
                live: tuple[str, int, bool] | None = None, keep_telemetry: bool = True) -> RunOutcome:
    """Run a validated configuration into the prepared directory ``out``, as ``teleop run`` does
    (a sweep's points run through this too, so that their metrics are a plain run's); ``live``:
    the live view's address (``--live``), None for none. ``keep_telemetry=False`` (a sweep's
    point): the telemetry is kept in memory for the metrics, not written to ``out``, if it fits in
    :data:`MEMORY_TELEMETRY_BYTES` (the same metrics, to the last bit, without a file to format
    and parse again); a longer run's goes to its file, as with ``True``."""
    from teleop import results
    from teleop.service import Service

    run = loaded.run
    service = Service(loaded, output_dir=out, source=source)
    try:
        service.build()
        memory = None if keep_telemetry else _memory_telemetry(service, out)
        if memory is None:
            _check_telemetry_space(service, out)
        service.telemetry_sink = memory
        recorded = _recorded_metrics(service) if memory is None else None
        service.telemetry_observer = recorded.add_rows if recorded is not None else None
    except RuntimeError as exc:  # a bus that will not open: the hardware, not the configuration
        service.shutdown()
        print(f"run failed: {exc}", file=sys.stderr)
        return RunOutcome(EXIT_RUNTIME, None, f"run failed: {exc}")
    except BaseException:
        service.shutdown()
        raise
    # written first: it marks the directory as a run's (``--force`` replaces only such a directory)
    (out / results.RUN_MARKER).write_text(yaml.safe_dump(loaded.raw, sort_keys=False))
    _warn_if_fallback_build()
    telemetry_path = out / f"telemetry.{run.telemetry.format}"
    try:
        live_server = _start_live(live, service) if live is not None else None
    except BaseException:
        service.shutdown()
        raise
    bar = _progress_bar(run.name) if progress else None
    failure: str | None = None
    from teleop.config import ConfigError

    try:
        service.start()
        service.run(telemetry_path, bar, live_server.publisher if live_server is not None else None)
    except ConfigError:  # a realtime option refused at the run's start: exit 2, nothing ran
        raise
    except Exception as exc:  # noqa: BLE001 - the run's record is still written below; nothing recorded is lost
        failure = f"{type(exc).__name__}: {exc}"
        print(f"run failed: {failure}", file=sys.stderr)
    finally:
        _write_health(service, out / "health.json")
        try:
            service.shutdown()
        except Exception as exc:  # noqa: BLE001 - every step ran; report the first failure, keep the run's result
            print(f"shutdown incomplete: {type(exc).__name__}: {exc}", file=sys.stderr)
        if bar is not None:
            bar.close()  # type: ignore[attr-defined]
        live_record = _stop_live(live_server)
    result = service.result
    if result is None:  # start() failed: no cycle ran, nothing was recorded
        return RunOutcome(EXIT_RUNTIME, None, f"run failed: {failure}")
    _write_safety(result, loaded, out / "safety.json")
    # what only the run itself knows, kept beside its telemetry for `teleop report`
    record = {"stopped_by": failure if failure is not None else result.stopped_by,
              "telemetry_rows": result.telemetry_rows, "wall_s": result.wall_s,
              **result.wall_clock_metrics(run.controller.period_s), **live_record}
    (out / "run.json").write_text(json.dumps(record, indent=2) + "\n")
    if recorded is not None and not recorded.complete(result.telemetry_rows):
        recorded = None  # not every row written reached it: the metrics are read from the file
    metrics = _report(out, telemetry_path, loaded, record, plots=plots, memory=memory, recorded=recorded)
    print(f"results in {out}/ ({result.cycles} cycles, {result.sim_time_s:.1f} s simulated in {result.wall_s:.1f} s)")
    if failure is not None:
        return RunOutcome(EXIT_RUNTIME, metrics, f"run failed: {failure}")
    if result.stopped_by is not None:
        print(f"stopped early by {result.stopped_by}", file=sys.stderr)
        return RunOutcome(EXIT_SIGNAL.get(result.stopped_by, EXIT_RUNTIME), metrics, f"stopped early by {result.stopped_by}")
    if result.faults:
        print(f"safety fault latched ({result.safety_state}): {result.faults[0]}", file=sys.stderr)
        for fault in result.faults[1:]:
            print(f"  then: {fault}", file=sys.stderr)
        return RunOutcome(EXIT_SAFETY_FAULT, metrics, f"safety fault latched ({result.safety_state}): {result.faults[0]}")
    if metrics is None:
        return RunOutcome(EXIT_RUNTIME, None, "no metrics: the run recorded no telemetry")
    return RunOutcome(EXIT_OK, metrics)


def _start_live(address: tuple[str, int, bool], service: Any) -> Any:
    """The live view's server (teleop.live), before the devices start, so that a viewer can connect
    and subscribe before the first cycle; its URL on stderr."""
    from teleop.live import serve_run
    from teleop.results import ResultsError

    host, port, exposed = address
    if exposed:
        print(f"warning: --live {host}:{port} serves the run's data to the network (every host that reaches "
              "this one can watch; it never takes commands)", file=sys.stderr)
    try:
        live = serve_run(host, port, service)
    except RuntimeError as exc:  # the SDK's error: the port is taken, the host is not this machine's
        raise ResultsError(f"--live {host}:{port}: cannot serve there: {exc}") from None
    print(f"live: {live.url} (Foxglove: Open connection; layout docs/foxglove/teleop_layout.json)",
          file=sys.stderr, flush=True)
    return live


def _stop_live(live: Any) -> dict[str, int]:
    """Stop the live view; what it sent and dropped, for run.json."""
    if live is None:
        return {}
    try:
        live.close()
    except RuntimeError as exc:
        print(f"live view: {exc}", file=sys.stderr)
    publisher = live.publisher
    return {"live_rows_published": publisher.published, "live_rows_dropped": publisher.dropped,
            "live_rows_throttled": publisher.throttled}


def _out_option(args: argparse.Namespace) -> str:
    """How a refusal names the results directory: the user's --out, or the one chosen for them."""
    return "--out" if args.out is not None else "the default --out"


#: the most telemetry a run keeps in memory rather than in a file when it is not kept
#: (``execute_run(keep_telemetry=False)``, a sweep's point): 8 bytes a value, 80 MB for the 40 s of
#: configs/sim_mva.yaml, per worker
MEMORY_TELEMETRY_BYTES = 1 << 29


def _expected_telemetry(service: Any) -> tuple[int, int]:
    """(rows, columns) of the telemetry the built ``service`` will record."""
    from teleop import results

    run = service.run_config
    cycles = int(round(run.duration_s * run.controller.rate_hz))
    return results.expected_rows(cycles, run.telemetry.decimation), len(service.telemetry_columns())


def _memory_telemetry(service: Any, out: Path) -> Any:
    """A ``MemoryTelemetryWriter`` for the built ``service``'s telemetry, or None if it records none
    or would need more than :data:`MEMORY_TELEMETRY_BYTES`."""
    from teleop.telemetry import MemoryTelemetryWriter

    telemetry = service.run_config.telemetry
    rows, columns = _expected_telemetry(service)
    if not telemetry.enabled or 8 * rows * columns > MEMORY_TELEMETRY_BYTES:
        return None
    return MemoryTelemetryWriter(out / f"telemetry.{telemetry.format}", service.telemetry_columns(),
                                 telemetry.block_rows)


def _recorded_metrics(service: Any) -> Any:
    """The metrics of the built ``service``'s telemetry file, taken as its writer writes the rows
    (``teleop.analysis.RecordedMetrics``), or None if it records none."""
    from teleop.analysis import RecordedMetrics

    run = service.run_config
    if not run.telemetry.enabled:
        return None
    return RecordedMetrics(service.telemetry_columns(), run.controller.force_scale, run.controller.axis,
                           **_heart_of(service.loaded))


def _check_telemetry_space(service: Any, out: Path) -> None:
    """Refuse a run whose telemetry cannot fit on the disk; announce a large one (teleop.results)."""
    from teleop import results

    run = service.run_config
    if not run.telemetry.enabled:
        return
    rows, columns = _expected_telemetry(service)
    needed = results.telemetry_bytes(rows, columns)
    warning = results.check_disk_space(out, needed, f"the telemetry of {run.duration_s:g} s at "
                                                    f"{run.controller.rate_hz:g} Hz")
    if warning is not None:
        print(f"warning: {warning}", file=sys.stderr)


def _warn_if_fallback_build() -> None:
    from teleop import native

    warning = native.fallback_warning()
    if warning:
        print(f"teleop: {warning}", file=sys.stderr)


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
    from teleop import results
    from teleop.config import load_config

    run_dir: Path = args.run_dir
    config_path = run_dir / results.RUN_MARKER
    if not config_path.is_file():
        raise results.ResultsError(f"{run_dir}: no {results.RUN_MARKER}; a run's results directory holds one")
    loaded = load_config(config_path)
    record = _read_json(run_dir / "run.json") if (run_dir / "run.json").exists() else {
        "wall_s": _read_json(run_dir / "metrics.json").get("wall_s") if (run_dir / "metrics.json").exists() else None}
    telemetry = next((path for path in (run_dir / "telemetry.csv", run_dir / "telemetry.mcap") if path.is_file()),
                     run_dir / "telemetry.csv")
    if not telemetry.is_file():
        raise results.ResultsError(f"{telemetry}: missing; there is nothing to report on (telemetry.enabled was "
                                   "false, or the run did not start)")
    expected = record.get("telemetry_rows")
    problem, whole_rows = results.check_telemetry(telemetry, expected if isinstance(expected, int) else None) if (
        telemetry.suffix == ".csv") else _check_recording(telemetry, expected)
    target = run_dir
    if args.out is not None and not results.same_path(args.out, run_dir):
        results.prepare_output_dir(args.out, option="--out", force=args.force, marker="metrics.json", what="report")
        target = args.out
    if problem is not None:
        if target == run_dir:
            raise results.ResultsError(
                f"{telemetry}: {problem}; its metrics would replace the run's own {run_dir / 'metrics.json'}: "
                "refusing. `teleop report RUN --out DIR` reports on the whole rows into DIR")
        if whole_rows == 0:
            raise results.ResultsError(f"{telemetry}: {problem}; there is no whole row to report on")
        print(f"warning: {telemetry} {problem}: reporting on its {whole_rows} whole rows", file=sys.stderr)
        record = {**record, "telemetry_rows": whole_rows}
    metrics = _report(target, telemetry, loaded, record, plots=not args.no_plots,
                      n_rows=whole_rows if problem is not None else None, safety_dir=run_dir)
    if record.get("stopped_by") is not None:
        print(f"the run was stopped early by {record['stopped_by']}", file=sys.stderr)
    return EXIT_OK if metrics is not None else EXIT_RUNTIME


def _check_recording(path: Path, expected: Any) -> tuple[str | None, int]:
    """results.check_telemetry for an MCAP recording: fewer rows than the run wrote is a problem."""
    from teleop import mcap_io

    rows = len(mcap_io.load_mcap(path)["time_s"])
    if isinstance(expected, int) and rows < expected:
        return f"holds {rows} rows of the {expected} the run wrote", rows
    return None, rows


def _read_json(path: Path) -> dict[str, Any]:
    """A JSON object a run wrote, or a ``ResultsError`` saying why it cannot be read."""
    from teleop.results import ResultsError

    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ResultsError(f"{path}: cannot be read as JSON ({exc}); restore it or move it away to report afresh") from None
    if not isinstance(data, dict):
        raise ResultsError(f"{path}: holds a JSON {type(data).__name__}, not an object")
    return data


def _report(out: Path, telemetry: Path, loaded: Any, record: dict[str, Any], plots: bool,
            n_rows: int | None = None, safety_dir: Path | None = None,
            memory: Any = None, recorded: Any = None) -> dict[str, Any] | None:
    """Metrics (and plots) of a recorded run, written to ``out``; ``record`` is the run's own
    (run.json: ``wall_s``, ``stopped_by``, ``telemetry_rows``, the wall-clock figures), joined to the
    metrics. ``memory``: the run's ``MemoryTelemetryWriter``, read instead of the file ``telemetry``;
    ``recorded``: the metrics taken as the file was written (``teleop.analysis.RecordedMetrics``,
    every row of it), finished instead of reading the file back."""
    from teleop import analysis, paper
    from teleop.service import WALL_CLOCK_METRICS

    if memory is None and not telemetry.exists():
        print(f"{telemetry.parent}: no {telemetry.name} to report on", file=sys.stderr)
        return None
    controller = loaded.run.controller
    given = dict(**_heart_of(loaded), wall_s=record.get("wall_s"))
    # In blocks, in memory that does not grow with the length of the run, and always so: `teleop
    # report` then reproduces a run's metrics to the last digit, plots or not. The blocks of the
    # telemetry kept in memory are the file's (teleop.telemetry.MemoryTelemetryWriter), and so are
    # those taken as the file was written (teleop.analysis.RecordedMetrics): the same metrics.
    metrics: dict[str, Any] = dict(
        recorded.finish(telemetry, record.get("wall_s")) if recorded is not None and n_rows is None else
        analysis.metrics_of_file(telemetry, controller.force_scale, controller.axis, n_rows=n_rows, **given)
        if memory is None else
        analysis.metrics_of_blocks(memory.columns, memory.blocks, controller.force_scale, controller.axis,
                                   n_rows=n_rows, **given))
    safety_path = (safety_dir or out) / "safety.json"
    if safety_path.exists():  # the supervisor's record of the run (teleop run writes it)
        metrics.update(_read_json(safety_path))
    metrics.update({key: record.get(key) for key in ("stopped_by", "telemetry_rows", *WALL_CLOCK_METRICS)})
    analysis.write_metrics_json(metrics, out / "metrics.json")
    scenario = loaded.run.paper_scenario
    print(paper.comparison_table(metrics, scenario) if scenario else json.dumps(analysis.metrics_to_json(metrics), indent=2))
    if plots:  # they draw the whole table
        from teleop import plots as plotting

        table = analysis.load_telemetry(telemetry, n_rows=n_rows) if memory is None else memory.table(n_rows)

        plotting.plot_positions(table, controller.force_scale, controller.axis, out / "positions.png")
        plotting.plot_forces(table, controller.force_scale, controller.axis, out / "forces.png")
    return metrics


def _heart_of(loaded: Any) -> dict[str, float | None]:
    """The simulated heart's frequency and amplitude, for the metrics (None without one)."""
    heart = getattr(loaded.world, "heart", None)
    return {"heart_frequency_rad_s": getattr(heart, "frequency_rad_s", None),
            "heart_amplitude_m": getattr(heart, "amplitude_m", None)}


def cmd_study(args: argparse.Namespace) -> int:
    from teleop import results, study

    loaded = _load(args.config, args.overrides, simulate=args.backend == "sim")
    out = args.out if args.out is not None else Path("runs") / f"{loaded.run.name}_study"
    results.prepare_output_dir(out, option=_out_option(args), force=args.force, marker="trials.jsonl", what="study")
    jobs = args.workers if args.workers is not None else (os.cpu_count() or 1)
    bar: Any = None

    def progress(done: int, total: int) -> None:
        nonlocal bar  # opened when the trials start: an invalid study prints only its error
        if bar is None:
            bar = _progress_bar(f"{loaded.run.name}: {total} trials")
        bar(done, total)

    from teleop.config import ConfigError
    from teleop.sweep.engine import SchedulerError

    try:
        result = study.run_study(args.config, args.trials, out, overrides=tuple(args.overrides),
                                 simulate=args.backend == "sim", jobs=jobs, scheduler=args.scheduler,
                                 keep_telemetry=args.keep_telemetry,
                                 progress=None if args.no_progress else progress)
    except ConfigError:
        raise
    except SchedulerError as exc:
        print(str(exc), file=sys.stderr)
        return EXIT_INVALID_CONFIG
    except Exception as exc:  # noqa: BLE001 - a trial failed: say so, and where the finished ones are
        record = out / "trials.jsonl"
        where = (f"; the trials that finished are in {record}" if record.exists() and record.stat().st_size
                 else "; no trial had finished")
        print(f"study failed: {type(exc).__name__}: {exc}{where}", file=sys.stderr)
        return EXIT_RUNTIME
    finally:
        if bar is not None:
            bar.close()
    print(study.markdown_tables(result))
    print(f"results in {out}/ (study.json, study.md, fig10_baseline.png, fig11_compensated.png)")
    return EXIT_OK


def cmd_tune(args: argparse.Namespace) -> int:
    """Gains for ``--rate`` (teleop/tune.py); the tuned configuration is validated before it is
    written, and an existing file is refused without --force."""
    from teleop import tune
    from teleop.config import ConfigError, apply_overrides, load_config
    from teleop.results import ResultsError

    target: Path | None = args.write
    if target is not None:
        if target.suffix.lower() not in (".yaml", ".yml"):
            raise ResultsError(f"--write {target}: a configuration file must end in .yaml or .yml")
        if target.exists() and target.resolve() == args.config.resolve():
            raise ResultsError(f"--write {target}: is CONFIG itself; the tuned configuration extends it: give another file")
        if target.exists() and not args.force:
            raise ResultsError(f"--write {target}: already exists; teleop tune never overwrites a file: pass --force "
                               "to replace it, or give another file")
        if not target.parent.is_dir() or not os.access(target.parent, os.W_OK):
            raise ResultsError(f"--write {target}: cannot write there: {target.parent} is not a writable directory")
    simulate = args.backend == "sim"
    loaded = _load(args.config, [], simulate=simulate)
    try:
        tuning = tune.tune(loaded, args.rate)
    except tune.TuneError as exc:
        print(f"{args.config}: {exc}", file=sys.stderr)
        return EXIT_INVALID_CONFIG
    print(tuning.report())
    try:
        load_config(apply_overrides(loaded.raw, tune.overrides(tuning.overlay())))
    except ConfigError as exc:
        print(f"{args.config}: the configuration tuned for {args.rate:g} Hz does not validate"
              f"{' (run with --backend sim)' if simulate else ''}:\n{exc}", file=sys.stderr)
        return EXIT_INVALID_CONFIG
    if target is not None:
        command = f"teleop tune {args.config} --rate {args.rate:g}{' --backend sim' if simulate else ''} --write {target}"
        try:
            with open(target, "w" if args.force else "x", encoding="utf-8") as fh:
                fh.write(tune.tuned_yaml(tuning, args.config, target, command))
        except OSError as exc:
            raise ResultsError(f"--write {target}: cannot write there: {exc.strerror or exc}") from None
        print(f"wrote {target}: extends {args.config} with controller.rate_hz {args.rate:g} and the gains above"
              + (" (valid with --backend sim: every device simulated in-process)" if simulate else ""))
    return EXIT_OK


def cmd_sweep(args: argparse.Namespace) -> int:
    """Exit 0 when every point has its row (refused, failed and safety points are results too)."""
    from teleop.sweep.engine import SchedulerError
    from teleop.sweep.runner import print_progress_bar, run_sweep

    out = args.out if args.out is not None else Path("runs") / f"{args.sweep.stem}_sweep"
    update, close = print_progress_bar(args.sweep.stem) if not args.no_progress else (None, lambda: None)
    try:
        summary = run_sweep(args.sweep, out, workers=args.workers, scheduler=args.scheduler,
                            keep_telemetry=args.keep_telemetry, progress=update, maps_too=not args.no_maps,
                            run_points=not args.maps_only, announce=lambda text: print(text, file=sys.stderr))
    except SchedulerError as exc:
        close()
        print(str(exc), file=sys.stderr)
        return EXIT_INVALID_CONFIG
    finally:
        close()
    counts = ", ".join(f"{n} {status}" for status, n in summary.counts.items())
    print(f"{summary.planned} runs in the design ({summary.skipped} already in the table, {summary.ran} run now): "
          f"{counts}")
    print(f"results in {out}/ (results.parquet" + (", sweep.md, " + ", ".join(p.name for p in summary.images)
                                                   if summary.images else "") + ")")
    return EXIT_OK


def _progress_bar(name: str) -> Any:
    from tqdm import tqdm

    bar = tqdm(total=100, desc=name, unit="%", leave=True,
               bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed} elapsed, ETA {remaining}")

    def update(done: int, total: int) -> None:
        target = int(100 * done / max(total, 1))
        if target > bar.n:
            bar.update(target - bar.n)

    update.close = bar.close  # type: ignore[attr-defined]
    return update


if __name__ == "__main__":
    console_main()
