"""The live view (teleop.live, ``teleop run --live``): channels and schemas from the telemetry
columns, the option's checks, the bounded queue that drops the oldest row, and a real Foxglove
WebSocket client, written here from the protocol's published layout (subprotocol
``foxglove.sdk.v1``; JSON ops ``serverInfo``, ``advertise``, ``subscribe``; binary message frames:
opcode 1, uint32 subscription id, uint64 timestamp in ns, payload), against a running ``teleop run``.
Servers listen on 127.0.0.1 only; every wait is bounded; runs are stopped by their pid."""

from __future__ import annotations

import ipaddress
import json
import math
import os
import queue
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from websockets.sync.client import connect

from teleop import cli, live
from teleop.analysis import load_telemetry
from teleop.config import load_config
from teleop.service import Service

ROOT = Path(__file__).resolve().parents[1]
SUBPROTOCOL = "foxglove.sdk.v1"
#: a 1 kHz simulated experiment on the wall clock: slow enough for a client to connect while it runs
LIVE_RUN = ["configs/exp_mva.yaml", "--set", "clock=wall", "--no-progress", "--no-plots"]


def _columns(config: str, *overrides: str) -> list[str]:
    service = Service(load_config(ROOT / config, list(overrides)))
    service.build()
    try:
        return service.telemetry_columns()
    finally:
        service.shutdown()


# -- channels ----------------------------------------------------------------------------------

@pytest.mark.parametrize("config", ["configs/exp_mva.yaml"])
def test_every_column_is_in_exactly_one_channel(config: str) -> None:
    columns = _columns(config)
    groups = live.channel_groups(columns)
    carried = [name for g in groups for name in g.columns]
    assert sorted(carried) == sorted(c for c in columns if c not in live.KEY_COLUMNS)
    topics = [g.topic for g in groups]
    assert topics == ["/teleop/master", "/teleop/slave", "/teleop/forces", "/teleop/contact", "/teleop/safety",
                      "/sim/truth"]
    by_topic = {g.topic: g for g in groups}
    assert all(c.startswith("master_") for c in by_topic["/teleop/master"].columns)
    assert "master_position_x_m" in by_topic["/teleop/master"].columns
    assert set(by_topic["/teleop/contact"].columns) == {"contact", "impedance_blend", "heart_position_m"}
    assert by_topic["/teleop/forces"].scaled == (("scaled_hand_force_x_n", "hand_force_x_n"),)
    for g in groups:
        schema = g.json_schema()
        assert schema["type"] == "object" and schema["title"] == g.schema_name
        assert set(g.fields()) <= set(schema["properties"])
    # the shipped Foxglove layout plots only what these channels carry
    layout = json.loads((ROOT / "docs/foxglove/teleop_layout.json").read_text())
    paths = [p["value"] for panel in layout["configById"].values() for p in panel.get("paths", [])]
    assert len(paths) >= 8
    for path in paths:
        topic, field = path.split(".", 1)
        assert field in by_topic[topic].json_schema()["properties"], path
    assert layout["configById"]["RosOut!faults"]["topicToRender"] == live.FAULT_TOPIC


@settings(max_examples=100, deadline=None)
@given(st.lists(st.text(alphabet="abcdefghmnorstuvwxyz_", min_size=1, max_size=24), unique=True, max_size=30))
def test_channels_of_arbitrary_columns_lose_none(extra: list[str]) -> None:
    columns = ["cycle", "time_s", *[c for c in extra if c not in live.KEY_COLUMNS]]
    groups = live.channel_groups(columns)
    carried = [name for g in groups for name in g.columns]
    assert sorted(carried) == sorted(columns[2:])  # each once, none lost, none invented
    assert len({g.topic for g in groups}) == len(groups)


def test_channels_need_the_row_keys() -> None:
    with pytest.raises(ValueError, match="time_s"):
        live.channel_groups(["cycle", "contact"])


def test_encoded_messages_are_the_rows() -> None:
    columns = ["cycle", "time_s", "contact", "hand_force_x_n", "safety_state", "truth_heart_position_m"]
    encoder = live.BlockEncoder(columns, force_scale=0.63)
    block = np.array([[7.0, 0.0007, 1.0, 2.5, 1.0, math.nan], [8.0, 0.0008, 0.0, -1e-300, 7.0, 0.1]])
    times, payloads = encoder.encode(block)
    assert times == [700_000, 800_000]
    first, second = ({g.topic: json.loads(p[i]) for g, p in zip(encoder.groups, payloads)} for i in (0, 1))
    assert first["/teleop/forces"] == {"cycle": 7.0, "time_s": 0.0007, "hand_force_x_n": 2.5,
                                       "scaled_hand_force_x_n": 0.63 * 2.5}
    assert first["/teleop/safety"] == {"cycle": 7.0, "time_s": 0.0007, "safety_state": 1.0, "safety_state_name": "hold"}
    assert first["/sim/truth"]["truth_heart_position_m"] is None  # JSON has no NaN
    assert second["/teleop/forces"]["hand_force_x_n"] == -1e-300  # every digit
    assert second["/teleop/safety"]["safety_state_name"] == "unknown"
    assert second["/sim/truth"]["truth_heart_position_m"] == 0.1


@settings(max_examples=60, deadline=None)
@given(rows=st.integers(1, 40), data=st.data())
def test_the_two_encodings_agree(rows: int, data: Any) -> None:
    """polars (a recorder's large blocks) and the templates (a live view's few rows): the same messages."""
    columns = ["cycle", "time_s", "contact", "hand_force_x_n", "tissue_force_x_n", "safety_state", "truth_x_m"]
    value = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, 1.0, 2.0, 3.0, 1.5, -0.0]))
    block = np.array(data.draw(st.lists(st.lists(value, min_size=len(columns), max_size=len(columns)),
                                        min_size=rows, max_size=rows)), dtype=np.float64)
    block[:, 1] = np.abs(np.nan_to_num(block[:, 1], posinf=1.0, neginf=1.0)) % 1e6  # a time, as the loop writes it
    encoder = live.BlockEncoder(columns, force_scale=0.63)
    by_polars, by_template = encoder.encode_with_polars(block), encoder.encode_row_by_row(block)
    assert by_polars[0] == by_template[0]
    for polars_group, template_group in zip(by_polars[1], by_template[1]):
        assert len(polars_group) == len(template_group) == rows
        for a, b in zip(polars_group, template_group):
            assert json.loads(a) == json.loads(b), (a, b)


# -- the option --------------------------------------------------------------------------------

def test_live_address_defaults_to_loopback() -> None:
    assert live.parse_address("8765") == ("127.0.0.1", 8765, False)
    assert live.parse_address("localhost:0") == ("localhost", 0, False)
    assert live.parse_address("[::1]:9000") == ("::1", 9000, False)
    assert live.parse_address("0.0.0.0:8765") == ("0.0.0.0", 8765, True)  # explicit, and flagged


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=30))
def test_live_address_of_arbitrary_text_is_parsed_or_refused(text: str) -> None:
    try:
        host, port, exposed = live.parse_address(text)
    except ValueError as exc:
        assert repr(text.strip()) in str(exc)
        return
    assert 0 <= port <= 65535 and host and not any(c.isspace() for c in host)
    if not exposed:  # served to this machine only
        assert host == "localhost" or ipaddress.ip_address(host).is_loopback


@pytest.mark.parametrize("value", ["70000", "-1", "abc", ":80", "host:", "a b:80", "1:2:3"])
def test_bad_live_option_is_exit_2_naming_it(value: str, capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code = cli.main(["run", str(ROOT / "configs/sim_mva.yaml"), "--out", str(tmp_path / "r"), f"--live={value}"])
    assert code == 2
    assert "--live" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()  # refused before anything ran


def test_non_loopback_host_warns_and_a_refused_address_is_exit_2(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    asked: list[str] = []

    class Refusing:  # stands in for the server: this test binds nothing beyond 127.0.0.1
        def __init__(self, host: str, *args: Any, **kwargs: Any) -> None:
            asked.append(host)
            raise RuntimeError("address not available")

    monkeypatch.setattr(live, "LiveServer", Refusing)
    code = cli.main(["run", str(ROOT / "configs/sim_mva.yaml"), "--out", str(tmp_path / "r"), "--no-progress",
                     "--set", "duration_s=0.01", "--live", "0.0.0.0:0"])
    err = capsys.readouterr().err
    assert code == 2 and asked == ["0.0.0.0"]
    assert "serves the run's data to the network" in err
    assert "--live 0.0.0.0:0: cannot serve there" in err


# -- the queue -----------------------------------------------------------------------------------

def test_publisher_keeps_every_nth_and_drops_the_oldest() -> None:
    import io

    from teleop import pipe_records

    sink = io.BytesIO()  # what the server's process would read
    # a publisher that does not drain until closed: the loop's offers must never wait for it
    publisher = live.LivePublisher(sink, every=3, queue_rows=16, poll_s=600.0)
    start = time.perf_counter()
    for k in range(3000):
        publisher.offer([float(k), k * 1e-3, 0.0])
    offered_s = time.perf_counter() - start
    assert publisher.queued == 1000 and publisher.dropped == 1000 - 16
    assert sink.getvalue() == b""
    publisher.close()
    assert publisher.published == 16 and publisher.dropped == 984
    sink.seek(0)
    kind, payload = pipe_records.read_record(sink)
    assert kind == pipe_records.ROWS and payload is not None
    rows = np.frombuffer(payload, dtype=np.float64).reshape(-1, 3)
    assert rows[:, 0].tolist() == [float(k) for k in range(3000 - 48, 3000, 3)]  # the newest 16 of every third row
    assert pipe_records.read_record(sink) == (None, None)
    assert offered_s < 5.0  # loose: 3000 offers that never block


def test_faster_than_real_time_the_wall_clock_bounds_the_rows_sent() -> None:
    """A lockstep run offers rows far faster than real time: at most ``max_rows_per_s`` a second
    of the wall clock are kept (a tenth of a second's worth at once), the others counted."""
    import io

    publisher = live.LivePublisher(io.BytesIO(), every=2, queue_rows=10_000, poll_s=600.0, max_rows_per_s=100.0)
    start = time.monotonic()
    for k in range(20_000):
        publisher.offer([float(k), k * 1e-4, 0.0])
    elapsed_s = time.monotonic() - start
    publisher.close()
    assert publisher.queued + publisher.throttled == 10_000  # every second row, kept or held back
    assert 10 <= publisher.queued <= 10 + 100 * elapsed_s + 1  # the bucket's tenth of a second, then 100/s
    assert publisher.throttled > 0 and publisher.dropped == 0


def test_a_taken_port_is_a_runtime_error_naming_the_sdk_reason() -> None:
    columns = ["cycle", "time_s", "contact"]
    with live.LiveServer("127.0.0.1", 0, columns, 1.0, every=1) as first, pytest.raises(RuntimeError) as refused:
        live.LiveServer("127.0.0.1", first.port, columns, 1.0, every=1)
    assert str(refused.value)  # the SDK's words, which the CLI puts after "--live HOST:PORT: cannot serve there"


# -- a real client against a running `teleop run --live` ------------------------------------------

class _Run:
    """A ``teleop run ... --live 127.0.0.1:0`` subprocess; ``url`` once it printed it."""

    def __init__(self, out: Path, *overrides: str) -> None:
        args = [sys.executable, "-m", "teleop.cli", "run", *LIVE_RUN, "--out", str(out), "--live", "127.0.0.1:0"]
        for override in overrides:
            args += ["--set", override]
        self.process = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self.lines: queue.Queue[str] = queue.Queue()
        self.stderr: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.process.stderr is not None
        for line in self.process.stderr:
            self.stderr.append(line)
            self.lines.put(line)

    def url(self, timeout_s: float = 90.0) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=max(0.01, deadline - time.monotonic()))
            except queue.Empty:
                break
            if line.startswith("live: ws://"):
                return line.split()[1]
        raise AssertionError(f"no live URL on stderr: {''.join(self.stderr)}")

    def wait(self, timeout_s: float = 120.0) -> int:
        return self.process.wait(timeout=timeout_s)

    def stop(self) -> None:
        if self.process.poll() is None:
            os.kill(self.process.pid, signal.SIGTERM)
            try:
                self.process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.kill(self.process.pid, signal.SIGKILL)
                self.process.wait(timeout=30)


@pytest.fixture
def live_run(tmp_path: Path) -> Iterator[Any]:
    runs: list[_Run] = []

    def start(*overrides: str) -> tuple[_Run, Path]:
        out = tmp_path / f"run{len(runs)}"
        runs.append(_Run(out, *overrides))
        return runs[-1], out
    try:
        yield start
    finally:
        for run in runs:
            run.stop()


def _advertised(ws: Any, timeout_s: float) -> dict[int, dict[str, Any]]:
    """serverInfo, then the channels of every advertise until the fault log's channel is among them."""
    info = json.loads(ws.recv(timeout=timeout_s))
    assert info["op"] == "serverInfo"
    assert not set(info.get("capabilities", [])) & {"clientPublish", "services", "parameters"}  # data only
    channels: dict[int, dict[str, Any]] = {}
    deadline = time.monotonic() + timeout_s
    while live.FAULT_TOPIC not in {c["topic"] for c in channels.values()}:
        message = ws.recv(timeout=max(0.01, deadline - time.monotonic()))
        if isinstance(message, str) and json.loads(message)["op"] == "advertise":
            channels.update({c["id"]: c for c in json.loads(message)["channels"]})
    return channels


def _subscribe(ws: Any, channels: dict[int, dict[str, Any]]) -> dict[int, dict[str, Any]]:
    subscriptions = {100 + i: channel for i, channel in enumerate(channels.values())}
    ws.send(json.dumps({"op": "subscribe", "subscriptions": [
        {"id": sub, "channelId": channel["id"]} for sub, channel in subscriptions.items()]}))
    return subscriptions


def test_client_sees_every_channel_and_the_rows_of_the_run(live_run: Any) -> None:
    run, out = live_run("duration_s=3")
    received: list[tuple[int, int, dict[str, Any]]] = []
    with connect(run.url(), subprotocols=[SUBPROTOCOL], open_timeout=30, max_size=None) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        channels = _advertised(ws, 30.0)
        subscriptions = _subscribe(ws, channels)
        deadline = time.monotonic() + 60.0
        while len(received) < 300 and time.monotonic() < deadline:
            frame = ws.recv(timeout=30.0)
            if isinstance(frame, bytes):
                opcode, sub, stamp_ns = struct.unpack_from("<BIQ", frame)
                assert opcode == 1
                received.append((sub, stamp_ns, json.loads(frame[13:])))
    assert run.wait() == 0, "".join(run.stderr)
    columns = load_telemetry(out / "telemetry.csv")
    names = list(columns)
    expected = {g.topic: g for g in live.channel_groups(names)}
    assert {c["topic"] for c in channels.values()} == {*expected, live.FAULT_TOPIC}
    for channel in channels.values():
        assert channel["encoding"] == "json" and channel["schemaEncoding"] == "jsonschema"
        schema = json.loads(channel["schema"])
        if channel["topic"] == live.FAULT_TOPIC:
            assert channel["schemaName"] == "foxglove.Log"
        else:
            assert set(schema["properties"]) >= set(expected[channel["topic"]].fields())
    by_cycle = {int(c): i for i, c in enumerate(columns["cycle"])}
    k_f = load_config(out / "config.resolved.yaml").run.controller.force_scale
    topics_seen = set()
    for sub, stamp_ns, message in received:
        topic = subscriptions[sub]["topic"]
        topics_seen.add(topic)
        i = by_cycle[int(message["cycle"])]
        assert stamp_ns == live.time_ns(columns["time_s"][i])
        for field in (*live.KEY_COLUMNS, *expected[topic].columns):
            value = message[field]
            assert (value is None and not math.isfinite(columns[field][i])) or value == columns[field][i], field
        for field, column in expected[topic].scaled:
            assert message[field] == k_f * columns[column][i]
    assert topics_seen == set(expected)
    record = json.loads((out / "run.json").read_text())
    assert record["live_rows_published"] > 0 and record["live_rows_dropped"] == 0


def test_a_client_that_stops_reading_does_not_stop_the_run(live_run: Any) -> None:
    # every cycle live (1 kHz) to a client that reads nothing after subscribing: the server's queue
    # for it overflows and drops, the run's own queue never waits, and the run ends on time
    run, out = live_run("duration_s=2", "telemetry.live_rate_hz=1000")
    with connect(run.url(), subprotocols=[SUBPROTOCOL], open_timeout=30, max_size=None, max_queue=4,
                 close_timeout=1) as ws:
        _subscribe(ws, _advertised(ws, 30.0))
        code = run.wait(120.0)  # while this client reads nothing
        assert code == 0, "".join(run.stderr)
    record = json.loads((out / "run.json").read_text())
    assert record["telemetry_rows"] == 2000 and record["stopped_by"] is None
    assert record["live_rows_published"] + record["live_rows_dropped"] == 2000  # every row offered, none waited
    assert record["live_rows_throttled"] == 0  # on the wall clock the rate bound never binds
    assert record["wall_s"] < 2.0 * 10  # loose: a blocked loop would never have ended
    assert np.isfinite(record["missed_deadlines"])


def test_a_latched_fault_is_a_foxglove_log_message_live(live_run: Any) -> None:
    # the slave's sensor fails 1.5 s into a 3 s run on the wall clock: the supervisor latches a fault
    run, out = live_run("duration_s=3", "faults=[{kind: nan, device: slave_sensor, at_s: 1.5}]")
    logs: list[tuple[int, dict[str, Any]]] = []
    with connect(run.url(), subprotocols=[SUBPROTOCOL], open_timeout=30, max_size=None) as ws:
        subscriptions = _subscribe(ws, _advertised(ws, 30.0))
        fault_subscription = next(sub for sub, c in subscriptions.items() if c["topic"] == live.FAULT_TOPIC)
        deadline = time.monotonic() + 60.0
        while not logs and time.monotonic() < deadline:
            frame = ws.recv(timeout=30.0)
            if isinstance(frame, bytes):
                _, sub, stamp_ns = struct.unpack_from("<BIQ", frame)
                if sub == fault_subscription:
                    logs.append((stamp_ns, json.loads(frame[13:])))
    assert run.wait() == cli.EXIT_SAFETY_FAULT, "".join(run.stderr)
    faults = json.loads((out / "safety.json").read_text())["faults"]
    assert logs, "no fault log message while the run was watched"
    stamp_ns, log = logs[0]
    assert log["level"] == live.LOG_LEVEL_ERROR and faults[0]["kind"] in log["message"]
    assert stamp_ns == live.time_ns(faults[0]["time_s"]) == log["timestamp"]["sec"] * 10**9 + log["timestamp"]["nsec"]
