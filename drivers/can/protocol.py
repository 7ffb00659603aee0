"""Encode and decode the frames of ``teleop.dbc`` as cantools defines them, with E2E protection.

The DBC is parsed by cantools; each frame is then encoded and decoded by a codec compiled from
cantools' signal definitions at load (``drivers.can.codec.FrameCodec``: shifts, masks, scale and
offset precomputed, cantools' arithmetic), several times cheaper per frame than cantools' own
``encode``/``decode``. Loading checks every frame's compiled codec against cantools (``check_codec``:
the edge values of every signal, and fixed payloads), so a codec that disagreed would refuse to
load rather than put other bytes on the bus than cantools would.

Addressing: a node-addressed frame (DBC attribute ``NodeAddressed`` 1, every frame but SYNC) is
defined at node 0; on the bus its arbitration id is ``base id + node id``, node ids 1..31 (the
low 5 bits, so several devices of one kind share a bus). ``Protocol.lookup`` maps an id back.

Limits (a decision, tested): ``encode`` saturates a value beyond its signal's range to the range's
end, as firmware clamps a reading into its field, and returns how many signals it saturated so
that the sender can count them; a non-finite value cannot be saturated meaningfully and raises
``ValueError``. Every signal's range is the whole range its integer can carry (the DBC's
``[min|max]``), wider than any device's rated range, so saturation means something is wrong.

``decode`` never raises: a frame that is not one of ours (error or remote frame, extended id,
unknown id, node id 0, FD/classic format or length not the DBC's, or anything cantools refuses)
returns ``None`` and is counted in ``rejected`` (with the reason in ``rejections``). Whether a
decoded frame's CRC and counter are right is the E2E checker's job (``drivers.can.e2e``).
"""

from __future__ import annotations

import copy
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Final

import can
import cantools
from cantools.database.can import Database, Message, Signal

from drivers.can.bus import Frame, new_frame
from drivers.can.catalog import NODE_ID_MAX, NODE_ID_MIN  # noqa: F401 - re-exported
from drivers.can.codec import IDENTITY, LINEAR, LINEAR_INTEGER, CodecError, FrameCodec, SignalLayout
from drivers.can.e2e import e2e_crc

DBC_PATH = Path(__file__).with_name("teleop.dbc")
NODE_MASK = 0x1F
E2E_SIGNALS = ("E2E_CRC", "E2E_Counter")


@dataclass(frozen=True, eq=False)
class FrameSpec:
    """One DBC message, with what the codec needs precomputed."""

    name: str
    base_id: int
    length: int
    is_fd: bool
    node_addressed: bool
    #: payload signals in DBC order, E2E signals excluded
    signals: tuple[str, ...]
    units: Mapping[str, str]
    #: (min, max) physical value each payload signal can carry
    limits: Mapping[str, tuple[float, float]]
    #: DBC cycle time, s (0 if the frame is sent per control cycle or on request)
    cycle_time_s: float
    message: Message = field(repr=False)
    #: the encoder and decoder compiled from ``message`` (``compile_codec``)
    codec: FrameCodec = field(repr=False)

    def frame_id(self, node_id: int) -> int:
        if not self.node_addressed:
            return self.base_id
        if not NODE_ID_MIN <= node_id <= NODE_ID_MAX:
            raise ValueError(f"node id {node_id} out of range {NODE_ID_MIN}..{NODE_ID_MAX}")
        return self.base_id + node_id


def compile_codec(message: Message) -> FrameCodec:
    """The compiled codec of a cantools message (``CodecError`` for what it does not support)."""
    if message.is_multiplexed() or message.is_container:
        raise CodecError(f"frame {message.name}: multiplexed and container frames are not supported")
    layouts = []
    for signal in message.signals:
        if signal.is_float:
            raise CodecError(f"frame {message.name}: float signal {signal.name} is not supported")
        scale, offset = signal.scale, signal.offset
        # cantools.database.conversion.BaseConversion.factory's choice, by what it computes
        if scale == 1 and offset == 0:
            kind = IDENTITY
        elif float(scale).is_integer() and float(offset).is_integer():
            kind = LINEAR_INTEGER
        else:
            kind = LINEAR
        layouts.append(SignalLayout(signal.name, signal.start, signal.length, signal.byte_order == "big_endian",
                                    signal.is_signed, kind, float(scale), float(offset), message.length,
                                    *_limits(signal)))
    return FrameCodec(message.name, message.length, layouts)


def _scaled(signal: Signal, raw: int) -> Any:
    """cantools' physical value of a raw integer (a number: choices are not decoded)."""
    return signal.conversion.raw_to_scaled(raw, False)


def _limits(signal: Signal) -> tuple[float, float]:
    """The DBC's [min|max] of a signal (the range the encoder saturates to), its raw range's if absent."""
    bits = signal.length - 1 if signal.is_signed else signal.length
    raw_lo, raw_hi = (-(1 << bits), (1 << bits) - 1) if signal.is_signed else (0, (1 << bits) - 1)
    ends = sorted(float(_scaled(signal, r)) for r in (raw_lo, raw_hi))
    lo = ends[0] if signal.minimum is None else float(signal.minimum)
    hi = ends[1] if signal.maximum is None else float(signal.maximum)
    return lo, hi


def _same(a: object, b: object) -> bool:
    return type(a) is type(b) and a == b


def check_codec(message: Message, codec: FrameCodec) -> None:
    """Raise ``CodecError`` unless ``codec`` encodes and decodes as cantools does, at the edges.

    Every signal at its raw minimum, maximum, 0, +-1 and at the DBC's [min|max], the others at
    0 and at their own extremes; and the decoding of fixed payloads (all zeros, all ones, 0x55,
    0xAA, counting bytes).
    """
    names = codec.names
    cases: list[dict[str, Any]] = []
    for signal in codec.signals:
        defined = message.get_signal_by_name(signal.name)
        raws = {signal.raw_min, signal.raw_max, 0, min(1, signal.raw_max), max(-1, signal.raw_min)}
        values = [_scaled(defined, r) for r in sorted(raws)]
        values += [v for v in (defined.minimum, defined.maximum) if v is not None]
        for value in values:
            cases.append({**dict.fromkeys(names, 0), signal.name: value})
    for extreme in ("raw_min", "raw_max"):
        cases.append({s.name: _scaled(message.get_signal_by_name(s.name), getattr(s, extreme)) for s in codec.signals})
    for case in cases:
        expected = bytes(message.encode(case, strict=False))
        got = bytes(codec.encode([case[n] for n in names]))
        if got != expected:
            raise CodecError(f"frame {message.name}: compiled codec encodes {case} as {got.hex()}, cantools {expected.hex()}")
    payloads = [bytes([b] * message.length) for b in (0x00, 0xFF, 0x55, 0xAA)] + [bytes(range(message.length))]
    for payload in payloads:
        expected_values: dict[str, Any] = message.decode(payload, decode_choices=False, scaling=True)  # type: ignore[assignment]
        got_values = codec.decode(payload)
        if list(got_values) != list(expected_values) or not all(_same(got_values[k], v) for k, v in expected_values.items()):
            raise CodecError(f"frame {message.name}: compiled codec decodes {payload.hex()} as {got_values}, "
                             f"cantools as {expected_values}")


class DecodedFrame:
    """One decoded frame; its fields are final (mypy refuses an assignment). A compiled class, made
    once per received frame: a direct C call from ``Protocol.decode``, where a named tuple is made
    through its Python-level ``__new__``."""

    def __init__(self, spec: FrameSpec, node_id: int, arbitration_id: int, counter: int,
                 values: dict[str, float]) -> None:
        self.spec: Final = spec
        self.node_id: Final = node_id
        self.arbitration_id: Final = arbitration_id
        self.counter: Final = counter
        self.values: Final = values

    def __repr__(self) -> str:
        return (f"DecodedFrame(spec={self.spec.name}, node_id={self.node_id}, arbitration_id=0x{self.arbitration_id:03X}, "
                f"counter={self.counter}, values={self.values})")


class Protocol:
    """The frame set of one DBC file: lookup, encoding and decoding."""

    def __init__(self, dbc_path: Path | str = DBC_PATH) -> None:
        self.database: Database = cantools.database.load_file(str(dbc_path), strict=True)  # type: ignore[assignment]
        definitions = self.database.dbc.attribute_definitions if self.database.dbc else {}
        default_addressed = int(definitions["NodeAddressed"].default_value or 0) if "NodeAddressed" in definitions else 1
        self.specs: dict[str, FrameSpec] = {}
        self._by_base: dict[int, FrameSpec] = {}
        for message in self.database.messages:
            attributes = message.dbc.attributes if message.dbc else {}
            addressed = bool(attributes["NodeAddressed"].value) if "NodeAddressed" in attributes else bool(default_addressed)
            payload = [s for s in message.signals if s.name not in E2E_SIGNALS]
            spec = FrameSpec(
                name=message.name,
                base_id=message.frame_id,
                length=message.length,
                is_fd=message.is_fd,
                node_addressed=addressed,
                signals=tuple(s.name for s in payload),
                units={s.name: s.unit or "" for s in payload},
                limits={s.name: _limits(s) for s in payload},
                cycle_time_s=(message.cycle_time or 0) / 1000.0,
                message=message,
                codec=compile_codec(message),
            )
            check_codec(message, spec.codec)
            if [s.name for s in message.signals[:2]] != list(E2E_SIGNALS):
                raise ValueError(f"{dbc_path}: frame {message.name} must start with {E2E_SIGNALS}")
            if addressed and message.frame_id & NODE_MASK:
                raise ValueError(f"{dbc_path}: node-addressed frame {message.name} must have node bits 0 in its id")
            self.specs[message.name] = spec
            self._by_base[message.frame_id] = spec
        #: ``lookup`` for every valid 11-bit id, for the decoder (one dict lookup per frame)
        self._by_id: dict[int, tuple[FrameSpec, int]] = {}
        for arbitration_id in range(0x800):
            if (found := self.lookup(arbitration_id)) is not None:
                self._by_id[arbitration_id] = found
        self.rejected = 0
        self.rejections: Counter[str] = Counter()

    # -- lookup ---------------------------------------------------------------------------------
    def spec(self, name: str) -> FrameSpec:
        try:
            return self.specs[name]
        except KeyError:
            raise KeyError(f"no frame named {name!r} in the CAN database") from None

    def frame_id(self, name: str, node_id: int) -> int:
        return self.spec(name).frame_id(node_id)

    def lookup(self, arbitration_id: int) -> tuple[FrameSpec, int] | None:
        """The frame and node an 11-bit id belongs to, or None."""
        spec = self._by_base.get(arbitration_id)
        if spec is not None and not spec.node_addressed:
            return spec, 0
        spec = self._by_base.get(arbitration_id & ~NODE_MASK)
        node = arbitration_id & NODE_MASK
        if spec is None or not spec.node_addressed or node == 0:
            return None
        return spec, node

    # -- encoding -------------------------------------------------------------------------------
    def encode(
        self, spec: FrameSpec, node_id: int, values: Mapping[str, float], counter: int
    ) -> tuple[can.Message, int]:
        """The protected frame for ``values`` (every payload signal of ``spec``), and how many were saturated."""
        frame_id = spec.frame_id(node_id)
        # E2E_CRC (0 until computed), E2E_Counter: every frame's first two signals (checked at load)
        encoded, saturated = spec.codec.encode_saturated([0, counter], values)
        payload = bytearray(encoded)
        payload[0] = e2e_crc(frame_id, encoded)  # E2E_CRC is byte 0 of every frame (start bit 0, 8 bits)
        return new_frame(frame_id, payload, spec.is_fd), saturated

    # -- decoding -------------------------------------------------------------------------------
    def decode(self, message: can.Message) -> DecodedFrame | None:
        """Decode a received frame; None (counted as rejected) if it is not a valid frame of this database."""
        try:
            if message.is_error_frame or message.is_remote_frame:
                return self._reject("not a data frame")
            if message.is_extended_id:
                return self._reject("extended id")
            found = self._by_id.get(message.arbitration_id)
            if found is None:
                return self._reject("unknown id")
            spec, node = found
            data = message.data
            if bool(message.is_fd) is not spec.is_fd:
                return self._reject("wrong format")
            if data is None or len(data) != spec.length:
                return self._reject("wrong length")
            # without choices a message decodes to {signal name: number}, as cantools' decode does
            values: dict[str, float] = spec.codec.decode(data)  # type: ignore[assignment]
            return DecodedFrame(spec, node, message.arbitration_id, int(values["E2E_Counter"]), values)
        except Exception:  # noqa: BLE001 - the decoder's promise is to never raise on input
            return self._reject("undecodable")

    def _reject(self, reason: str) -> DecodedFrame | None:
        """Count a rejected frame; None, for ``decode`` to return."""
        self.rejected += 1
        self.rejections[reason] += 1
        return None

    # -- tools ----------------------------------------------------------------------------------
    def network_database(self, node_ids: Iterable[int]) -> Database:
        """A cantools database with every node-addressed frame at its on-bus id for each of ``node_ids``.

        For plain cantools tools (``python -m cantools decode``, ``db.decode_message(id, data)``)
        on a recording. Copies are named ``<frame>_N<node>``.
        """
        messages = []
        for spec in self.specs.values():
            if not spec.node_addressed:
                messages.append(copy.deepcopy(spec.message))
                continue
            for node in sorted(set(node_ids)):
                clone = copy.deepcopy(spec.message)
                clone.frame_id = spec.frame_id(node)
                clone.name = f"{spec.name}_N{node}"
                messages.append(clone)
        database = Database(messages=messages, nodes=list(self.database.nodes), dbc_specifics=self.database.dbc)
        database.refresh()
        return database


@lru_cache(maxsize=None)
def default_protocol() -> Protocol:
    """The package's database, parsed once.

    Its ``rejected`` counters are shared by every user in the process; devices count their own.
    """
    return Protocol()
