"""Wall-clock mode: how well the loop keeps its deadlines, and where the time of its slow cycles went.

    python benchmarks/bench_wallclock.py [CONFIG] [--duration S] [--no-telemetry] [--slowest N]
                                         [--live] [--rig] [--set PATH=VALUE ...]

Runs CONFIG with ``clock: wall`` (cycles paced on time.perf_counter deadlines at the configured
rate), with its telemetry written to a temporary directory (as ``teleop run`` does) unless
``--no-telemetry``, and prints:

- the machine: a bare loop that only reads the clock, for 10 s before the run and 10 s after it,
  in this process: how often it is stalled for longer than a period (what the operating system,
  or the hypervisor, takes from any process; no control loop can beat it), and the load average;
- the run: missed deadlines (cycles that started more than a period late), the lateness of cycle
  starts (p50, p99, max, fractions of the period, as metrics.json has them), the CAN frame round
  trip, the involuntary context switches of the process and the garbage collections during the run;
- a histogram of cycle durations (the work from the deadline to the end of the cycle) and of
  lateness, in fractions of the period;
- the N slowest cycles and the N latest cycle starts, part by part (``teleop.loop.PARTS``): a late
  start after a slow cycle is the loop's own; one after a short cycle and a long ``wait`` is the
  sleep's (or the machine's, if the bare loop stalls as long).

``--rig``: the configuration's simulated side runs in a process of its own, ``teleop rig CONFIG``
(started here, on the same ``--set`` overrides, and stopped by its pid), which this run drives over
its remote buses, as ``teleop run`` would: for ``configs/rig_mva.yaml``. The rig's own summary
(frames exchanged, world steps taken late or as a SYNC arrived) is printed after the run.

``--live``: with the live view served on 127.0.0.1 to one subscribed client that reads every
message (a process of its own, ``bench_lockstep.py --client``): run it with and without to compare
the missed deadlines. ``--set telemetry.format=mcap``: the telemetry as an MCAP recording.

The realtime options of the config apply (``--set realtime.scheduler=fifo --set realtime.priority=80``).
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import os
import platform
import resource
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench_lockstep import subscribed_live  # this folder: the benchmark's live client
from teleop import loop as loop_module
from teleop.cli import _progress_bar
from teleop.config import ConfigError, load_config
from teleop.loop import MARKS, PARTS
from teleop.service import Service

BARE_LOOP_S = float(os.environ.get("BENCH_BARE_LOOP_S", "10"))  # each, before and after the run
#: the histograms' bin edges, in periods
EDGES = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0, 1.5, 2.0, 3.0, 5.0, np.inf)


def machine_stalls(period_s: float, duration_s: float) -> list[float]:
    """Gaps longer than ``period_s`` that a loop doing nothing but read the clock sees."""
    gaps = []
    end = time.perf_counter() + duration_s
    last = time.perf_counter()
    while last < end:
        now = time.perf_counter()
        if now - last > period_s:
            gaps.append(now - last)
        last = now
    return gaps


def stalls_line(when: str, stalls: list[float], period_s: float, load: tuple[float, float, float]) -> str:
    """``load``: the load average when the bare loop ran."""
    over2 = sum(1 for s in stalls if s > 2 * period_s)
    return (f"bare loop reading the clock, {BARE_LOOP_S:g} s {when} the run: {len(stalls)} stalls longer than the "
            f"period ({1e3 * period_s:g} ms), {over2} longer than 2 periods, the longest "
            f"{1e3 * max(stalls, default=0.0):.1f} ms (load average {', '.join(f'{x:.2f}' for x in load)})")


def histogram(title: str, values_periods: np.ndarray) -> list[str]:
    counts, _ = np.histogram(values_periods, bins=np.array(EDGES))
    lines = [f"{title} (periods: cycles)"]
    for lo, hi, n in zip(EDGES[:-1], EDGES[1:], counts):
        if n:
            lines.append(f"  {lo:4.1f} - {hi:<4.1f} {n:8d}  {n / len(values_periods):8.3%}")
    return lines


def describe_cycle(k: int, parts_s: np.ndarray, lateness_s: float, period_s: float) -> str:
    """One cycle: its work, its lateness, its parts longer than a twentieth of a period, largest first."""
    work = parts_s[2:].sum()  # after the wait
    big = sorted(((d, name) for d, name in zip(parts_s, PARTS) if d > period_s / 20), reverse=True)
    detail = ", ".join(f"{name} {1e3 * d:.2f}" for d, name in big) or "no part over 0.05 periods"
    return f"  cycle {k:6d}: work {1e3 * work:6.2f} ms, started {lateness_s / period_s:5.2f} periods late; ms: {detail}"


def start_rig(config: str, overrides: list[str]) -> subprocess.Popen[str]:
    """``teleop rig CONFIG`` in a process of its own, once it listens (stopped by pid if it does not)."""
    rig = subprocess.Popen([sys.executable, "-m", "teleop.cli", "rig", config, "--wait-for-host", "120",
                            *[arg for o in overrides for arg in ("--set", o)]],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert rig.stdout is not None
    lines = []
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline and (line := rig.stdout.readline()):
        lines.append(line.rstrip())
        if "waiting for the host" in line:
            return rig
    rig.kill()
    raise SystemExit(f"teleop rig did not come up: {' / '.join(lines)}")


def finish_rig(rig: subprocess.Popen[str]) -> str:
    """The rig's summary line, once it has seen the host go (SIGTERM by its pid after 30 s)."""
    try:
        out, _ = rig.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        os.kill(rig.pid, signal.SIGTERM)
        out, _ = rig.communicate(timeout=10)
    return next((line for line in out.splitlines() if line.startswith("teleop rig: stopped")), f"rig: {out.strip()}")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("config", nargs="?", default="configs/vcan_mva.yaml")
    parser.add_argument("--duration", type=float, default=30.0)
    parser.add_argument("--no-telemetry", action="store_true")
    parser.add_argument("--slowest", type=int, default=20)
    parser.add_argument("--progress", action="store_true", help="with teleop run's progress bar (on stderr)")
    parser.add_argument("--live", action="store_true", help="with the live view and one subscribed client")
    parser.add_argument("--rig", action="store_true", help="drive `teleop rig CONFIG` in a process of its own")
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    args = parser.parse_args()
    loaded = load_config(args.config, [*args.overrides, "clock=wall", f"duration_s={args.duration}"])
    period = loaded.run.controller.period_s
    cycles = int(round(loaded.run.duration_s * loaded.run.controller.rate_hz))
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, {platform.python_implementation()} "
          f"{platform.python_version()}; teleop.loop {'interpreted' if loop_module.__file__.endswith('.py') else 'compiled'}")
    before, load_before = machine_stalls(period, BARE_LOOP_S), os.getloadavg()
    collections: list[float] = []  # when the cyclic garbage collector started a pass
    gc.callbacks.append(lambda phase, info: collections.append(time.perf_counter()) if phase == "start" else None)
    service = Service(loaded, source=args.config)
    service.profile = [0.0] * (MARKS * cycles)
    rig = start_rig(args.config, args.overrides) if args.rig else None
    try:
        with tempfile.TemporaryDirectory() as tmp, service, (
                subscribed_live(service) if args.live else contextlib.nullcontext()) as publisher:
            switches = resource.getrusage(resource.RUSAGE_SELF).ru_nivcsw
            progress = _progress_bar(loaded.run.name) if args.progress else None
            telemetry = Path(tmp) / f"telemetry.{loaded.run.telemetry.format}"
            result = service.run(None if args.no_telemetry else telemetry, progress, publisher)
            if progress is not None:
                progress.close()
            switches = resource.getrusage(resource.RUSAGE_SELF).ru_nivcsw - switches
    finally:  # a run that failed (a realtime option refused) still ends the rig, by its pid
        gc.callbacks.clear()
        rig_summary = finish_rig(rig) if rig is not None else None
    marks = np.array(service.profile[:MARKS * result.cycles]).reshape(result.cycles, MARKS)
    in_loop = sum(1 for t in collections if marks[0, 0] <= t <= marks[-1, -2])
    after, load_after = machine_stalls(period, BARE_LOOP_S), os.getloadavg()
    if rig_summary is not None:
        print(rig_summary)
    print(stalls_line("before", before, period, load_before))
    print(stalls_line("after", after, period, load_after))
    m = result.wall_clock_metrics(period)
    trip = (f"frame round trip p50 {1e3 * m['frame_round_trip_p50_s']:.3f} ms, p99 {1e3 * m['frame_round_trip_p99_s']:.3f} ms"
            if m["frame_round_trip_p50_s"] is not None else "no bus")
    print(f"{args.config} at {loaded.run.controller.rate_hz:g} Hz for {args.duration:g} s, telemetry "
          f"{'off' if args.no_telemetry else loaded.run.telemetry.format}{', progress bar' if args.progress else ''}"
          f"{', live view with one client' if args.live else ''}, realtime {loaded.run.realtime.model_dump()}: {result.cycles} cycles, "
          f"missed deadlines {m['missed_deadlines']:.3%}, lateness of cycle starts p50 {m['lateness_p50']:.1%}, "
          f"p99 {m['lateness_p99']:.1%}, max {m['lateness_max']:.0%} of the period; {trip}; "
          f"{switches} involuntary context switches, {in_loop} garbage collections during the loop")

    parts = np.diff(marks[:, :-1], axis=1)  # (cycles, len(PARTS))
    lateness = marks[:, -1]
    work = parts[:, 2:].sum(axis=1)
    for line in histogram("cycle durations (the work after the wait)", work / period):
        print(line)
    for line in histogram("lateness of cycle starts", lateness / period):
        print(line)
    print("mean per part (ms): " + ", ".join(f"{name} {1e3 * parts[:, i].mean():.3f}" for i, name in enumerate(PARTS)))
    over = work > period
    if over.any():  # where the time of the overrunning cycles goes, beyond the few slowest
        print(f"mean per part of the {int(over.sum())} cycles whose work exceeds the period (ms): "
              + ", ".join(f"{name} {1e3 * parts[over, i].mean():.3f}" for i, name in enumerate(PARTS)))
    print(f"the {args.slowest} slowest cycles:")
    for k in sorted(np.argsort(work)[-args.slowest:]):
        print(describe_cycle(int(k), parts[k], lateness[k], period))
    print(f"the {args.slowest} latest cycle starts, each after the cycle before it:")
    for k in sorted(np.argsort(lateness)[-args.slowest:]):
        if k > 0:
            print(describe_cycle(int(k) - 1, parts[k - 1], lateness[k - 1], period))
        print(describe_cycle(int(k), parts[k], lateness[k], period))


if __name__ == "__main__":
    try:
        main()
    except ConfigError as exc:  # the user's configuration: its message and exit 2, as teleop run says it
        print(exc, file=sys.stderr)
        sys.exit(2)
