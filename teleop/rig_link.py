"""The rig's end of a remote bus: python-can-remote's wire protocol, served in the rig's own thread.

python-can-remote's own server (``can_remote.RemoteServer``) gives each host two threads and an
endpoint on a python-can virtual bus: a frame from the host is read by one thread and put on the
bus, taken from it by the rig's loop and answered, and the answers taken by the second thread and
written to the socket. Each hand-off wakes a thread that must then wait for the GIL, and across
processes that cost the closed loop its stability: a SYNC's answers came back after 0.6-0.9 ms
(p50) of a 1 ms period, against 0.1-0.2 ms for a probe that sent nothing but SYNCs.

A ``HostLink`` does the server's work in the rig's loop instead. The loop waits on the sockets
itself (``select``), reads the host's frames as they come, puts them on the rig's virtual bus for
its nodes, and writes the nodes' answers back in one system call. The wire format is
python-can-remote's (its ``WebSocket`` and ``RemoteProtocolBase``), so the host is python-can-remote's
own client, ``interface: remote``, as it would be against any of its servers.

One host at a time: while a host is served, a second one is told so and closed (two hosts
commanding one robot is never what anyone meant).
"""

from __future__ import annotations

import errno
import socket
import ssl
from collections.abc import Iterable
from http.server import BaseHTTPRequestHandler
from typing import Any

import can
from can_remote.protocol import (
    BINARY_MESSAGE_TYPE,
    BINARY_MSG_STRUCT,
    IS_BRS,
    IS_ERROR_FRAME,
    IS_ESI,
    IS_EXTENDED_ID,
    IS_FD,
    IS_REMOTE_FRAME,
    RemoteProtocolBase,
)
from can_remote.websocket import BINARY, WebSocket, WebsocketClosed, get_accept_key

#: the only one of python-can-remote's protocols served: its client always offers it, and prefers it
BINARY_PROTOCOL = "can.binary+json.v1"
#: how long a connecting host may take over its handshake (TLS, HTTP upgrade, bus request)
HANDSHAKE_TIMEOUT_S = 2.0
#: how long a frame the host has begun may take to arrive whole, and a write to the host may block,
#: before the host counts as gone (a host stopped mid-frame, or no longer reading)
IO_TIMEOUT_S = 0.1


class _Upgrade(BaseHTTPRequestHandler):
    """The HTTP half of a WebSocket handshake, as python-can-remote's server answers it."""

    protocol_version = "HTTP/1.1"
    timeout = HANDSHAKE_TIMEOUT_S
    accepted = False

    def do_GET(self) -> None:
        self.close_connection = True  # one request: after it the socket is the WebSocket's, or closed
        offered = [p.strip() for p in self.headers.get("Sec-WebSocket-Protocol", "").split(",")]
        key = self.headers.get("Sec-WebSocket-Key")
        if self.headers.get("Upgrade", "").lower() != "websocket" or key is None:
            self.send_error(400, "teleop rig: a remote bus is a WebSocket (python-can-remote's interface: remote)")
            return
        if BINARY_PROTOCOL not in offered:
            self.send_error(400, f"teleop rig: speaks python-can-remote's {BINARY_PROTOCOL} only")
            return
        self.send_response(101)
        self.send_header("Upgrade", "WebSocket")
        self.send_header("Connection", "Upgrade")
        self.send_header("Sec-WebSocket-Accept", get_accept_key(key))
        self.send_header("Sec-WebSocket-Protocol", BINARY_PROTOCOL)
        self.end_headers()
        self.accepted = True

    def log_message(self, format: str, *args: Any) -> None:
        pass  # the rig says what matters itself


class _ServedWebSocket(WebSocket):
    """python-can-remote's WebSocket, whose ``wait`` also sees what TLS has already decrypted."""

    def buffered(self) -> bool:
        return isinstance(self.socket, ssl.SSLSocket) and self.socket.pending() > 0

    def wait(self, timeout: float | None = None) -> bool:
        return self.buffered() or bool(super().wait(timeout))


def encode_for_host(messages: Iterable[can.Message]) -> bytes:
    """Frames as python-can-remote's server writes them (``RemoteProtocolBase.send_msg``, binary
    protocol, in unmasked WebSocket frames), joined, to be written in one system call."""
    out = bytearray()
    for message in messages:
        flags = ((IS_EXTENDED_ID if message.is_extended_id else 0) | (IS_REMOTE_FRAME if message.is_remote_frame else 0)
                 | (IS_ERROR_FRAME if message.is_error_frame else 0) | (IS_FD if message.is_fd else 0)
                 | (IS_BRS if message.bitrate_switch else 0) | (IS_ESI if message.error_state_indicator else 0))
        payload = bytes((BINARY_MESSAGE_TYPE,)) + BINARY_MSG_STRUCT.pack(
            message.timestamp, message.arbitration_id, message.dlc, flags) + bytes(message.data)
        out.append(0x80 | BINARY)  # FIN, binary
        out.append(len(payload))  # at most 1 + 14 + 64 bytes: always the short form (<= 125)
        out += payload
    return bytes(out)


def why_gone(exc: BaseException) -> str:
    """Why a host's connection ended, in words, from what reading or writing it raised."""
    if isinstance(exc, WebsocketClosed):
        if exc.code == 1006:  # python-can-remote's code for a socket that closed mid-stream
            return "its connection closed without a goodbye (the host was killed, or its machine is gone)"
        return f"it closed the connection (WebSocket status {exc.code})"
    if isinstance(exc, OSError) and exc.errno in (errno.ENOTCONN, errno.EPIPE):
        return "it closed the connection"  # our answer to its goodbye found it gone already
    if isinstance(exc, ConnectionResetError):
        return "its connection was reset (the host was killed, or its machine is gone)"
    if isinstance(exc, TimeoutError):
        return f"it stopped reading or sending mid-frame for {IO_TIMEOUT_S:g} s"
    return f"{type(exc).__name__}: {exc}"


class HostLink:
    """A listening address and the one host connected to it, served from the rig's loop.

    ``sockets()`` are what the loop waits on; ``serve(ready)`` accepts a connecting host, or reads
    every frame its host has sent, and returns those frames; ``send`` writes the answers. ``gone``
    says why the host's connection ended, once it has.
    """

    def __init__(self, host: str, port: int, ssl_context: ssl.SSLContext | None = None,
                 channel_info: str = "teleop rig") -> None:
        self.listener = socket.create_server((host, port))
        self.listener.setblocking(False)
        self.ssl_context = ssl_context
        self.channel_info = channel_info
        self.host: socket.socket | None = None
        self._protocol: RemoteProtocolBase | None = None
        self._websocket: _ServedWebSocket | None = None
        self.served = 0  # hosts connected so far
        self.refused: list[str] = []  # why each host that tried was not served
        self.gone: str | None = None

    @property
    def port(self) -> int:
        return int(self.listener.getsockname()[1])

    def sockets(self) -> list[socket.socket]:
        return [self.listener] if self.host is None else [self.listener, self.host]

    def pending(self) -> bool:
        """Bytes already decrypted and buffered (TLS), which ``select`` cannot see."""
        return self._websocket is not None and self._websocket.buffered()

    def serve(self, ready: Iterable[Any]) -> list[can.Message]:
        """Accept a host that is connecting, and read what the host sent; the frames it sent."""
        ready = set(ready)
        if self.listener in ready:
            self._accept()
        if self.host is None or not (self.host in ready or self.pending()):
            return []
        received: list[can.Message] = []
        protocol, websocket = self._protocol, self._websocket
        assert protocol is not None and websocket is not None
        try:
            while websocket.wait(0.0):  # until everything the host has sent is read
                event = protocol.recv(0.0)
                if isinstance(event, can.Message):
                    received.append(event)  # other events (a periodic task's request) are not served
        except (WebsocketClosed, OSError, ValueError, can.CanError) as exc:  # ValueError: text that is not JSON
            self._drop(why_gone(exc))
        return received

    def send(self, messages: list[can.Message]) -> None:
        """Write the nodes' answers to the host (nothing, if none is connected)."""
        if self.host is None or not messages:
            return
        try:
            self.host.sendall(encode_for_host(messages))
        except OSError as exc:  # gone, or not reading for IO_TIMEOUT_S
            self._drop(why_gone(exc))

    def close(self) -> None:
        if self.host is not None:
            self._drop("the rig stopped", say_goodbye=True)
        self.listener.close()

    # -- connections -----------------------------------------------------------------------------
    def _accept(self) -> None:
        try:
            connection, address = self.listener.accept()
        except BlockingIOError:
            return  # the connection was withdrawn before we took it
        try:
            connection.setblocking(True)
            connection.settimeout(HANDSHAKE_TIMEOUT_S)
            connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if self.ssl_context is not None:
                connection = self.ssl_context.wrap_socket(connection, server_side=True)
            # a handler for one request, on its own: it uses no server (socketserver's third argument)
            if not _Upgrade(connection, address, None).accepted:  # type: ignore[arg-type]
                raise OSError("not a WebSocket upgrade (HTTP 400 sent)")
            websocket = _ServedWebSocket(None, BINARY_PROTOCOL, sock=connection)
            protocol = RemoteProtocolBase(websocket)
            request = protocol.recv(HANDSHAKE_TIMEOUT_S)
            if not isinstance(request, dict) or request.get("type") != "bus_request":
                raise OSError("sent no bus request")
            if self.host is not None:
                protocol.send_error("teleop rig: another host is connected to this rig; one host at a time")
                raise OSError("another host is connected")
            protocol.send("bus_response", {"channel_info": self.channel_info})
        except (OSError, ValueError, can.CanError, WebsocketClosed) as exc:  # ssl.SSLError is an OSError
            self.refused.append(f"{address[0]}:{address[1]}: {exc}")
            connection.close()
            return
        connection.settimeout(IO_TIMEOUT_S)
        self.host, self._protocol, self._websocket = connection, protocol, websocket
        self.served += 1
        self.gone = None

    def _drop(self, reason: str, *, say_goodbye: bool = False) -> None:
        host, protocol = self.host, self._protocol
        self.host = self._protocol = self._websocket = None
        self.gone = reason
        if host is None:
            return
        try:
            if say_goodbye and protocol is not None:
                protocol.close()
        except OSError:
            pass
        finally:
            host.close()
