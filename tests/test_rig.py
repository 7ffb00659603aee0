"""``teleop rig``: the simulated side of a configuration in its own process, driven by a host over
python-can-remote exactly as hardware would be (issue 15).

Every process here listens on 127.0.0.1, is bounded in time and is stopped by its process id.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import can
import pytest

from drivers.can.bus import BusConfig, CanPort
from drivers.can.master import CanMaster
from drivers.can.remote import TlsFiles, check_remote, parse_remote_channel

ROOT = Path(__file__).resolve().parents[1]
RIG_CONFIG = str(ROOT / "configs" / "rig_mva.yaml")
TELEOP = [sys.executable, "-m", "teleop.cli"]
#: no rig or host here may run longer than this
BOUND_S = 120.0


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def channel_set(port: int) -> list[str]:
    return ["--set", f"buses.can0.channel=ws://127.0.0.1:{port}/"]


def _stop(process: subprocess.Popen[str]) -> None:
    """By its pid: SIGTERM, then SIGKILL if it does not end."""
    if process.poll() is None:
        os.kill(process.pid, signal.SIGTERM)
        try:
            process.wait(10)
        except subprocess.TimeoutExpired:
            os.kill(process.pid, signal.SIGKILL)
            process.wait(10)


class Rig:
    """A ``teleop rig`` process and the lines it printed."""

    def __init__(self, port: int, *extra: str) -> None:
        self.process = subprocess.Popen(
            [*TELEOP, "rig", RIG_CONFIG, *channel_set(port), "--wait-for-host", "60", *extra],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines: list[str] = []

    def wait_for(self, text: str, timeout_s: float = 60.0) -> str:
        """The first line (printed from now on, or already) that contains ``text``; fails after ``timeout_s``."""
        for line in self.lines:
            if text in line:
                return line
        deadline = time.monotonic() + timeout_s
        assert self.process.stdout is not None
        while time.monotonic() < deadline:
            line = self.process.stdout.readline()
            if not line:
                break  # the rig ended
            self.lines.append(line.rstrip("\n"))
            if text in line:
                return line
        pytest.fail(f"the rig did not print {text!r} within {timeout_s} s; it printed: {self.lines}")

    def finish(self, timeout_s: float) -> int:
        """Its exit status, once it has ended by itself within ``timeout_s`` (its output read to the end)."""
        out, _ = self.process.communicate(timeout=timeout_s)
        self.lines += out.splitlines()
        return self.process.returncode


@contextmanager
def rig_process(*extra: str) -> Iterator[tuple[Rig, int]]:
    port = free_port()
    rig = Rig(port, *extra)
    try:
        rig.wait_for("waiting for the host")
        yield rig, port
    finally:
        _stop(rig.process)


def host(port: int, out: Path, *overrides: str) -> subprocess.Popen[str]:
    command = [*TELEOP, "run", RIG_CONFIG, *channel_set(port), "--out", str(out), "--no-plots", "--no-progress",
               *[arg for o in overrides for arg in ("--set", o)]]
    return subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def host_in_its_loop(rig: Rig, port: int, out: Path, duration_s: float, settle_s: float) -> subprocess.Popen[str]:
    """A host run against ``rig``, ``settle_s`` after the rig heard its first SYNC."""
    run = host(port, out, f"duration_s={duration_s:g}")
    rig.wait_for("the host's first SYNC")
    time.sleep(settle_s)
    return run


def finished(process: subprocess.Popen[str], timeout_s: float = BOUND_S) -> tuple[int, str]:
    try:
        out, _ = process.communicate(timeout=timeout_s)
    finally:
        _stop(process)
    return process.returncode, out


def metrics(out: Path) -> dict[str, object]:
    return json.loads((out / "metrics.json").read_text())


# -- the host against a rig ------------------------------------------------------------------------
#: scenario 1 up to 2.5 s into its firm contact (which starts near 10.03 s)
SCENARIO_S = 12.5
#: rig_mva itself, every device in this process, on the lockstep clock
LOCKSTEP = ["buses.can0.interface=virtual", "buses.can0.channel=rig-test-lockstep", "clock=lockstep"]


def test_scenario_1_across_processes_is_the_lockstep_runs(tmp_path: Path) -> None:
    """configs/rig_mva.yaml with the world and the nodes in a rig process: the host's run completes
    with contact, firm contact, and the HFCS ratio, the force tracking and the largest hand force of
    the same file run on the lockstep clock in one process; every device answered nearly every SYNC,
    the heart moved in the host's telemetry, and the rig says what it exchanged.

    The supervisor is off in both runs: across processes, with these delay-tolerant gains, about one
    run in five ends in a retreat on a tissue-force step just over its 1 N check (README, "The
    simulated side in a process of its own"), and this test is about the control across processes.
    The supervisor's reactions to a rig that dies or hangs are tested below, with it on.
    """
    with rig_process("--host-timeout", "1") as (rig, port):
        status, out = finished(host(port, tmp_path / "host", f"duration_s={SCENARIO_S}", "safety.enabled=false"))
        assert status == 0, out
        rig_status = rig.finish(30)
    assert rig_status == 0, rig.lines
    lockstep = subprocess.run([*TELEOP, "run", RIG_CONFIG, "--out", str(tmp_path / "lockstep"), "--no-plots",
                               "--no-progress", *[arg for o in (*LOCKSTEP, f"duration_s={SCENARIO_S}",
                                                               "safety.enabled=false") for arg in ("--set", o)]],
                              check=False, cwd=ROOT, capture_output=True, text=True, timeout=BOUND_S)
    assert lockstep.returncode == 0, lockstep.stdout + lockstep.stderr
    across, alone = metrics(tmp_path / "host"), metrics(tmp_path / "lockstep")
    summary = next(line for line in rig.lines if line.startswith("teleop rig: stopped"))
    # The rig's world does not wait for a host that falls behind (as a heart would not): cycles the
    # host misses on a loaded machine put the world ahead of the host's clock, and the contact
    # earlier in the host's time. On a quiet machine the lead is a few ms; loaded by two CPU hogs it
    # was 1.35 s (the host 10 % of its deadlines missed), and the firm contact 0.3 s longer.
    world_lead_s = float(re.search(r"after ([\d.]+) s of world time", summary).group(1)) - SCENARIO_S
    assert across["contact_episodes"] >= 1 and across["firm_contact_s"] > 2.0
    assert abs(across["firm_contact_s"] - alone["firm_contact_s"]) < 0.1 + max(0.0, world_lead_s), world_lead_s
    assert across["hfcs_ratio"] == pytest.approx(alone["hfcs_ratio"], abs=0.03)
    assert across["force_mae_n"] == pytest.approx(alone["force_mae_n"], abs=0.03)
    assert across["max_fh_n"] < 2.0 * alone["max_fh_n"]

    assert "the host has gone" in summary
    from_host, from_nodes = map(int, re.search(r"\((\d+) from the host, (\d+) from the nodes\)", summary).groups())
    cycles = round(SCENARIO_S * 1000)
    # every cycle the host sends a SYNC and a command per robot, and every node answers each SYNC
    assert from_host >= 3 * cycles
    assert from_nodes >= 5 * cycles
    health = json.loads((tmp_path / "host" / "health.json").read_text())
    for device in ("master_robot", "slave_robot", "master_sensor", "slave_sensor", "heart_tracker"):
        assert health[device]["counters"]["rx_ok"] >= 0.99 * cycles, (device, health[device]["counters"])
    assert 0 < across["frame_round_trip_p50_s"] < 0.001
    telemetry = (tmp_path / "host" / "telemetry.csv").read_text().splitlines()
    header = telemetry[0].split(",")
    heart = [float(row.split(",")[header.index("heart_position_m")]) for row in telemetry[1:]]
    assert max(heart) - min(heart) > 0.005  # the rig's heart, measured by its tracker across the bus


def test_host_latches_when_the_rig_is_killed(tmp_path: Path) -> None:
    with rig_process() as (rig, port):
        run = host_in_its_loop(rig, port, tmp_path / "host", 6, 1.0)
        os.kill(rig.process.pid, signal.SIGKILL)
        status, out = finished(run)
    assert status == 3, out  # the supervisor latched; the run went on to its end
    result = metrics(tmp_path / "host")
    assert result["safety_state"] != "ok"
    # the dead socket fails the port: the SYNC is refused, which only the kill can cause here
    assert any(f["kind"] == "bus_error" and f["device"] == "bus can0" for f in result["faults"]), result["faults"]
    assert "Traceback" not in out


def test_rig_ends_when_the_host_is_killed(tmp_path: Path) -> None:
    with rig_process("--host-timeout", "1") as (rig, port):
        run = host_in_its_loop(rig, port, tmp_path / "host", 30, 0.5)
        os.kill(run.pid, signal.SIGKILL)
        run.wait(10)
        killed_at = time.monotonic()
        status = rig.finish(20)
        ended_after_s = time.monotonic() - killed_at
    assert status == 0, rig.lines
    # a killed process's socket closes (a reset, if it had frames unread)
    assert any(re.search(r"the host has gone: its connection (closed without a goodbye|was reset) \(the host was killed",
                         line) for line in rig.lines), rig.lines
    assert ended_after_s < 15.0
    assert any(re.search(r"\d+ frames \(\d+ from the host", line) for line in rig.lines), rig.lines


def test_rig_refuses_an_address_it_cannot_serve() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        done = subprocess.run([*TELEOP, "rig", RIG_CONFIG, *channel_set(port), "--wait-for-host", "5"], cwd=ROOT,
                              capture_output=True, text=True, timeout=BOUND_S)
    assert done.returncode == 2, done.stdout + done.stderr
    assert "buses.can0.channel" in done.stderr and "cannot serve there" in done.stderr
    assert "Traceback" not in done.stderr


def test_rig_refuses_a_configuration_without_a_remote_bus() -> None:
    done = subprocess.run([*TELEOP, "rig", str(ROOT / "configs" / "vcan_mva.yaml"), "--wait-for-host", "5"], cwd=ROOT,
                          capture_output=True, text=True, timeout=BOUND_S)
    assert done.returncode == 2
    assert "buses" in done.stderr and "interface: remote" in done.stderr


# -- what a remote bus may be ----------------------------------------------------------------------
def _remote(channel: str, tls: TlsFiles | None = None) -> BusConfig:
    return BusConfig(interface="remote", channel=channel, fd=True, data_bitrate=5_000_000, tls=tls)


def test_a_loopback_channel_needs_no_tls() -> None:
    for channel in ("ws://127.0.0.1:54701/", "ws://localhost:1234", "ws://[::1]:9/", "ws://127.3.2.1:80/"):
        assert check_remote(channel, None) is None, channel
        _remote(channel)
    assert parse_remote_channel("ws://127.0.0.1/").port == 54701


@pytest.mark.parametrize("channel", ["ws://10.0.0.5:54701/", "ws://0.0.0.0:54701/", "ws://rig.lab:54701/"])
def test_a_network_channel_without_tls_is_refused(channel: str) -> None:
    with pytest.raises(ValueError, match="is a network address: a surgical robot takes no command from the network"):
        _remote(channel)


def test_tls_rules() -> None:
    tls = TlsFiles(certificate="host.pem", key="host.key", ca="ca.pem")
    assert check_remote("wss://10.0.0.5:54701/", tls) is None
    assert "wss:// needs tls" in str(check_remote("wss://10.0.0.5:54701/", None))
    assert "must be wss://" in str(check_remote("ws://10.0.0.5:54701/", tls))
    with pytest.raises(ValueError, match="tls: is for interface: remote"):
        BusConfig(interface="virtual", channel="x", tls=tls)


@pytest.mark.parametrize("channel", ["127.0.0.1:54701", "http://127.0.0.1:1/", "ws://127.0.0.1:1/path",
                                     "ws://127.0.0.1:99999/", "ws://user@127.0.0.1:1/"])
def test_a_malformed_channel_is_refused_by_rule(channel: str) -> None:
    with pytest.raises(ValueError, match="channel"):
        _remote(channel)


def test_validate_names_the_field_of_a_network_channel() -> None:
    done = subprocess.run([*TELEOP, "validate", RIG_CONFIG, "--set", "buses.can0.channel=ws://192.168.1.20:54701/"],
                          cwd=ROOT, capture_output=True, text=True, timeout=BOUND_S)
    assert done.returncode == 2
    assert "buses.can0" in done.stderr and "without authentication" in done.stderr


# -- mutual TLS, on loopback -----------------------------------------------------------------------
def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


def _certificates(directory: Path) -> dict[str, Path]:
    """A CA, and a rig's and a host's certificate signed by it; a stranger's signed by another CA."""
    key = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    for ca in ("ca", "other_ca"):
        _openssl("req", "-x509", *key, "-keyout", f"{ca}.key", "-out", f"{ca}.pem", "-days", "2", "-subj", f"/CN={ca}",
                 cwd=directory)
    for name, ca in (("rig", "ca"), ("host", "ca"), ("stranger", "other_ca")):
        _openssl("req", *key, "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj", f"/CN={name}", cwd=directory)
        _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}.key", "-CAcreateserial",
                 "-out", f"{name}.pem", "-days", "2", cwd=directory)
    return {p.stem + p.suffix: p for p in directory.iterdir()}


def _tls_set(port: int, files: dict[str, Path], who: str) -> list[str]:
    tls = f"{{certificate: {files[who + '.pem']}, key: {files[who + '.key']}, ca: {files['ca.pem']}}}"
    return ["--set", f"buses.can0.channel=wss://127.0.0.1:{port}/", "--set", f"buses.can0.tls={tls}"]


def test_mutual_tls_admits_the_host_the_ca_signed_and_no_other(tmp_path: Path) -> None:
    files = _certificates(tmp_path)
    port = free_port()
    rig = Rig(port, "--host-timeout", "1", *_tls_set(port, files, "rig"))
    try:
        assert "mutual TLS" in rig.wait_for("waiting for the host")
        stranger = subprocess.run([*TELEOP, "run", RIG_CONFIG, *_tls_set(port, files, "stranger"), "--set",
                                   "duration_s=0.5", "--out", str(tmp_path / "stranger"), "--no-plots", "--no-progress"],
                                  cwd=ROOT, capture_output=True, text=True, timeout=BOUND_S)
        assert stranger.returncode != 0
        assert "Traceback" not in stranger.stderr
        welcome = subprocess.run([*TELEOP, "run", RIG_CONFIG, *_tls_set(port, files, "host"), "--set", "duration_s=1",
                                  "--set", "safety.enabled=false", "--out", str(tmp_path / "host"), "--no-plots",
                                  "--no-progress"], cwd=ROOT, capture_output=True, text=True, timeout=BOUND_S)
        assert welcome.returncode == 0, welcome.stderr
        health = json.loads((tmp_path / "host" / "health.json").read_text())
        assert health["master_robot"]["counters"]["rx_ok"] > 500
        assert rig.finish(30) == 0
    finally:
        _stop(rig.process)


# -- a port whose interface fails --------------------------------------------------------------
class _VanishingBus(can.BusABC):
    """An interface whose other end goes away: recv raises as python-can-remote's does, send as a socket does."""

    def __init__(self) -> None:
        super().__init__(channel="gone")
        self.shut = False

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        raise _Closed("Status: 1006, reason: Socket closed unexpectedly")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise BrokenPipeError(32, "Broken pipe")

    def shutdown(self) -> None:
        super().shutdown()
        raise OSError(107, "Transport endpoint is not connected")


class _Closed(Exception):
    """Like python-can-remote's WebsocketClosed: not an OSError, not a CanError."""


def test_a_port_whose_interface_fails_refuses_every_send_and_the_master_counts_them() -> None:
    port = CanPort(_VanishingBus(), BusConfig(interface="remote", channel="ws://127.0.0.1:1/"), "can0")
    assert port.drain() == 0
    assert port.failure is not None and "Socket closed unexpectedly" in port.failure
    assert port.wait(0.05, lambda: False) is False
    master = CanMaster([port])
    master.sync()
    master.sync()
    assert master.errors == {"can0": 2} and master.sent == {"can0": 0}
    with pytest.raises(can.CanOperationError, match="failed"):
        port.send(can.Message(arbitration_id=1, data=b"\x00"))
    port.close()  # the other end is gone: no goodbye, no exception
    assert port.closed


def test_a_send_that_breaks_the_socket_fails_the_port() -> None:
    port = CanPort(_VanishingBus(), BusConfig(interface="remote", channel="ws://127.0.0.1:1/"), "can0")
    with pytest.raises(can.CanOperationError, match="BrokenPipeError"):
        port.send(can.Message(arbitration_id=1, data=b"\x00"))
    assert port.failure is not None
    assert port.drain() == 0  # failed: recv is not called again
    port.close()


def test_rig_refuses_a_device_the_host_would_simulate_itself() -> None:
    done = subprocess.run([*TELEOP, "rig", RIG_CONFIG, "--set", "devices.heart_tracker={backend: sim.heart_tracker}",
                           "--wait-for-host", "5"], cwd=ROOT, capture_output=True, text=True, timeout=BOUND_S)
    assert done.returncode == 2, done.stdout + done.stderr
    assert "devices.heart_tracker" in done.stderr and "one world" in done.stderr


def test_a_hung_rig_does_not_hang_the_host(tmp_path: Path) -> None:
    """A rig that is stopped (SIGSTOP), not gone: the host latches, ends its run and shuts down."""
    with rig_process() as (rig, port):
        run = host_in_its_loop(rig, port, tmp_path / "host", 3, 0.5)
        os.kill(rig.process.pid, signal.SIGSTOP)
        try:
            status, out = finished(run, 60)
        finally:
            os.kill(rig.process.pid, signal.SIGCONT)
    assert status == 3, out
    assert metrics(tmp_path / "host")["safety_state"] != "ok"


# -- the realtime: section on the rig's loop --------------------------------------------------------
def test_the_rig_applies_the_realtime_section_to_its_loop_and_undoes_it(monkeypatch: pytest.MonkeyPatch) -> None:
    import gc

    from teleop import rig as rig_module

    seen: list[tuple[set[int], int]] = []
    run = rig_module.Rig.run

    def run_and_look(self: rig_module.Rig) -> rig_module.RigResult:
        seen.append((os.sched_getaffinity(0), gc.get_freeze_count()))
        return run(self)

    monkeypatch.setattr(rig_module.Rig, "run", run_and_look)
    before = os.sched_getaffinity(0)
    cpu = min(before)
    lines: list[str] = []
    result = rig_module.run_rig(RIG_CONFIG, [f"buses.can0.channel=ws://127.0.0.1:{free_port()}/",
                                             f"realtime.cpu_affinity=[{cpu}]"],
                                wait_for_host_s=0.2, say=lines.append)
    assert result.stopped_by == "no host came within 0.2 s"
    (affinity, frozen), = seen
    assert affinity == {cpu} and frozen > 0  # in the loop: pinned, what was built frozen
    assert os.sched_getaffinity(0) == before and gc.get_freeze_count() == 0  # and after it, as before


def test_the_rig_refused_a_realtime_option_exits_2_naming_it(monkeypatch: pytest.MonkeyPatch,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    from teleop.cli import main

    def refuse(pid: int, policy: int, param: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    port = free_port()
    status = main(["rig", RIG_CONFIG, *channel_set(port), "--wait-for-host", "5",
                   "--set", "realtime.scheduler=fifo", "--set", "realtime.priority=80"])
    err = capsys.readouterr().err
    assert status == 2
    assert "realtime.scheduler" in err and "SCHED_FIFO at priority 80 is not permitted" in err
    assert "Traceback" not in err
    with socket.socket() as again:  # the rig closed what it had opened: its port is free again
        again.bind(("127.0.0.1", port))
