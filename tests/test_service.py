"""The service: lifecycle ownership, wall-clock pacing, clean shutdown on signals, telemetry kept."""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from drivers import DeviceState
from teleop import analysis
from teleop import service as service_module
from teleop.config import load_config
from teleop.loop import CHECKPOINT_EVERY, ControlLoop
from teleop.service import Service

ROOT = Path(__file__).resolve().parents[1]
MVA = ROOT / "configs" / "sim_mva.yaml"


def test_service_owns_the_device_lifecycle():
    service = Service(load_config(MVA, ["duration_s=0.01"]))
    service.build()
    devices = [service.world, *service.devices.values()]
    # the world is configured at build (its wiring is checked there); the devices wait for start()
    assert service.world.state is DeviceState.INACTIVE
    assert all(d.state is DeviceState.UNCONFIGURED for d in service.devices.values())
    service.start()
    assert all(d.state is DeviceState.ACTIVE for d in devices)
    result = service.run(None)
    assert result.cycles == 100 and result.stopped_by is None
    service.shutdown()
    assert all(d.state is DeviceState.FINALIZED for d in devices)


@pytest.mark.parametrize("clock", ["lockstep", "wall"])
def test_the_gil_switch_interval_is_short_during_the_loop_and_restored_after(clock: str) -> None:
    """A thread waiting for the GIL waits a switch interval before CPython asks for it: during the
    loop it is RUN_SWITCH_INTERVAL_S (the telemetry writer kept up, the loop woke on time), after
    it what it was."""
    seen: list[float] = []
    before = sys.getswitchinterval()
    with Service(load_config(MVA, ["duration_s=0.05", f"clock={clock}", "telemetry.enabled=false"])) as service:
        service.run(None, progress=lambda done, total: seen.append(sys.getswitchinterval()))
    during, after = seen[:-1], seen[-1]  # the last call reports the finished run, after the loop
    assert during and all(s == pytest.approx(service_module.RUN_SWITCH_INTERVAL_S, rel=1e-6) for s in during)
    assert after == before and service_module.RUN_SWITCH_INTERVAL_S < before
    assert sys.getswitchinterval() == before


def test_wall_clock_mode_paces_the_loop_at_the_configured_rate():
    service = Service(load_config(MVA, ["duration_s=0.5", "clock=wall"]))
    with service:
        result = service.run(None)
    assert result.cycles == 5000
    # paced: a cycle never starts before its deadline, so 5000 cycles take at least 0.5 s
    # (lockstep runs them several times faster); how late they start depends on the machine
    assert result.wall_s >= 0.5 - 1e-3
    assert result.lateness is not None and result.lateness.count == result.cycles


@pytest.mark.parametrize("sig, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_stops_the_run_cleanly_and_keeps_the_telemetry(tmp_path, sig, status):
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "teleop.cli", "run", str(MVA), "--out", str(out), "--no-progress", "--no-plots"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        deadline = time.time() + 60
        telemetry = out / "telemetry.csv"
        while time.time() < deadline and not (telemetry.exists() and telemetry.stat().st_size > 200_000):
            time.sleep(0.05)
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:  # stopped by its process id, whatever failed above
            proc.kill()
            proc.wait()
    assert proc.returncode == status, stderr
    assert signal.Signals(sig).name in stderr
    table = analysis.load_telemetry(telemetry)
    rows = len(table["cycle"])
    assert 0 < rows < 400000
    # every cycle that ran is in the file: nothing buffered was lost on the way out
    assert table["cycle"][-1] == rows - 1
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["stopped_by"] == signal.Signals(sig).name and metrics["telemetry_rows"] == rows
    # the recording is whole (it ends where the run stopped), and the report says how it ended
    report = subprocess.run([sys.executable, "-m", "teleop.cli", "report", str(out), "--no-plots"], cwd=ROOT,
                            capture_output=True, text=True, timeout=120)
    assert report.returncode == 0, report.stderr
    assert f"stopped early by {signal.Signals(sig).name}" in report.stderr


def test_a_signal_stops_a_run_with_neither_telemetry_nor_progress():
    """The compiled loop runs no Python code of its own: its checkpoint is where the handler runs."""
    service = Service(load_config(MVA, ["duration_s=100"]))
    with service:
        timer = threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT))
        timer.start()
        try:
            result = service.run(None)
        finally:
            timer.cancel()
    assert result.stopped_by == "SIGINT"
    assert 0 < result.cycles < 1_000_000


def test_the_loop_calls_its_checkpoint_every_checkpoint_every_cycles():
    calls = []
    service = Service(load_config(MVA, ["duration_s=0.25"]))  # 2500 cycles
    with service:
        loop = ControlLoop(service.master, service.slave, service.master_sensor, service.slave_sensor,
                           service.heart_tracker, service.controller, service.supervisor, service.world, None, None,
                           None, None, 1, checkpoint=lambda: calls.append(loop.cycles_done))
        loop.run(2500, service.run_config.controller.period_s, wall_clock=False)
    assert calls == [0, CHECKPOINT_EVERY, 2 * CHECKPOINT_EVERY]
    assert loop.cycles_done == 2500
