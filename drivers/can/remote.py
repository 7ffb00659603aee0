"""A CAN bus that crosses processes: python-can-remote's ``interface: remote``, and the rules it keeps.

``teleop rig`` serves the simulated side of a configuration (its world, and each bus device's
``simulated:`` device behind its firmware node) on a python-can virtual bus inside its own process,
and serves that bus at the channel's address in python-can-remote's wire format (CAN frames over a
WebSocket; ``teleop.rig_link``).
The host opens the same bus as ``interface: remote, channel: ws://127.0.0.1:54701/``: a python-can
interface like any other, so the proxies, the SYNC master and the recorders do not know the
difference, and only the ``buses:`` block tells a rig from hardware.

Whatever carries robot commands listens on loopback unless told otherwise: a channel whose host is
not a loopback address must say so explicitly and is refused without authentication. The
authentication is mutual TLS (``wss://`` with ``tls: {certificate, key, ca}``): the rig accepts a
host only with a certificate signed by ``ca``, and the host accepts a rig only with one signed by
its ``ca``. python-can-remote has TLS but no token of its own; a token sent over a plain WebSocket
would be readable on the wire anyway.
"""

from __future__ import annotations

import socket
import ssl
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING
from urllib.parse import urlsplit

from pydantic import BaseModel, Field

from drivers.config import STRICT_CONFIG
from drivers.transport import is_loopback

if TYPE_CHECKING:  # a bus's configuration (drivers.can.config) imports this module without python-can
    import can

#: python-can-remote's own default port (``can_remote.DEFAULT_PORT``)
DEFAULT_REMOTE_PORT = 54701
REMOTE_INTERFACE = "remote"


class TlsFiles(BaseModel):
    """Mutual TLS for a remote bus: this side's certificate and key, and the CA that signs the other side's."""

    model_config = STRICT_CONFIG
    certificate: str = Field(description="this side's certificate chain (PEM)")
    key: str = Field(description="this side's private key (PEM)")
    ca: str = Field(description="the CA (PEM) that must have signed the other side's certificate")


@dataclass(frozen=True)
class RemoteChannel:
    """A remote bus's channel, ``ws://HOST:PORT/`` or ``wss://HOST:PORT/``, taken apart."""

    scheme: str
    host: str
    port: int

    @property
    def secure(self) -> bool:
        return self.scheme == "wss"

    @property
    def loopback(self) -> bool:
        return is_loopback(self.host)

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.scheme}://{host}:{self.port}/"


def parse_remote_channel(channel: str | int) -> RemoteChannel:
    """The channel of a remote bus; ``ValueError`` saying which rule it breaks."""
    text = str(channel)
    parts = urlsplit(text)
    if parts.scheme not in ("ws", "wss") or not parts.hostname:
        raise ValueError(f"a remote bus's channel is ws://HOST:PORT/ or wss://HOST:PORT/, got {text!r}")
    try:
        port = parts.port
    except ValueError:
        raise ValueError(f"{text!r}: the port must be a whole number 1..65535") from None
    if parts.path not in ("", "/") or parts.query or parts.username:
        raise ValueError(f"{text!r}: a remote bus's channel has no path, query or user, only ws[s]://HOST:PORT/")
    return RemoteChannel(parts.scheme, parts.hostname, port if port is not None else DEFAULT_REMOTE_PORT)


def check_remote(channel: str | int, tls: TlsFiles | None) -> str | None:
    """The rule a remote bus's channel and TLS break, or None. A network address needs mutual TLS."""
    try:
        remote = parse_remote_channel(channel)
    except ValueError as exc:
        return str(exc)
    if remote.secure and tls is None:
        return f"{remote.url}: wss:// needs tls: {{certificate, key, ca}} (mutual TLS)"
    if tls is not None and not remote.secure:
        return f"{remote.url}: tls: is given, so the channel must be wss://"
    if not remote.loopback and tls is None:
        return (f"{remote.url} is a network address: a surgical robot takes no command from the network without "
                "authentication, so use a loopback address (127.0.0.1), or wss:// with tls: {certificate, key, ca} "
                "(mutual TLS)")
    return None


def _load_tls(context: ssl.SSLContext, tls: TlsFiles) -> ssl.SSLContext:
    for name in ("certificate", "key", "ca"):
        if not Path(getattr(tls, name)).is_file():
            raise OSError(f"tls.{name}: {getattr(tls, name)} is not a readable file")
    context.load_cert_chain(certfile=tls.certificate, keyfile=tls.key)
    context.load_verify_locations(cafile=tls.ca)
    context.verify_mode = ssl.CERT_REQUIRED
    return context


def client_ssl_context(tls: TlsFiles) -> ssl.SSLContext:
    """The host's side: present our certificate, accept only a rig whose certificate ``tls.ca`` signed.

    The rig is identified by its CA, not by a host name (a lab's rig is addressed by IP): the
    name check is off, the signature check is not.
    """
    context = ssl.create_default_context(ssl.Purpose.SERVER_AUTH)
    context.check_hostname = False
    return _load_tls(context, tls)


def server_ssl_context(tls: TlsFiles) -> ssl.SSLContext:
    """The rig's side: present our certificate, accept only a host whose certificate ``tls.ca`` signed."""
    return _load_tls(ssl.create_default_context(ssl.Purpose.CLIENT_AUTH), tls)


def close_remote(bus: can.BusABC) -> None:
    """Shut a remote bus down in bounded time: say goodbye (a WebSocket close), close the socket.

    python-can-remote's own ``shutdown`` then waits for the server's answer to the goodbye with no
    time limit, so a rig that is stopped but not gone (SIGSTOP, a hung machine) would hang the host's
    shutdown, which must go on to deactivate everything else.
    """
    import can

    protocol = getattr(bus, "remote_protocol", None)
    sock = getattr(bus, "socket", None)
    try:
        if protocol is not None:
            protocol.close()
    except OSError:
        pass  # the other side is gone already
    finally:
        if isinstance(sock, socket.socket):
            sock.close()
        can.BusABC.shutdown(bus)  # python-can's own bookkeeping: shut down, not again when collected
