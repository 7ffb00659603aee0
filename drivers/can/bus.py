"""CAN buses from config, exactly as python-can takes them, and a port that shares one among devices.

``BusConfig`` holds the arguments of ``can.Bus`` (``interface``, ``channel``, ``bitrate``, ``fd``,
``data_bitrate``, plus interface-specific ``options``) and what this project adds:
``receive_timeout_s``, the frame ``layout`` and an optional raw-traffic ``record`` file. The same
code path opens ``interface: virtual`` in tests (python-can virtual buses with the same channel
name talk to each other in-process) and ``interface: socketcan, channel: can0`` on a robot.

A ``CanPort`` is one endpoint on a bus, shared by every device of this process on that bus. It
exists because a python-can endpoint is a single receive queue: two proxies reading one endpoint
would steal each other's frames. The port drains the queue and hands each frame to the handler
subscribed to its arbitration id. It also counts the SYNCs sent through it, so that a reader can
tell this cycle's frames from last cycle's.

Recording uses python-can's own writers (``can.Logger`` picks ``BLFWriter``, ``ASCWriter`` or
``CanutilsLogWriter`` from the suffix ``.blf``, ``.asc`` or ``.log``): every frame the port sends
or receives is written, so ``python -m can.player`` can replay a run and cantools can decode it.

On python-can's virtual bus a port takes a shorter path than ``bus.send``/``bus.recv`` (which cost
more per frame than everything else a frame goes through): ``VirtualPath`` does what
``VirtualBus.send`` does (a copy per receiving endpoint, stamped, into its queue) with a direct copy
(``copy_message``) instead of ``copy.deepcopy`` and a direct append (``put_unbounded``) instead of
``Queue.put``; a ``Frame``, which no one holds after sending it, goes to its (last) receiving endpoint
itself, not a copy (``CanPort.send``); and a drain takes every queued frame under one lock instead of one ``recv`` (a lock,
a condition, a log call) per frame. The frames, their
fields and their order are the same (tests/test_can_codec.py compares the two paths); a bus with
filters, a bounded queue, or any other interface takes python-can's own path.
"""

from __future__ import annotations

import copy
import queue
import socket
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import can
from can.interfaces.virtual import VirtualBus
from can.message import Message  # Frame's base, by its own module (what mypyc needs for a base class)
from mypy_extensions import mypyc_attr

from drivers.can.catalog import Layout
from drivers.can.config import RECORD_SUFFIXES, BusConfig  # noqa: F401 - re-exported: the bus's configuration
from drivers.can.remote import REMOTE_INTERFACE, client_ssl_context, close_remote
from drivers.histogram import Histogram

Handler = Callable[[can.Message], None]


@mypyc_attr(native_class=False)  # a can.Message subclass: an ordinary Python class in this compiled module
class Frame(Message):
    """A ``can.Message`` that python-can's virtual bus can copy cheaply; on any other interface just a Message.

    ``VirtualBus.send`` deep-copies every frame once per receiving endpoint, and
    ``Message.__deepcopy__`` sends the data bytearray and the channel through ``copy.deepcopy``
    (a ``__reduce_ex__`` round trip for the bytearray), which cost more than encoding the frame.
    This makes the same copy directly (``copy_message``). The copy is a plain ``can.Message``, as
    ``Message.__deepcopy__`` returns.
    """

    __slots__ = ()

    def __deepcopy__(self, memo: dict[int, object] | None) -> can.Message:
        return copy_message(self, memo)


_new_message = object.__new__  # a Message without running __init__: the callers set every slot


def copy_message(message: can.Message, memo: dict[int, object] | None = None) -> can.Message:
    """What ``copy.deepcopy(message)`` returns for a ``can.Message``: a fresh data buffer, every
    other field as it is (numbers, flags and the channel name or number, all immutable; any other
    channel is deep-copied)."""
    copy_ = _new_message(can.Message)
    copy_.timestamp = message.timestamp
    copy_.arbitration_id = message.arbitration_id
    copy_.is_extended_id = message.is_extended_id
    copy_.is_remote_frame = message.is_remote_frame
    copy_.is_error_frame = message.is_error_frame
    channel = message.channel
    copy_.channel = channel if channel is None or type(channel) in (str, int) else copy.deepcopy(channel, memo)
    copy_.dlc = message.dlc
    copy_.data = bytearray(message.data)
    copy_.is_fd = message.is_fd
    copy_.is_rx = message.is_rx
    copy_.bitrate_switch = message.bitrate_switch
    copy_.error_state_indicator = message.error_state_indicator
    return copy_


def new_frame(arbitration_id: int, data: bytearray, is_fd: bool) -> Frame:
    """``Frame(arbitration_id=..., data=data, is_extended_id=False, is_fd=is_fd, bitrate_switch=is_fd)``,
    every slot set as ``Message.__init__`` sets it, without its keyword handling (one per frame sent)."""
    frame = _new_message(Frame)
    frame.timestamp = 0.0
    frame.arbitration_id = arbitration_id
    frame.is_extended_id = False
    frame.is_remote_frame = False
    frame.is_error_frame = False
    frame.channel = None
    frame.dlc = len(data)
    frame.data = data
    frame.is_fd = is_fd
    frame.is_rx = True
    frame.bitrate_switch = is_fd
    frame.error_state_indicator = False
    return frame


def put_unbounded(endpoint: queue.Queue[can.Message], message: can.Message) -> None:
    """``endpoint.put(message)`` for an unbounded ``queue.Queue``, as ``Queue.put`` does it: append under
    the queue's lock, count the unfinished task, wake one waiting reader. Without ``Queue.put``'s
    Python-level condition calls (``with not_full``, ``notify``, ``_is_owned``), which cost more than
    the rest of a frame's way through the compiled bus path; ``notify`` runs only if a reader waits."""
    with endpoint.mutex:
        endpoint.queue.append(message)
        endpoint.unfinished_tasks += 1
        if getattr(endpoint.not_empty, "_waiters", True):  # CPython's Condition keeps its waiters there
            endpoint.not_empty.notify()


class VirtualPath:
    """``send`` and ``drain`` on one python-can ``VirtualBus`` endpoint, as python-can does them, cheaper.

    ``send`` is ``VirtualBus.send`` (python-can 4.x): a copy of the frame for every other endpoint
    on the channel (and this one if it receives its own messages), stamped with the send time
    (or the frame's, with ``preserve_timestamps``), the channel and ``is_rx``, put into that
    endpoint's queue. ``drain`` empties this endpoint's queue as repeated ``recv(0)`` would, taking
    the queue's lock once per batch. ``of`` gives None where that would not be the same: another
    interface, a VirtualBus subclass, a bounded queue (its senders wait on each get), or a
    python-can whose VirtualBus no longer has these attributes; ``drain`` falls back to ``recv``
    while the bus has filters (``recv`` applies them).
    """

    __slots__ = ("bus", "queue", "channel")

    def __init__(self, bus: VirtualBus) -> None:
        self.bus = bus
        self.queue: queue.Queue[can.Message] = bus.queue
        self.channel: list[queue.Queue[can.Message]] = bus.channel

    @classmethod
    def of(cls, bus: can.BusABC) -> VirtualPath | None:
        if type(bus) is not VirtualBus:
            return None
        attributes = ("queue", "channel", "channel_id", "receive_own_messages", "preserve_timestamps", "_check_if_open")
        if not all(hasattr(bus, a) for a in attributes) or not isinstance(bus.queue, queue.Queue) or bus.queue.maxsize:
            return None
        return cls(bus)

    def send(self, message: can.Message, handover: bool = False) -> None:
        """``VirtualBus.send(message)``. ``handover``: the caller gives ``message`` (a ``Frame`` no one
        else holds) away, and the last endpoint that receives it gets that very object, stamped as
        its copy would be, instead of a copy (the other endpoints, if any, get copies first)."""
        bus = self.bus
        bus._check_if_open()  # noqa: SLF001 - what VirtualBus.send does first
        timestamp = message.timestamp if bus.preserve_timestamps else time.time()
        own = self.queue
        receive_own = bus.receive_own_messages
        plain = type(message) is Frame or type(message) is can.Message
        last: queue.Queue[can.Message] | None = None  # the endpoint that gets ``message`` itself
        if handover and type(message) is Frame:
            channel: list[queue.Queue[can.Message]] = self.channel
            index = len(channel) - 1
            while index >= 0:  # from the end: not reversed(), which mypyc fails to compile from a clean build
                if channel[index] is not own or receive_own:
                    last = channel[index]
                    break
                index -= 1
        for endpoint in self.channel:
            is_own = endpoint is own
            if is_own and not receive_own:
                continue
            if endpoint is last:
                received = message
            else:
                received = copy_message(message) if plain else copy.deepcopy(message)
            received.timestamp = timestamp
            received.channel = bus.channel_id
            received.is_rx = not is_own
            if type(endpoint) is queue.Queue and not endpoint.maxsize:
                put_unbounded(endpoint, received)
            else:
                endpoint.put(received)  # as VirtualBus.send: blocks only on a full bounded queue

    def take(self) -> list[can.Message] | None:
        """Every frame queued now (an empty list if none), or None if the bus filters (use ``recv``)."""
        bus = self.bus
        bus._check_if_open()  # noqa: SLF001 - what VirtualBus.recv does first
        if bus.filters:
            return None
        pending = self.queue.queue
        if not pending:  # a length read, atomic: a frame put meanwhile waits for the next drain, as with recv
            return []
        with self.queue.mutex:
            batch = list(pending)
            pending.clear()
        return batch


@mypyc_attr(native_class=False)  # mypyc's native classes cannot derive from OSError
class BusOpenError(OSError):
    """A bus that could not be opened; the message names its interface and channel."""


#: how long a send on a remote bus may block before the bus counts as failed (a hung rig)
REMOTE_SEND_TIMEOUT_S = 0.1


def open_bus(config: BusConfig) -> can.BusABC:
    """``can.Bus(interface=..., channel=..., bitrate=..., fd=..., data_bitrate=..., **options)`` (a
    remote bus over wss:// also gets the ``ssl_context`` of its ``tls:`` files)."""
    try:
        kwargs = config.bus_kwargs()
        if config.tls is not None:
            kwargs["ssl_context"] = client_ssl_context(config.tls)
        bus = can.Bus(**kwargs)
        remote_socket = getattr(bus, "socket", None) if config.interface == REMOTE_INTERFACE else None
        if isinstance(remote_socket, socket.socket):
            # python-can-remote's client leaves Nagle's algorithm on: a SYNC sent right after the
            # last cycle's commands would wait for their acknowledgement (its server turns it off)
            remote_socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            # and its sends block: a rig that stops reading (hung, not gone) would hold the loop once
            # the socket's buffer is full; with a timeout the send fails and so does the port
            remote_socket.settimeout(REMOTE_SEND_TIMEOUT_S)
        return bus
    except (OSError, can.CanError, ValueError) as exc:
        raise BusOpenError(f"cannot open {config.interface} channel {config.channel!r}: {exc}") from exc


def open_recorder(path: str | Path) -> can.Listener:
    """A python-can writer for ``path``, chosen by its suffix (.blf, .asc or .log)."""
    suffix = Path(path).suffix.lower()
    if suffix not in RECORD_SUFFIXES:
        raise ValueError(f"cannot record CAN traffic to {str(path)!r}: use a {', '.join(RECORD_SUFFIXES)} file")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    return can.Logger(str(path))  # type: ignore[no-any-return]


class CanPort:
    """One endpoint on a bus, dispatching received frames to subscribers by arbitration id."""

    def __init__(self, bus: can.BusABC, config: BusConfig, name: str = "", *, owned: bool = True) -> None:
        self.bus = bus
        self.config = config
        self.name = name or str(config.channel)
        self.owned = owned
        self.layout: Layout = config.frame_layout
        self.receive_timeout_s = config.receive_timeout_s
        #: SYNC frames sent through this port; a reader compares it with what it saw last
        self.sync_count = 0
        #: each cycle's frame round trip: the SYNC sent to the last reply of that cycle received
        #: (``answered``), counted at the next SYNC; bounded in memory, for the wall-clock metrics
        self.round_trip = Histogram()
        self._sync_sent_s = 0.0
        self._answered_s = 0.0
        #: frames received that no subscriber wanted (other hosts' traffic, unknown ids)
        self.unclaimed = 0
        self.received = 0
        self.sent = 0
        self._handlers: dict[int, tuple[tuple[str, Handler, bool], ...]] = {}
        self._recorders: list[can.Listener] = []
        self._closed = False
        #: why the interface stopped receiving (a remote bus whose other process went away), or None
        self.failure: str | None = None
        #: python-can's virtual bus, sent to and drained directly (module docstring), else None
        self._virtual = VirtualPath.of(bus)
        if config.record:
            self.start_recording(config.record)

    @classmethod
    def open(cls, config: BusConfig, name: str = "", *, record: bool = True) -> CanPort:
        """Open the bus. ``record=False`` ignores ``config.record`` (simulated firmware nodes use it)."""
        if not record and config.record:
            config = config.model_copy(update={"record": None})
        return cls(open_bus(config), config, name)

    # -- subscriptions ----------------------------------------------------------------------------
    def subscribe(self, arbitration_ids: Iterable[int], handler: Handler, owner: str, *, exclusive: bool = True) -> None:
        """Hand frames with these ids to ``handler``. An exclusive id (a device's own frames) has one
        receiver only; a broadcast id (``exclusive=False``, the SYNC that every node answers) may have many."""
        ids = list(arbitration_ids)
        for arbitration_id in ids:
            for other, _, other_exclusive in self._handlers.get(arbitration_id, ()):
                if other != owner and (exclusive or other_exclusive):
                    raise ValueError(
                        f"bus {self.name!r}: frame id 0x{arbitration_id:03X} is already received by {other!r}; "
                        "two devices of the same kind on one bus need different node ids"
                    )
        for arbitration_id in ids:
            entries = [e for e in self._handlers.get(arbitration_id, ()) if e[0] != owner]
            self._handlers[arbitration_id] = (*entries, (owner, handler, exclusive))

    def unsubscribe(self, owner: str) -> None:
        handlers = {}
        for arbitration_id, entries in self._handlers.items():
            kept = tuple(e for e in entries if e[0] != owner)
            if kept:
                handlers[arbitration_id] = kept
        self._handlers = handlers

    # -- traffic ----------------------------------------------------------------------------------
    def send(self, message: can.Message) -> None:
        """Send one frame (raises ``can.CanError`` if the interface refuses it).

        A ``Frame`` (``new_frame``; what ``Protocol.encode`` returns) is the port's once sent: on
        python-can's virtual bus, the endpoint that receives it (the last one, if several do) gets
        that object itself, stamped as python-can stamps its copies, not a copy of it; a sender keeps
        no sent frame. While the port records, and for any other message, every endpoint gets a copy.
        """
        if self._virtual is not None:
            self._virtual.send(message, not self._recorders)
        else:
            if self.failure is not None:
                raise can.CanOperationError(f"bus {self.name!r} failed: {self.failure}")
            try:
                self.bus.send(message)
            except OSError as exc:  # a remote bus's socket: the other process is gone
                # the failure as _fail returns it: compiled, self.failure here is still the None
                # that the check above narrowed it to (mypy keeps that narrowing across the call)
                failure = self._fail(exc)
                raise can.CanOperationError(f"bus {self.name!r} failed: {failure}") from exc
        self.sent += 1
        if self._recorders:
            message.timestamp = time.time()
            message.channel = self.config.channel
            message.is_rx = False
            for recorder in self._recorders:
                recorder.on_message_received(message)

    def count_sync(self) -> None:
        """A SYNC went out through this port: count the last cycle's round trip, start this one's."""
        if self._answered_s > self._sync_sent_s:
            self.round_trip.add(self._answered_s - self._sync_sent_s)
        self._sync_sent_s = time.perf_counter()
        self.sync_count += 1

    def answered(self) -> None:
        """A device on this port has every reply to the latest SYNC (``CanLink.wait_for_cycle``): the
        last such call of a cycle is when its last reply was received."""
        self._answered_s = time.perf_counter()

    def drain(self) -> int:
        """Dispatch every frame already received, without waiting. Returns how many there were."""
        count = 0
        virtual = self._virtual
        if virtual is not None:
            # the frames a handler's reply adds to this endpoint (receive_own_messages) come after
            # the ones already queued, as with recv
            while (batch := virtual.take()):
                for queued in batch:
                    self._dispatch(queued)
                count += len(batch)
            if batch is not None:
                return count
        while (message := self._receive(0.0)) is not None:
            self._dispatch(message)
            count += 1
        return count

    def _receive(self, timeout_s: float) -> can.Message | None:
        """``bus.recv``; an interface that raises has failed (``_fail``) and gives None from then on.

        Any exception counts: interface plugins raise their own types (python-can-remote a plain
        ``WebsocketClosed`` when the rig goes away), and the handlers run outside this call, so
        their errors are not mistaken for the interface's.
        """
        if self.failure is not None:
            return None
        try:
            return self.bus.recv(timeout_s)  # type: ignore[no-any-return]
        except Exception as exc:  # noqa: BLE001 - see the docstring
            self._fail(exc)
            return None

    def _fail(self, exc: BaseException) -> str:
        """The interface failed (a remote bus's process went away): nothing more is received, and
        every send is refused, so the SYNC master counts errors and the supervisor reacts. Returns
        ``failure``."""
        failure = self.failure
        if failure is None:
            failure = self.failure = f"{type(exc).__name__}: {exc}"
        return failure

    def wait(self, timeout_s: float, until: Callable[[], bool]) -> bool:
        """Dispatch frames as they arrive until ``until()`` holds or ``timeout_s`` passed; returns ``until()``."""
        self.drain()
        if until():
            return True
        deadline = time.monotonic() + timeout_s
        while (remaining := deadline - time.monotonic()) > 0.0:
            message = self._receive(remaining)
            if message is None:
                break
            self._dispatch(message)
            if until():
                return True
        return until()

    def _dispatch(self, message: can.Message) -> None:
        self.received += 1
        for recorder in self._recorders:
            recorder.on_message_received(message)
        entries = self._handlers.get(message.arbitration_id)
        if entries is None:
            self.unclaimed += 1
            return
        for _, handler, _ in entries:
            handler(message)

    # -- recording --------------------------------------------------------------------------------
    def start_recording(self, path: str | Path) -> can.Listener:
        recorder = open_recorder(path)
        self._recorders.append(recorder)
        return recorder

    def stop_recording(self) -> None:
        for recorder in self._recorders:
            recorder.stop()
        self._recorders.clear()

    # -- lifecycle --------------------------------------------------------------------------------
    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Stop recording and shut the bus down. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self.stop_recording()
        if self.config.interface == REMOTE_INTERFACE:
            close_remote(self.bus)  # bounded: the other process may be gone, or hung
        else:
            self.bus.shutdown()

    def __enter__(self) -> CanPort:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"<CanPort {self.name!r} {self.config.interface}:{self.config.channel} {self.layout}>"
