"""The rig's end of a remote bus (teleop.rig_link): python-can-remote's own client against it, in
this process, on 127.0.0.1. Every socket here is closed by the test that opened it."""

from __future__ import annotations

import select
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import can
import pytest
from can_remote.protocol import RemoteProtocolBase
from can_remote.websocket import WebSocket
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.can.remote import close_remote
from teleop.rig_link import BINARY_PROTOCOL, HostLink, encode_for_host

BOUND_S = 10.0


def serve_until(link: HostLink, done, timeout_s: float = BOUND_S) -> list[can.Message]:
    """Drive the link as the rig's loop does until ``done()``; every frame it read."""
    frames: list[can.Message] = []
    deadline = time.monotonic() + timeout_s
    while not done():
        assert time.monotonic() < deadline, "the link did not get there in time"
        ready = select.select(link.sockets(), [], [], 0.0 if link.pending() else 0.01)[0]
        frames += link.serve(ready)
    return frames


@contextmanager
def host_connecting(port: int) -> Iterator[dict[str, object]]:
    """python-can-remote's client opening ``ws://127.0.0.1:port/`` in a thread (its constructor
    blocks on the handshake); ``outcome`` gets the bus or the error."""
    outcome: dict[str, object] = {}

    def connect() -> None:
        try:
            outcome["bus"] = can.Bus(interface="remote", channel=f"ws://127.0.0.1:{port}/")
        except Exception as exc:  # noqa: BLE001 - the test looks at what it was
            outcome["error"] = exc

    thread = threading.Thread(target=connect, daemon=True)
    thread.start()
    try:
        yield outcome
    finally:
        thread.join(BOUND_S)
        bus = outcome.get("bus")
        if isinstance(bus, can.BusABC):
            close_remote(bus)  # not shutdown(): it waits for an answer nobody serves now


@pytest.fixture
def link() -> Iterator[HostLink]:
    served = HostLink("127.0.0.1", 0, channel_info="test rig")
    yield served
    served.close()


def test_frames_cross_both_ways_and_the_link_says_when_the_host_closed(link: HostLink) -> None:
    with host_connecting(link.port) as outcome:
        serve_until(link, lambda: link.host is not None)
        deadline = time.monotonic() + BOUND_S
        while "bus" not in outcome and "error" not in outcome:
            assert time.monotonic() < deadline
            time.sleep(0.01)
        bus = outcome["bus"]
        assert isinstance(bus, can.BusABC) and "test rig" in bus.channel_info
        sent = [can.Message(arbitration_id=0x80, data=b"", is_extended_id=False),
                can.Message(arbitration_id=0x201, data=bytes(range(8)), is_extended_id=False)]
        for message in sent:
            bus.send(message)
        received: list[can.Message] = []
        deadline = time.monotonic() + BOUND_S
        while len(received) < 2:
            assert time.monotonic() < deadline
            received += link.serve(select.select(link.sockets(), [], [], 0.05)[0])
        assert [(m.arbitration_id, bytes(m.data)) for m in received] == [(0x80, b""), (0x201, bytes(range(8)))]
        answers = [can.Message(timestamp=12.5, arbitration_id=0x181, data=b"\x01\x02\x03", is_extended_id=False),
                   can.Message(timestamp=12.6, arbitration_id=0x1ABCDEF, data=b"\xff" * 8, is_extended_id=True)]
        link.send(answers)
        got = [bus.recv(BOUND_S) for _ in answers]
        assert [(m.timestamp, m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in got] == [
            (12.5, 0x181, False, b"\x01\x02\x03"), (12.6, 0x1ABCDEF, True, b"\xff" * 8)]
        bus.remote_protocol.close()  # the host's goodbye
        serve_until(link, lambda: link.gone is not None)
        assert link.gone is not None and link.gone.startswith("it closed the connection")
        assert link.host is None and link.served == 1


def test_a_second_host_is_told_one_host_at_a_time(link: HostLink) -> None:
    with host_connecting(link.port) as first:
        serve_until(link, lambda: link.host is not None)
        with host_connecting(link.port) as second:
            serve_until(link, lambda: bool(link.refused))
        assert "another host is connected" in link.refused[0]
        assert isinstance(second.get("error"), can.CanError)
        assert "one host at a time" in str(second["error"])
        assert link.served == 1 and link.host is not None and "bus" in first


def test_what_is_not_a_websocket_upgrade_is_refused_with_400(link: HostLink) -> None:
    with socket.create_connection(("127.0.0.1", link.port), timeout=BOUND_S) as plain:
        plain.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        serve_until(link, lambda: bool(link.refused))
        assert plain.recv(100).startswith(b"HTTP/1.1 400")
    assert "not a WebSocket upgrade" in link.refused[0] and link.host is None


def test_a_host_that_offers_only_json_is_refused(link: HostLink) -> None:
    outcome: dict[str, object] = {}

    def connect() -> None:
        try:
            WebSocket(f"ws://127.0.0.1:{link.port}/", ["can.json.v1"])
        except Exception as exc:  # noqa: BLE001 - python-can-remote asserts on the status
            outcome["error"] = exc

    thread = threading.Thread(target=connect, daemon=True)
    thread.start()
    serve_until(link, lambda: bool(link.refused))
    thread.join(BOUND_S)
    assert "error" in outcome and link.host is None


@settings(max_examples=200, deadline=None)
@given(arbitration_id=st.integers(0, 0x7FF), data=st.binary(max_size=8), timestamp=st.floats(0, 2e9),
       extended=st.booleans())
def test_frames_are_written_as_python_can_remotes_server_writes_them(arbitration_id, data, timestamp, extended):
    """encode_for_host's bytes, read by python-can-remote's own protocol, are the frames given."""
    frame_id = arbitration_id | (0x10000000 if extended else 0)
    message = can.Message(timestamp=timestamp, arbitration_id=frame_id, data=data, is_extended_id=extended)
    ours, theirs = socket.socketpair()
    with ours, theirs:
        ours.sendall(encode_for_host([message, message]))
        reader = RemoteProtocolBase(WebSocket(None, BINARY_PROTOCOL, sock=theirs))
        for _ in range(2):
            got = reader.recv(1.0)
            assert isinstance(got, can.Message)
            assert (got.timestamp, got.arbitration_id, got.is_extended_id, bytes(got.data), got.dlc) == (
                timestamp, frame_id, extended, data, len(data))
