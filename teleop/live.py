"""The live view: a run's telemetry served over the Foxglove WebSocket protocol while it runs.

``teleop run CONFIG --live [HOST:]PORT`` starts a foxglove-sdk server (``foxglove.start_server``)
that Foxglove's "Open connection" (``ws://127.0.0.1:PORT``) and any client of the protocol
(subprotocol ``foxglove.sdk.v1``) can watch. It serves data, never commands: no capability that
lets a client publish, call a service or set a parameter is advertised.

Channels (:func:`channel_groups`): the telemetry columns (``Service.telemetry_columns``) grouped by
what they describe, each message one JSON object with ``cycle`` and ``time_s`` and the group's
columns under their telemetry names (so a Foxglove plot path reads
``/teleop/master.master_position_x_m``); a non-finite value is ``null`` (JSON has no NaN):

- ``/teleop/master``, ``/teleop/slave``: per axis position, reference, error, velocity, effort
- ``/teleop/forces``: ``hand_force_a_n`` (f_h), ``tissue_force_a_n`` (f_e) and
  ``scaled_hand_force_a_n`` (k_f f_h, the force the slave is told to apply)
- ``/teleop/contact``: ``contact``, ``impedance_blend``, ``heart_position_m``
- ``/teleop/safety``: ``safety_state`` (0 ok, 1 hold, 2 retreat) and ``safety_state_name``
- ``/sim/truth``: the simulator's ``truth_*`` columns (in simulation only)
- ``/teleop/faults``: each latched safety fault as a ``foxglove.Log`` message (level ERROR)

Every message's timestamp is the run's time (``time_s``) in nanoseconds, as in the MCAP recording
(``teleop.mcap_io``), which holds the same channels.

The control loop never waits for a client: it hands every Nth recorded row (N from
``telemetry.live_rate_hz``: decimated, not averaged) to a bounded deque, which drops the oldest
row when full, and returns. A sender thread drains the deque and writes the rows, as raw doubles,
to the server's own process (:class:`LiveServer`), which encodes them and logs them to the
foxglove-sdk server, whose per-client queues drop the oldest message for a client that reads slowly.
"""

from __future__ import annotations

import collections
import io
import ipaddress
import json
import math
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import IO, Any, BinaryIO

import numpy as np

from teleop import pipe_records

#: the channel of the fault log
FAULT_TOPIC = "/teleop/faults"
#: ``SafetyState`` by its telemetry code (``teleop.safety``)
SAFETY_STATE_NAMES = {0: "ok", 1: "hold", 2: "retreat"}
#: foxglove.Log's level for a latched fault (its LogLevel enum: 1 debug ... 4 error, 5 fatal)
LOG_LEVEL_ERROR = 4
#: the foxglove.Log schema, JSON-encoded (Foxglove's Log panel reads it by this name)
LOG_SCHEMA: dict[str, Any] = {
    "title": "foxglove.Log", "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
                                                       "nsec": {"type": "integer", "minimum": 0,
                                                                "maximum": 999_999_999}}},
        "level": {"type": "integer", "description": "1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
        "message": {"type": "string"},
        "name": {"type": "string"},
        "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0},
    },
}
#: in every message of every group: the row's identity
KEY_COLUMNS = ("cycle", "time_s")


@dataclass(frozen=True)
class Group:
    """One channel: its topic and the telemetry columns its messages carry (after ``cycle`` and
    ``time_s``); ``scaled``: fields computed as k_f times a column, ``(field, column)``."""

    topic: str
    columns: tuple[str, ...]
    scaled: tuple[tuple[str, str], ...] = ()

    @property
    def schema_name(self) -> str:
        return self.topic.strip("/").replace("/", ".")

    def fields(self) -> list[str]:
        """The message's numeric fields, in order."""
        return [*KEY_COLUMNS, *self.columns, *(name for name, _ in self.scaled)]

    def json_schema(self) -> dict[str, Any]:
        number = {"type": ["number", "null"]}
        properties: dict[str, Any] = {name: dict(number) for name in self.fields()}
        for name, column in self.scaled:
            properties[name]["description"] = f"k_f * {column}"
        if "safety_state" in self.columns:
            properties["safety_state_name"] = {"type": "string", "enum": list(SAFETY_STATE_NAMES.values())}
        return {"title": self.schema_name, "type": "object", "properties": properties}


#: topic by column-name prefix, in the order the channels are listed
_PREFIXES = (("/teleop/master", ("master_",)), ("/teleop/slave", ("slave_",)),
             ("/teleop/forces", ("hand_force_", "tissue_force_")),
             ("/teleop/contact", ("contact", "impedance_blend", "heart_position_m")),
             ("/teleop/safety", ("safety_state",)), ("/sim/truth", ("truth_",)))
#: a column no prefix claims (a future one): still served, never lost
OTHER_TOPIC = "/teleop/other"


def channel_groups(columns: Sequence[str]) -> list[Group]:
    """The channels of a run whose telemetry has ``columns``: every column but ``cycle`` and
    ``time_s`` in exactly one group; groups without a column are left out (``/sim/truth`` on
    hardware, ``/teleop/safety`` without a supervisor)."""
    missing = [name for name in KEY_COLUMNS if name not in columns]
    if missing:
        raise ValueError(f"telemetry columns lack {missing}: every message is keyed by them")
    claimed: dict[str, list[str]] = {topic: [] for topic, _ in _PREFIXES}
    other: list[str] = []
    for name in columns:
        if name in KEY_COLUMNS:
            continue
        topic = next((t for t, prefixes in _PREFIXES if name.startswith(prefixes)), None)
        (claimed[topic] if topic is not None else other).append(name)
    groups = []
    for topic, names in claimed.items():
        if not names:
            continue
        scaled = tuple((name.replace("hand_force_", "scaled_hand_force_", 1), name)
                       for name in names if name.startswith("hand_force_")) if topic == "/teleop/forces" else ()
        groups.append(Group(topic, tuple(names), scaled))
    if other:
        groups.append(Group(OTHER_TOPIC, tuple(other)))
    return groups


def time_ns(time_s: float) -> int:
    """A message's timestamp: the run's time in nanoseconds."""
    return int(round(time_s * 1e9))


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None


class BlockEncoder:
    """Blocks of rows (float64, ``Service.telemetry_columns`` order) to each group's JSON messages.
    The live view's server and the MCAP recorder (``teleop.mcap_io``) encode alike.

    Two ways to the same messages, by the block's size: polars for a recorder's block of thousands
    of rows (about 15 us a row, every group's messages a column operation), and for the few rows
    of a live block, where polars' cost per call (a millisecond) would dominate, each group's
    template filled with the values' ``repr`` (the shortest text that reads back as the same
    double, as ``json.dumps`` writes it), about 60 us a row. A non-finite value is null (JSON has no
    NaN). tests/test_live.py checks that the two agree.
    """

    #: from this many rows a block goes through polars
    POLARS_ROWS = 256

    def __init__(self, columns: Sequence[str], force_scale: float) -> None:
        self.columns = list(columns)
        self.groups = channel_groups(self.columns)
        self.force_scale = force_scale
        index = {name: i for i, name in enumerate(self.columns)}
        self._time_index = index["time_s"]
        self._plans = [_GroupPlan(g, index) for g in self.groups]
        self._selections: list[list[Any]] | None = None  # polars' expressions, made on first use

    def encode(self, block: np.ndarray) -> tuple[list[int], list[list[bytes]]]:
        """``(log times in ns, one list per group of one payload per row)`` of a ``(rows, columns)`` block."""
        rows = np.asarray(block, dtype=np.float64).reshape(-1, len(self.columns))
        return self.encode_with_polars(rows) if len(rows) >= self.POLARS_ROWS else self.encode_row_by_row(rows)

    def encode_with_polars(self, rows: np.ndarray) -> tuple[list[int], list[list[bytes]]]:
        import polars as pl

        if self._selections is None:
            self._selections = [_selection(g, self.force_scale) for g in self.groups]
        frame = pl.DataFrame(rows, schema=self.columns, orient="row")
        times = (frame.get_column("time_s") * 1e9).round().cast(pl.Int64).to_list()
        payloads = []
        for selection in self._selections:
            out = io.BytesIO()
            frame.select(selection).write_ndjson(out)  # a non-finite value is null
            payloads.append(out.getvalue().split(b"\n")[:frame.height])
        return times, payloads

    def encode_row_by_row(self, rows: np.ndarray) -> tuple[list[int], list[list[bytes]]]:
        finite = np.isfinite(rows).all(axis=1).tolist()
        times = [time_ns(t) for t in rows[:, self._time_index].tolist()]
        payloads: list[list[bytes]] = [[] for _ in self._plans]
        k_f = self.force_scale
        for row, all_finite in zip(rows.tolist(), finite):
            for out, plan in zip(payloads, self._plans):
                values = [row[i] for i in plan.plain] + [k_f * row[i] for i in plan.scaled]
                out.append(plan.fill(values, row) if all_finite else plan.fill_slowly(values, row))
        return times, payloads


class _GroupPlan:
    """Where one group's fields come from in a row, and its message's template."""

    def __init__(self, group: Group, index: dict[str, int]) -> None:
        self.plain = [index[name] for name in (*KEY_COLUMNS, *group.columns)]
        self.scaled = [index[column] for _, column in group.scaled]
        self.safety = index["safety_state"] if "safety_state" in group.columns else -1
        self.fields = group.fields()
        parts = [f"{json.dumps(name)}:%r" for name in self.fields]
        if self.safety >= 0:
            parts.append('"safety_state_name":%s')
        self.template = "{" + ",".join(parts) + "}"

    def fill(self, values: list[Any], row: list[float]) -> bytes:
        if self.safety >= 0:
            values.append(json.dumps(safety_state_name(row[self.safety])))
        return (self.template % tuple(values)).encode()

    def fill_slowly(self, values: list[float], row: list[float]) -> bytes:
        message: dict[str, Any] = {name: _finite(value) for name, value in zip(self.fields, values)}
        if self.safety >= 0:
            message["safety_state_name"] = safety_state_name(row[self.safety])
        return json.dumps(message, allow_nan=False).encode()


def _selection(group: Group, force_scale: float) -> list[Any]:
    """The polars expressions of one group's message, field by field."""
    import polars as pl

    selection: list[Any] = [pl.col(name) for name in (*KEY_COLUMNS, *group.columns)]
    selection += [(pl.col(column) * force_scale).alias(name) for name, column in group.scaled]
    if "safety_state" in group.columns:
        state = pl.col("safety_state")
        name: Any = pl.when(state == 0).then(pl.lit(SAFETY_STATE_NAMES[0]))
        for code in sorted(SAFETY_STATE_NAMES)[1:]:
            name = name.when(state == code).then(pl.lit(SAFETY_STATE_NAMES[code]))
        selection.append(name.otherwise(pl.lit("unknown")).alias("safety_state_name"))
    return selection


class RecordPublisher:
    """The channels of the telemetry a header (``teleop.pipe_records``) describes, in a foxglove
    context, and each later record logged to them: the live view's server and the MCAP recorder
    publish alike. ``columns`` and ``force_scale``: the header's."""

    def __init__(self, header: bytes, context: Any) -> None:
        import foxglove

        spec = json.loads(header)
        self.columns: list[str] = list(spec["columns"])
        self.force_scale = float(spec["force_scale"])
        self.encoder = BlockEncoder(self.columns, self.force_scale)
        self._logs = [foxglove.Channel(g.topic, schema=g.json_schema(), context=context).base.log
                      for g in self.encoder.groups]
        self._fault_log = foxglove.Channel(FAULT_TOPIC, schema=LOG_SCHEMA, context=context).base.log

    def publish(self, kind: bytes, payload: bytes) -> None:
        """A ``ROWS`` record's messages, row after row (every channel's message of a row together:
        in log-time order), or a ``FAULT`` record's Log message."""
        if kind == pipe_records.FAULT:
            fault = json.loads(payload)
            self._fault_log(fault["log"].encode(), fault["time_ns"])
            return
        times, payloads = self.encoder.encode(np.frombuffer(payload, dtype=np.float64))
        for i, at in enumerate(times):
            for log, messages in zip(self._logs, payloads):
                log(messages[i], at)


def safety_state_name(code: float) -> str:
    """``safety_state``'s name ("unknown" for a code the supervisor never writes)."""
    # a float finds the int key it equals: 1.0 is "hold"; NaN and 1.5 find nothing
    return SAFETY_STATE_NAMES.get(code, "unknown")  # type: ignore[call-overload]


def fault_record(fault: Any) -> bytes:
    """A latched ``SafetyFault`` as the pipe's ``F`` record (``teleop.pipe_records``)."""
    return json.dumps({"time_ns": time_ns(fault.time_s), "log": fault_log(fault).decode()}).encode()


def send_new_faults(pipe: IO[bytes], faults: Sequence[Any], sent: int) -> int:
    """The entries of ``faults`` after the first ``sent`` as ``FAULT`` records to ``pipe``; how many
    are sent in all."""
    for fault in faults[sent:]:
        pipe_records.send(pipe, pipe_records.FAULT, fault_record(fault))
    return len(faults)


def fault_log(fault: Any) -> bytes:
    """A latched ``SafetyFault`` as a foxglove.Log message (JSON)."""
    ns = time_ns(fault.time_s)
    return json.dumps({"timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000},
                       "level": LOG_LEVEL_ERROR, "message": str(fault), "name": f"safety/{fault.device}",
                       "file": "", "line": 0}).encode()


def parse_address(text: str) -> tuple[str, int, bool]:
    """``--live [HOST:]PORT`` to ``(host, port, explicit_non_loopback)``; ``ValueError`` saying
    what is wrong. The host defaults to 127.0.0.1; ``[::1]:PORT`` for an IPv6 address."""
    # imported here: the server's process (``serve``) need not import the drivers
    from drivers.transport import is_loopback

    text = text.strip()
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host = "127.0.0.1"
    elif not host:
        raise ValueError(f"{text!r}: a host before ':' (or only a port, for 127.0.0.1)")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise ValueError(f"{text!r}: the port must be a whole number 0..65535 (0: any free port)")
    if any(c.isspace() for c in host) or (":" in host and not _is_ip(host)):
        raise ValueError(f"{text!r}: {host!r} is not a host name or address")
    return host, int(port_text), not is_loopback(host)


def _is_ip(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


class LivePublisher:
    """The loop's side of the live view (``offer``) and the thread that sends the rows it keeps to
    the server's process (``sink``: its standard input, ``teleop.pipe_records``).

    ``every``: offer keeps every Nth row it is given. ``queue_rows``: the deque's bound; when the
    sender falls behind (the server's process is slow to read), the oldest rows go (``dropped``
    counts them). ``faults``: the supervisor's fault list, read by the sender thread (each new
    entry is sent for a Log message). ``poll_s``: how often the sender wakes: 50 times a second
    is more than a display redraws, and each wake takes the GIL from the loop.

    ``max_rows_per_s``: at most this many rows per second of the wall clock (None: no bound), a
    token bucket holding a tenth of a second's worth. On the wall clock it never binds (the kept
    rows come at that rate, and the bucket absorbs the loop's jitter and catch-up); a lockstep run
    at 11x real time would otherwise send 11 times the display rate, which no display shows and
    which costs the machine a core's fifth (``throttled`` counts the rows it held back).
    """

    def __init__(self, sink: IO[bytes], every: int = 1, queue_rows: int = 256, poll_s: float = 0.02,
                 max_rows_per_s: float | None = None) -> None:
        self.every = max(1, int(every))
        self._sink = sink
        self._rate = max_rows_per_s
        self._burst = max(1.0, 0.1 * max_rows_per_s) if max_rows_per_s is not None else 0.0
        self._tokens = self._burst
        self._refilled_s = time.monotonic()
        self.throttled = 0  # kept rows held back by max_rows_per_s
        self._queue: collections.deque[tuple[float, ...]] = collections.deque(maxlen=queue_rows)
        self._countdown = 1  # offer keeps the row when this reaches 0: the first row is kept
        self.queued = 0  # rows put in the deque
        self.published = 0  # rows sent to the server's process
        self.faults: Sequence[Any] = ()
        self._faults_sent = 0
        self._poll_s = poll_s
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._send_loop, name="live-sender", daemon=True)
        self._thread.start()

    @property
    def dropped(self) -> int:
        """Rows the deque dropped (oldest first) because the sender had not taken them yet."""
        return self.queued - self.published - len(self._queue)

    def offer(self, row: Sequence[float]) -> None:
        """The loop's call, every recorded cycle: keep every ``every``-th row; never blocks."""
        self._countdown -= 1
        if self._countdown <= 0:
            self._countdown = self.every
            if self._rate is not None and not self._take_token():
                self.throttled += 1
                return
            self._queue.append(tuple(row))
            self.queued += 1

    def _take_token(self) -> bool:
        assert self._rate is not None
        now = time.monotonic()
        self._tokens = min(self._burst, self._tokens + (now - self._refilled_s) * self._rate)
        self._refilled_s = now
        if self._tokens < 1.0:
            return False
        self._tokens -= 1.0
        return True

    def _send_loop(self) -> None:
        try:
            while not self._stop.wait(self._poll_s):
                self._drain()
            self._drain()
        except BaseException as exc:  # the run goes on without its live view; close() reports it
            self._error = exc

    def _drain(self) -> None:
        queue = self._queue
        rows = []
        while queue:
            rows.append(queue.popleft())
        if rows:
            # one write of raw doubles: the pipe's write releases the GIL, the encoding is the server's
            pipe_records.send(self._sink, pipe_records.ROWS, np.asarray(rows, dtype=np.float64).tobytes())
            self.published += len(rows)
        self._faults_sent = send_new_faults(self._sink, self.faults, self._faults_sent)
        self._sink.flush()

    def close(self) -> None:
        """Send what is queued, stop the thread. Safe to call twice."""
        self._stop.set()
        self._thread.join(timeout=10.0)
        if self._error is not None:
            error, self._error = self._error, None
            raise RuntimeError(f"live publisher failed: {error}") from error


class LiveServer:
    """The live view of a run: a Foxglove WebSocket server on ``host:port`` (port 0: a free one,
    read back as ``port``) in a process of its own (``python -m teleop.live serve``), and the
    publisher that feeds it. ``close`` stops both; ``RuntimeError`` if the server cannot start.

    Why a process: the SDK takes one call per message, and JSON-encoding six messages per row,
    with the GIL held, slowed a lockstep run by a fifth (``benchmarks/bench_lockstep.py --live``);
    in its own process the encoding runs on the other core, as the MCAP recorder's does.
    """

    def __init__(self, host: str, port: int, columns: Sequence[str], force_scale: float, every: int,
                 queue_rows: int = 256, start_timeout_s: float = 30.0, max_rows_per_s: float | None = None) -> None:
        self.host = host
        self._process = subprocess.Popen([sys.executable, "-m", "teleop.live", "serve", host, str(port)],
                                         stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        try:
            assert self._process.stdin is not None and self._process.stdout is not None
            pipe_records.send(self._process.stdin, pipe_records.HEADER, pipe_records.header(list(columns), force_scale))
            self._process.stdin.flush()
            self.port = self._await_port(self._process.stdout, start_timeout_s)
            self.publisher = LivePublisher(self._process.stdin, every, queue_rows, max_rows_per_s=max_rows_per_s)
        except BaseException:
            self._stop_process()
            raise

    def _await_port(self, stdout: IO[bytes], timeout_s: float) -> int:
        """The server's first line: ``port N`` once it listens, or ``error MESSAGE``."""
        ready, _, _ = select.select([stdout], [], [], timeout_s)
        line = stdout.readline().decode(errors="replace").strip() if ready else ""
        kind, _, text = line.partition(" ")
        if kind == "port" and text.isdigit():
            return int(text)
        if kind == "error":
            raise RuntimeError(text)
        raise RuntimeError(f"the live view's server did not start within {timeout_s:g} s"
                           if not ready else f"the live view's server said {line!r}")

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    def close(self) -> None:
        try:
            self.publisher.close()
        finally:
            self._stop_process()

    def _stop_process(self) -> None:
        """End the server's input (it then stops serving and exits); by its pid if it does not."""
        try:
            if self._process.stdin is not None:
                self._process.stdin.close()
        except OSError:  # it is gone already
            pass
        try:
            self._process.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait()
        if self._process.stdout is not None:
            self._process.stdout.close()

    def __enter__(self) -> LiveServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def serve(host: str, port: int, stream: BinaryIO, announce: IO[str]) -> int:
    """The server's process: serve the channels of the header on ``stream`` and publish its rows
    and faults until it ends; ``port N`` (or ``error MESSAGE``) on ``announce`` once listening."""
    import foxglove

    kind, header = pipe_records.read_record(stream)
    if kind != pipe_records.HEADER or header is None:
        print("error the live view's server got no header", file=announce, flush=True)
        return 2
    context = foxglove.Context()  # this run's channels only, not the SDK's global ones
    publisher = RecordPublisher(header, context)
    try:
        # no capability: a client may not publish, call a service or set a parameter
        server = foxglove.start_server(name="teleop", host=host, port=port, context=context,
                                       capabilities=[], supported_encodings=["json"])
    except RuntimeError as exc:  # the port is taken, the host is not this machine's
        print(f"error {exc}", file=announce, flush=True)
        return 2
    print(f"port {server.port}", file=announce, flush=True)
    try:
        while True:
            kind, payload = pipe_records.read_record(stream)
            if kind is None or payload is None:
                return 0
            publisher.publish(kind, payload)
    finally:
        server.stop()


def serve_run(host: str, port: int, service: Any) -> LiveServer:
    """The live view of a built ``teleop.service.Service``'s run: its telemetry's columns, its
    force scale, and ``telemetry.live_rate_hz`` rows per second of run time (every Nth recorded
    row) and at most as many per second of the wall clock."""
    run = service.run_config
    telemetry = run.telemetry
    return LiveServer(host, port, service.telemetry_columns(), run.controller.force_scale,
                      live_every(run.controller.rate_hz, telemetry.decimation, telemetry.live_rate_hz),
                      max_rows_per_s=telemetry.live_rate_hz)


def live_every(rate_hz: float, decimation: int, live_rate_hz: float) -> int:
    """Which recorded rows the live view keeps: every Nth, for about ``live_rate_hz`` per second."""
    return max(1, int(round(rate_hz / (decimation * live_rate_hz))))


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 3 or args[0] != "serve" or not args[2].isdigit():
        print("usage: python -m teleop.live serve HOST PORT  (rows from standard input)", file=sys.stderr)
        return 2
    # The run's process handles the signals and closes the pipe; the server then stops.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    return serve(args[1], int(args[2]), sys.stdin.buffer, sys.stdout)


if __name__ == "__main__":
    sys.exit(main())
