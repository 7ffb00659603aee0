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
row when full, and returns. A publisher thread drains the deque, encodes the rows and logs them to
the server, whose own per-client queues drop the oldest message for a client that reads slowly.
"""

from __future__ import annotations

import collections
import ipaddress
import json
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from drivers.netft_transport import is_loopback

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


class RowEncoder:
    """Rows (``Service.telemetry_columns`` order) to each group's JSON message, as the live view
    sends them (the MCAP recorder makes the same objects with polars, ``teleop.mcap_io``)."""

    def __init__(self, columns: Sequence[str], force_scale: float) -> None:
        self.columns = list(columns)
        self.groups = channel_groups(self.columns)
        self.force_scale = force_scale
        index = {name: i for i, name in enumerate(self.columns)}
        self._plans = [([(name, index[name]) for name in (*KEY_COLUMNS, *g.columns)],
                        [(name, index[column]) for name, column in g.scaled], index.get("safety_state", -1)
                        if "safety_state" in g.columns else -1)
                       for g in self.groups]
        self._time_index = index["time_s"]

    def encode(self, row: Sequence[float]) -> list[bytes]:
        """One JSON payload per group, in ``groups`` order."""
        payloads = []
        k_f = self.force_scale
        for plain, scaled, safety in self._plans:
            message: dict[str, Any] = {name: _finite(float(row[i])) for name, i in plain}
            for name, i in scaled:
                message[name] = _finite(k_f * float(row[i]))
            if safety >= 0:
                message["safety_state_name"] = safety_state_name(float(row[safety]))
            payloads.append(json.dumps(message, allow_nan=False).encode())
        return payloads

    def time_ns(self, row: Sequence[float]) -> int:
        return time_ns(float(row[self._time_index]))


def safety_state_name(code: float) -> str:
    """``safety_state``'s name ("unknown" for a code the supervisor never writes)."""
    return SAFETY_STATE_NAMES.get(int(code), "unknown") if math.isfinite(code) else "unknown"


def fault_log(fault: Any) -> bytes:
    """A latched ``SafetyFault`` as a foxglove.Log message (JSON)."""
    ns = time_ns(fault.time_s)
    return json.dumps({"timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000},
                       "level": LOG_LEVEL_ERROR, "message": str(fault), "name": f"safety/{fault.device}",
                       "file": "", "line": 0}).encode()


def parse_address(text: str) -> tuple[str, int, bool]:
    """``--live [HOST:]PORT`` to ``(host, port, explicit_non_loopback)``; ``ValueError`` saying
    what is wrong. The host defaults to 127.0.0.1; ``[::1]:PORT`` for an IPv6 address."""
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
    """The loop's side (``offer``) and the publisher thread of the live view.

    ``every``: offer keeps every Nth row it is given. ``queue_rows``: the deque's bound; when the
    publisher falls behind, the oldest rows go (``dropped`` counts them). ``faults``: the
    supervisor's fault list, read by the publisher thread (new entries become Log messages).
    """

    def __init__(self, encoder: RowEncoder, context: Any, every: int = 1, queue_rows: int = 256,
                 poll_s: float = 0.005) -> None:
        import foxglove

        self.encoder = encoder
        self.every = max(1, int(every))
        self._channels = [foxglove.Channel(g.topic, schema=g.json_schema(), context=context).base
                          for g in encoder.groups]
        self._log_channel = foxglove.Channel(FAULT_TOPIC, schema=LOG_SCHEMA, context=context).base
        self._queue: collections.deque[tuple[float, ...]] = collections.deque(maxlen=queue_rows)
        self._countdown = 1  # offer keeps the row when this reaches 0: the first row is kept
        self.queued = 0  # rows put in the deque
        self.published = 0  # rows sent (each as one message per channel)
        self.faults: Sequence[Any] = ()
        self._faults_sent = 0
        self._poll_s = poll_s
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._publish_loop, name="live-publisher", daemon=True)
        self._thread.start()

    @property
    def dropped(self) -> int:
        """Rows the deque dropped (oldest first) because the publisher had not taken them yet."""
        return self.queued - self.published - len(self._queue)

    def offer(self, row: Sequence[float]) -> None:
        """The loop's call, every recorded cycle: keep every ``every``-th row; never blocks."""
        self._countdown -= 1
        if self._countdown <= 0:
            self._countdown = self.every
            self._queue.append(tuple(row))
            self.queued += 1

    def _publish_loop(self) -> None:
        try:
            while not self._stop.wait(self._poll_s):
                self._drain()
            self._drain()
        except BaseException as exc:  # the run goes on without its live view; close() reports it
            self._error = exc

    def _drain(self) -> None:
        queue, encoder, channels = self._queue, self.encoder, self._channels
        while queue:
            row = queue.popleft()
            at = encoder.time_ns(row)
            for channel, payload in zip(channels, encoder.encode(row)):
                channel.log(payload, at)
            self.published += 1
        faults = self.faults
        while self._faults_sent < len(faults):
            fault = faults[self._faults_sent]
            self._log_channel.log(fault_log(fault), time_ns(fault.time_s))
            self._faults_sent += 1

    def close(self) -> None:
        """Publish what is queued, stop the thread. Safe to call twice."""
        self._stop.set()
        self._thread.join(timeout=10.0)
        if self._error is not None:
            error, self._error = self._error, None
            raise RuntimeError(f"live publisher failed: {error}") from error


class LiveServer:
    """A Foxglove WebSocket server on ``host:port`` (port 0: a free one, read back as ``port``)
    and the publisher that feeds it. ``close`` stops both."""

    def __init__(self, host: str, port: int, columns: Sequence[str], force_scale: float, every: int,
                 queue_rows: int = 256) -> None:
        import foxglove

        self.context = foxglove.Context()  # this run's channels only, not the SDK's global ones
        self.server = foxglove.start_server(name="teleop", host=host, port=port, context=self.context,
                                            capabilities=[], supported_encodings=["json"])
        self.host = host
        self.port = int(self.server.port)
        try:
            self.publisher = LivePublisher(RowEncoder(columns, force_scale), self.context, every, queue_rows)
        except BaseException:
            self.server.stop()
            raise

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    def close(self) -> None:
        try:
            self.publisher.close()
        finally:
            self.server.stop()

    def __enter__(self) -> LiveServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def live_every(rate_hz: float, decimation: int, live_rate_hz: float) -> int:
    """Which recorded rows the live view keeps: every Nth, for about ``live_rate_hz`` per second."""
    return max(1, int(round(rate_hz / (decimation * live_rate_hz))))
