"""Encode and decode the frames of ``teleop.dbc`` through cantools, with E2E protection.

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
import math
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import NamedTuple, cast

import can
import cantools
from cantools.database.can import Database, Message

from drivers.can.e2e import e2e_crc

DBC_PATH = Path(__file__).with_name("teleop.dbc")
NODE_ID_MIN, NODE_ID_MAX = 1, 31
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
    #: (signal, min, max) per payload signal, for the encoder's hot path
    bounds: tuple[tuple[str, float, float], ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "bounds", tuple((s, *self.limits[s]) for s in self.signals))

    def frame_id(self, node_id: int) -> int:
        if not self.node_addressed:
            return self.base_id
        if not NODE_ID_MIN <= node_id <= NODE_ID_MAX:
            raise ValueError(f"node id {node_id} out of range {NODE_ID_MIN}..{NODE_ID_MAX}")
        return self.base_id + node_id


class Frame(can.Message):
    """A ``can.Message`` that python-can's virtual bus can copy cheaply; on any other interface just a Message.

    ``VirtualBus.send`` deep-copies every frame once per receiving endpoint, and
    ``Message.__deepcopy__`` sends the data bytearray and the channel through ``copy.deepcopy``
    (a ``__reduce_ex__`` round trip for the bytearray), which cost more than encoding the frame.
    This makes the same copy directly: a fresh data buffer, every other field as it is (they are
    numbers, flags and the channel name or number, all immutable; any other channel is deep-copied).
    The copy is a plain ``can.Message``, as ``Message.__deepcopy__`` returns.
    """

    __slots__ = ()

    def __deepcopy__(self, memo: dict[int, object] | None) -> can.Message:
        copy_ = _new_message(can.Message)
        copy_.timestamp = self.timestamp
        copy_.arbitration_id = self.arbitration_id
        copy_.is_extended_id = self.is_extended_id
        copy_.is_remote_frame = self.is_remote_frame
        copy_.is_error_frame = self.is_error_frame
        channel = self.channel
        copy_.channel = channel if channel is None or type(channel) in (str, int) else copy.deepcopy(channel, memo)
        copy_.dlc = self.dlc
        copy_.data = bytearray(self.data)
        copy_.is_fd = self.is_fd
        copy_.is_rx = self.is_rx
        copy_.bitrate_switch = self.bitrate_switch
        copy_.error_state_indicator = self.error_state_indicator
        return copy_


_new_message = object.__new__  # a Message without running __init__: __deepcopy__ sets every slot


class DecodedFrame(NamedTuple):
    """One decoded frame. A named tuple: immutable, and several times cheaper to make than a
    frozen dataclass (whose ``__init__`` goes through ``object.__setattr__`` per field), which
    counts at one per received frame."""

    spec: FrameSpec
    node_id: int
    arbitration_id: int
    counter: int
    values: dict[str, float]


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
                limits={s.name: (float(s.minimum), float(s.maximum)) for s in payload},  # type: ignore[arg-type]
                cycle_time_s=(message.cycle_time or 0) / 1000.0,
                message=message,
            )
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
        data: dict[str, float] = {"E2E_CRC": 0, "E2E_Counter": counter}
        saturated = 0
        for name, lo, hi in spec.bounds:
            value = values[name]
            if not lo <= value <= hi:  # also true for NaN
                if not math.isfinite(value):
                    raise ValueError(f"{spec.name}.{name} = {value} is not finite")
                saturated += 1
                value = hi if value > hi else lo
            data[name] = value
        frame_id = spec.frame_id(node_id)
        payload = bytearray(spec.message.encode(data, strict=False))
        payload[0] = e2e_crc(frame_id, payload)  # E2E_CRC is byte 0 of every frame (start bit 0, 8 bits)
        message = Frame(
            arbitration_id=frame_id,
            data=payload,
            is_extended_id=False,
            is_fd=spec.is_fd,
            bitrate_switch=spec.is_fd,
            check=False,
        )
        return message, saturated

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
            # without choices a message decodes to {signal name: number}
            values = cast("dict[str, float]", spec.message.decode(bytes(data), decode_choices=False, scaling=True))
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
