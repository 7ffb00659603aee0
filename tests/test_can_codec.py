"""The codec compiled from the DBC agrees with cantools; the virtual bus's direct path with python-can's.

``drivers.can.codec`` encodes and decodes every frame in place of cantools (which it is compiled
from, at load). The claim is that it puts the same bytes on the bus and reads the same values
(and types) back as cantools would, for every value and every payload: checked here for the
project's DBC and for a DBC with what teleop.dbc lacks (big-endian signals, integer scale and
offset, unsigned and odd-length signals). ``CanPort``'s direct path on python-can's virtual bus
must deliver the same frames, fields and order as ``VirtualBus.send``/``recv``.
"""

from __future__ import annotations

import copy
import math
import queue
import threading
import uuid

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.can.bus import BusConfig, CanPort, Frame, VirtualPath, copy_message, new_frame, open_bus, put_unbounded
from drivers.can.codec import LINEAR, CodecError, FrameCodec, SignalLayout, round_half_even
from drivers.can.protocol import Protocol, check_codec, compile_codec, default_protocol

P = default_protocol()
SPECS = [P.specs[name] for name in sorted(P.specs)]
SETTINGS = settings(max_examples=150, deadline=None)

#: what teleop.dbc does not have: big-endian (Motorola) signals, some crossing bytes, one of
#: 1 bit; integer scale and offset (cantools' LinearIntegerConversion); float scale with a
#: float offset; a 64-bit signal (beyond a machine word) and a 20-byte frame
OTHER_DBC = """VERSION ""
BS_:
BU_: A
BO_ 100 Mixed: 8 A
 SG_ Big12 : 7|12@0- (0.5,-3.25) [-1027.25|1020.25] "" A
 SG_ Little4 : 8|4@1+ (2,-3) [-3|27] "" A
 SG_ Flag : 16|1@1+ (1,0) [0|1] "" A
 SG_ Little15 : 17|15@1- (3,7) [-49145|49156] "" A
 SG_ Big20 : 39|20@0+ (0.001,0) [0|1048.575] "" A
 SG_ Tail : 56|8@1- (0.25,1.5) [-30.5|33.25] "" A
BO_ 101 Full: 8 A
 SG_ Whole : 0|64@1+ (0.5,0) [0|9223372036854775807.5] "" A
BO_ 102 BigFd: 20 A
 SG_ A : 7|33@0- (1e-06,0.5) [-4294.467296|4295.467295] "" A
 SG_ B : 100|40@1+ (1,0) [0|1099511627775] "" A
"""
OTHER = cantools.database.load_string(OTHER_DBC, database_format="dbc", strict=True)
OTHER_CODECS = {m.name: compile_codec(m) for m in OTHER.messages}


def _signal_values(message: cantools.database.can.Message) -> st.SearchStrategy[dict[str, float]]:
    """Any value each signal's raw range carries: the raw integer through cantools' own scaling,
    so ends and rounding are as cantools sees them; plus arbitrary floats inside the range."""
    fields = {}
    for signal in message.signals:
        bits = signal.length - 1 if signal.is_signed else signal.length
        lo, hi = (-(1 << bits), (1 << bits) - 1) if signal.is_signed else (0, (1 << bits) - 1)
        raw = st.integers(lo, hi).map(lambda r, s=signal: s.conversion.raw_to_scaled(r, False))
        ends = sorted(signal.conversion.raw_to_scaled(r, False) for r in (lo, hi))
        inside = st.floats(float(ends[0]), float(ends[1])).filter(lambda v, s=signal, a=lo, b=hi: a <= s.conversion.numeric_scaled_to_raw(v) <= b)
        fields[signal.name] = st.one_of(raw, inside)
    return st.fixed_dictionaries(fields)


def _same_values(got: dict, expected: dict) -> bool:
    return list(got) == list(expected) and all(type(got[k]) is type(v) and got[k] == v for k, v in expected.items())


@st.composite
def _frame_and_values(draw: st.DrawFn, messages: list) -> tuple:
    message = draw(st.sampled_from(messages))
    return message, draw(_signal_values(message))


# -- the codec against cantools ------------------------------------------------------------------
@SETTINGS
@given(_frame_and_values([s.message for s in SPECS] + list(OTHER.messages)))
def test_the_compiled_codec_encodes_every_value_as_cantools_does(case) -> None:
    message, values = case
    codec = P.specs[message.name].codec if message.name in P.specs else OTHER_CODECS[message.name]
    expected = message.encode(values, strict=False)
    assert codec.encode([values[n] for n in codec.names]) == expected
    assert _same_values(codec.decode(expected), message.decode(expected, decode_choices=False, scaling=True))


@SETTINGS
@given(st.data())
def test_the_compiled_codec_decodes_every_payload_as_cantools_does(data) -> None:
    message = data.draw(st.sampled_from([s.message for s in SPECS] + list(OTHER.messages)))
    payload = data.draw(st.binary(min_size=message.length, max_size=message.length))
    codec = P.specs[message.name].codec if message.name in P.specs else OTHER_CODECS[message.name]
    expected = message.decode(payload, decode_choices=False, scaling=True)
    assert _same_values(codec.decode(payload), expected)
    assert _same_values(codec.decode(bytearray(payload)), expected)  # what can.Message.data is


@SETTINGS
@given(st.data())
def test_protocol_encode_saturates_then_encodes_as_cantools_does(data) -> None:
    """Any finite value, in range or far beyond it: the frame is cantools' encoding of the saturated
    values, with the E2E counter and CRC in place, and the count of saturated signals is right."""
    spec = data.draw(st.sampled_from(SPECS))
    values = {s: data.draw(st.floats(allow_nan=False, allow_infinity=False, width=64), label=s) for s in spec.signals}
    counter = data.draw(st.integers(0, 15))
    node = 5 if spec.node_addressed else 0
    frame, saturated = P.encode(spec, node, values, counter)
    clamped = {s: min(max(v, spec.limits[s][0]), spec.limits[s][1]) for s, v in values.items()}
    expected = bytearray(spec.message.encode({"E2E_CRC": 0, "E2E_Counter": counter, **clamped}, strict=False))
    expected[0] = frame.data[0]
    assert frame.data == expected
    assert saturated == sum(clamped[s] != v for s, v in values.items())
    decoded = P.decode(frame)
    assert decoded is not None and decoded.counter == counter and decoded.spec is spec


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_a_non_finite_value_is_refused_naming_the_signal(value: float) -> None:
    spec = P.spec("RobotState_X_FD")
    with pytest.raises(ValueError, match=r"RobotState_X_FD\.Velocity = .* is not finite"):
        P.encode(spec, 1, {"Position": 0.0, "Velocity": value}, 0)


@SETTINGS
@given(st.one_of(st.floats(allow_nan=False, allow_infinity=False),
                 st.integers(-2**60, 2**60).map(lambda n: n / 2),  # the ties
                 st.sampled_from([0.49999999999999994, -0.49999999999999994, 2.0**52 + 1.5, -0.0])))
def test_the_codecs_rounding_is_pythons_round(value: float) -> None:
    rounded = round_half_even(value)
    assert type(rounded) is int and rounded == round(value)


@pytest.mark.parametrize("value, error", [(math.inf, OverflowError), (-math.inf, OverflowError), (math.nan, ValueError)])
def test_the_codecs_rounding_refuses_what_round_refuses(value: float, error: type[Exception]) -> None:
    with pytest.raises(error):
        round(value)
    with pytest.raises(error):
        round_half_even(value)


def test_a_raw_value_beyond_the_signals_bits_overflows_as_in_cantools() -> None:
    message = P.spec("Heartbeat").message
    codec = P.spec("Heartbeat").codec
    values = {"E2E_CRC": 0, "E2E_Counter": 16, "NodeState": 0, "FaultCount": 0, "RxErrorCount": 0}
    with pytest.raises(OverflowError):
        message.encode(values, strict=False)
    with pytest.raises(OverflowError, match="E2E_Counter"):
        codec.encode([values[n] for n in codec.names])


def test_the_load_time_check_refuses_a_codec_that_disagrees_with_cantools() -> None:
    message = P.spec("RobotState_X").message
    good = compile_codec(message)
    check_codec(message, good)  # the codec the protocol uses passes
    wrong = [SignalLayout(s.name, 0 if s.name == "Velocity" else (s.shift + 8 * s.byte_indices[0]), s.length,
                          False, s.signed, s.kind, s.scale, s.offset, message.length) for s in good.signals]
    with pytest.raises(CodecError, match="RobotState_X"):
        check_codec(message, FrameCodec(message.name, message.length, wrong))
    scaled = [SignalLayout(s.name, s.shift + 8 * s.byte_indices[0], s.length, False, s.signed, s.kind,
                           s.scale * (2 if s.kind == LINEAR else 1), s.offset, message.length) for s in good.signals]
    with pytest.raises(CodecError, match="RobotState_X"):
        check_codec(message, FrameCodec(message.name, message.length, scaled))


@pytest.mark.parametrize(("dbc", "match"), [
    ('BO_ 1 F: 8 A\n SG_ X : 0|32@1- (1,0) [0|0] "" A\nSIG_VALTYPE_ 1 X : 1;\n', "float signal X"),
    ('BO_ 1 M: 8 A\n SG_ S M : 0|8@1+ (1,0) [0|0] "" A\n SG_ X m1 : 8|8@1+ (1,0) [0|0] "" A\n', "multiplexed"),
    ('BO_ 1 L: 8 A\n SG_ X : 0|54@1+ (2,1) [0|0] "" A\n', "54 bits with an integer conversion"),
])
def test_what_the_codec_cannot_encode_is_refused_at_load(dbc: str, match: str) -> None:
    database = cantools.database.load_string('VERSION ""\nBS_:\nBU_: A\n' + dbc, database_format="dbc")
    with pytest.raises(CodecError, match=match):
        compile_codec(database.messages[0])


def test_every_frame_of_the_project_dbc_is_compiled_and_checked_at_load(tmp_path) -> None:
    protocol = Protocol()
    assert set(protocol.specs) == {m.name for m in protocol.database.messages}
    for spec in protocol.specs.values():
        assert spec.codec.names == [s.name for s in spec.message.signals]
    # a DBC whose frame the codec cannot compile does not load
    bad = tmp_path / "bad.dbc"
    bad.write_text('VERSION ""\nBS_:\nBU_: A\nBO_ 256 F: 8 A\n SG_ E2E_CRC : 0|8@1+ (1,0) [0|255] "" A\n'
                   ' SG_ E2E_Counter : 8|4@1+ (1,0) [0|15] "" A\n SG_ X : 16|32@1- (1,0) [0|0] "" A\n'
                   'SIG_VALTYPE_ 256 X : 1;\n')
    with pytest.raises(CodecError, match="float signal X"):
        Protocol(bad)


# -- frames and the virtual bus's direct path ----------------------------------------------------
SLOTS = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "channel", "dlc",
         "data", "is_fd", "is_rx", "bitrate_switch", "error_state_indicator")


def _fields(message: can.Message, skip: tuple[str, ...] = ()) -> dict:
    return {k: getattr(message, k) for k in SLOTS if k not in skip}


@pytest.mark.parametrize("is_fd", [False, True])
def test_new_frame_is_the_frame_messages_constructor_makes(is_fd: bool) -> None:
    data = bytearray(b"\x01\x02\x03")
    made = new_frame(0x123, data, is_fd)
    expected = Frame(arbitration_id=0x123, data=data, is_extended_id=False, is_fd=is_fd, bitrate_switch=is_fd)
    assert type(made) is Frame and _fields(made) == _fields(expected) and made.data is data


@pytest.mark.parametrize("channel", [None, "vcan", 3, ("a", 1)])
def test_copy_message_is_what_deepcopy_of_a_message_returns(channel) -> None:
    original = can.Message(timestamp=1.5, arbitration_id=0x7FF, data=b"\x09" * 8, is_extended_id=False, channel=channel,
                           is_fd=True, bitrate_switch=True, error_state_indicator=True, is_rx=False)
    copied, expected = copy_message(original), copy.deepcopy(original)
    assert type(copied) is can.Message and _fields(copied) == _fields(expected)
    assert copied.data is not original.data and type(copied.data) is bytearray
    assert _fields(copy.deepcopy(Frame(**{k: getattr(original, k) for k in SLOTS}))) == _fields(expected)


def _virtual(channel: str, **options) -> BusConfig:
    return BusConfig(interface="virtual", channel=channel, fd=True, data_bitrate=2_000_000, options=options)


def _frames() -> list[can.Message]:
    frames: list[can.Message] = [P.encode(P.spec("RobotState_X_FD"), n, {"Position": 0.001 * n, "Velocity": -0.1}, n)[0]
                                 for n in range(1, 6)]
    frames.append(can.Message(arbitration_id=0x1ABCDE, data=b"\x01\x02", is_extended_id=True))  # not a Frame
    frames.append(can.Message(arbitration_id=0x10, is_remote_frame=True, is_extended_id=False))
    return frames


@pytest.mark.parametrize("own", [False, True])
def test_the_direct_path_delivers_what_python_cans_virtual_bus_delivers(own: bool) -> None:
    """The same frames, fields (but for the receive time) and order at every endpoint: a port's
    direct path against python-can's own send and recv on a second channel."""
    received: dict[str, list[can.Message]] = {}
    for path in ("direct", "python-can"):
        config = _virtual(f"codec-{uuid.uuid4().hex}", receive_own_messages=own)
        sender, listener = CanPort.open(config, "a"), open_bus(config)
        try:
            if path == "python-can":
                sender._virtual = None  # noqa: SLF001 - the generic path, for comparison
            else:
                assert sender._virtual is not None  # noqa: SLF001 - the installed python-can takes the direct path
            got: list[can.Message] = []
            for frame in _frames():
                sender.subscribe([frame.arbitration_id], got.append, "me")
                sender.send(frame)
            assert sender.drain() == (len(_frames()) if own else 0)
            while (message := listener.recv(0.0)) is not None:
                got.append(message)
            received[path] = got
        finally:
            sender.close()
            listener.shutdown()
    direct, generic = received["direct"], received["python-can"]
    assert len(direct) == len(generic) == len(_frames()) * (2 if own else 1)
    for a, b in zip(direct, generic):
        assert type(b) is can.Message and type(a) in (can.Message, Frame)  # a Frame: handed over (CanPort.send)
        assert _fields(a, ("timestamp", "channel")) == _fields(b, ("timestamp", "channel")) and a.timestamp > 0


def test_a_handlers_reply_to_its_own_endpoint_comes_after_the_frames_already_queued() -> None:
    config = _virtual(f"codec-{uuid.uuid4().hex}", receive_own_messages=True)
    order: list[int] = []
    with CanPort.open(config, "a") as port:
        def on_frame(message: can.Message) -> None:
            order.append(message.arbitration_id)
            if message.arbitration_id == 1:
                port.send(new_frame(9, bytearray(1), False))

        port.subscribe([1, 2, 3, 9], on_frame, "me")
        for arbitration_id in (1, 2, 3):
            port.send(new_frame(arbitration_id, bytearray(1), False))
        assert port.drain() == 4
    assert order == [1, 2, 3, 9]


def test_the_direct_path_is_not_taken_where_it_would_not_be_python_cans() -> None:
    bounded = open_bus(_virtual(f"codec-{uuid.uuid4().hex}", rx_queue_size=4))
    filtered = open_bus(_virtual(f"codec-{uuid.uuid4().hex}", can_filters=[{"can_id": 0x10, "can_mask": 0x7FF}]))
    try:
        assert VirtualPath.of(bounded) is None  # a sender waits on a full bounded queue's gets
        path = VirtualPath.of(filtered)
        assert path is not None and path.take() is None  # filters: recv applies them
        sender = CanPort.open(_virtual(filtered.channel_id), "s")
        port = CanPort(filtered, _virtual(filtered.channel_id), owned=False)
        got: list[int] = []
        port.subscribe([0x10, 0x11], lambda m: got.append(m.arbitration_id), "me")
        sender.send(new_frame(0x10, bytearray(1), False))
        sender.send(new_frame(0x11, bytearray(1), False))  # filtered out (python-can's recv(0) then gives up)
        sender.close()
        assert port.drain() == 1 and got == [0x10]
    finally:
        bounded.shutdown()
        filtered.shutdown()


@pytest.mark.parametrize("own", [False, True])
def test_a_sent_frame_is_handed_to_the_last_receiving_endpoint_not_copied(own: bool) -> None:
    config = _virtual(f"codec-{uuid.uuid4().hex}", receive_own_messages=own)
    with CanPort.open(config, "a") as sender, CanPort.open(config, "b") as other:
        got: dict[str, list[can.Message]] = {"a": [], "b": []}
        sender.subscribe([0x10, 0x11], got["a"].append, "me")
        other.subscribe([0x10, 0x11], got["b"].append, "me")
        frame = new_frame(0x10, bytearray(b"\x01\x02"), True)
        plain = can.Message(arbitration_id=0x11, data=b"\x03", is_extended_id=False)
        sender.send(frame)
        sender.send(plain)
        sender.drain(), other.drain()
    assert got["b"][0] is frame and frame.is_rx and frame.channel == config.channel and frame.timestamp > 0
    assert got["b"][1] is not plain and not plain.timestamp  # not a Frame: copied, the sender's left as it was
    if own:  # the sender's own copy is a copy, with its own data
        assert got["a"][0] is not frame and not got["a"][0].is_rx and got["a"][0].data == frame.data
        assert got["a"][0].data is not frame.data
    else:
        assert got["a"] == []


def test_a_recording_port_copies_what_it_sends(tmp_path) -> None:
    config = _virtual(f"codec-{uuid.uuid4().hex}")
    with CanPort.open(config, "a") as sender, CanPort.open(config, "b") as other:
        sender.start_recording(tmp_path / "a.asc")
        got: list[can.Message] = []
        other.subscribe([0x10], got.append, "me")
        frame = new_frame(0x10, bytearray(1), False)
        sender.send(frame)
        other.drain()
    assert got[0] is not frame and got[0].is_rx and not frame.is_rx  # the recorder saw the sent frame as sent


def test_the_direct_put_is_queue_put_for_an_unbounded_queue() -> None:
    direct: queue.Queue[can.Message] = queue.Queue()
    generic: queue.Queue[can.Message] = queue.Queue()
    frames = _frames()
    for frame in frames:
        put_unbounded(direct, frame)
        generic.put(frame)
    assert list(direct.queue) == list(generic.queue) == frames
    assert direct.unfinished_tasks == generic.unfinished_tasks == len(frames)


def test_the_direct_path_wakes_a_reader_waiting_in_another_thread() -> None:
    config = _virtual(f"codec-{uuid.uuid4().hex}")
    listener = open_bus(config)
    got: list[can.Message | None] = []
    reader = threading.Thread(target=lambda: got.append(listener.recv(10.0)))
    try:
        with CanPort.open(config, "a") as sender:
            assert sender._virtual is not None  # noqa: SLF001 - the direct path
            reader.start()
            while not listener.queue.not_empty._waiters:  # noqa: SLF001 - until the reader waits in recv
                threading.Event().wait(0.001)
            sender.send(new_frame(0x10, bytearray(1), False))
            reader.join(10.0)
    finally:
        listener.shutdown()
    assert not reader.is_alive() and got and got[0] is not None and got[0].arbitration_id == 0x10


def test_the_direct_path_puts_into_a_bounded_endpoint_as_python_can_does() -> None:
    """A sender on the direct path, a listener with a bounded queue on the same channel: the listener
    gets the frame through Queue.put (which waits while the queue is full)."""
    channel = f"codec-{uuid.uuid4().hex}"
    bounded = open_bus(_virtual(channel, rx_queue_size=2))
    try:
        with CanPort.open(_virtual(channel), "a") as sender:
            assert sender._virtual is not None  # noqa: SLF001 - its own queue is unbounded
            sender.send(new_frame(0x10, bytearray(1), False))
        message = bounded.recv(0.0)
        assert message is not None and message.arbitration_id == 0x10 and bounded.queue.unfinished_tasks == 1
    finally:
        bounded.shutdown()


def test_a_closed_port_refuses_to_send_and_drain_as_python_can_does() -> None:
    config = _virtual(f"codec-{uuid.uuid4().hex}")
    port = CanPort.open(config, "a")
    port.close()
    with pytest.raises(can.CanOperationError):
        port.send(new_frame(1, bytearray(1), False))
    with pytest.raises(can.CanOperationError):
        port.drain()
