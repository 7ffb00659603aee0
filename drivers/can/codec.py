"""A frame codec compiled from a DBC message's signal definitions.

cantools encodes a frame through several layers per call (a signal dict per call, a conversion
object per signal, bitstruct formats for each byte order), which costs more than everything
else a frame goes through on a virtual bus. The frames of one DBC do not change while it is
loaded, so ``FrameCodec`` precomputes, per signal, what cantools works out each time: the bytes
it spans, least significant first (little-endian signals: ascending; big-endian ones:
descending), the shift of its lowest bit in the lowest of them, its bit mask and sign, and its
scale and offset as cantools' conversion applies them. Decoding a signal assembles its few bytes
into an integer, shifts and masks; encoding ORs the shifted raw value into those bytes. The
integers stay within a machine word for signals of up to 56 bits (the whole payload of an FD
frame read as one integer would not, and would cost a big-integer operation per signal).

The arithmetic is cantools' own, term for term, so that the bytes and the values are the same
ones, not merely close: encode ``round((value - offset) / scale)`` (``round(value)`` for an
identity conversion; cantools' divmod path for integer scale and offset), decode
``raw * scale + offset`` (the raw integer for an identity conversion). ``drivers.can.protocol``
checks every compiled frame against cantools when it loads the DBC (edge values of every signal),
and ``tests/test_can_codec.py`` against arbitrary values and payloads.

What is not compiled is refused (``CodecError``): float signals, multiplexed frames, signals of
more than 53 bits with an identity or integer conversion. The project's ``teleop.dbc`` has none
of them; a DBC with them would need cantools on the hot path again.

This module is compiled with mypyc (``teleop/native.py``); it imports no cantools: the signal
definitions come in as ``SignalLayout`` values (``drivers.can.protocol`` makes them).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

#: cantools' conversions (cantools.database.conversion.BaseConversion.factory), by what they compute
IDENTITY = 0  # scale 1, offset 0: the raw integer
LINEAR_INTEGER = 1  # integer scale and offset: integer arithmetic
LINEAR = 2  # anything else: float arithmetic

#: the longest signal with an integer conversion the codec encodes exactly: it takes values as
#: floats (exact integers up to 2**53), where cantools keeps an integer an integer
INTEGER_BITS_MAX = 53


def round_half_even(value: float) -> int:
    """``round(value)``: the nearest integer, ties to even; ``OverflowError`` for an infinity,
    ``ValueError`` for NaN. Compiled, ``math.floor`` of a float is C, where ``round`` is a call of the
    builtin (a tenth of a frame's encoding). ``value - low`` is exact: the fraction of a double."""
    low = math.floor(value)
    rest = value - low
    if rest > 0.5 or (rest == 0.5 and low & 1):
        return low + 1
    return low


class CodecError(ValueError):
    """A frame the compiled codec cannot encode the way cantools would."""


class SignalLayout:
    """Where one signal sits in its frame and how its value converts, as cantools defines them."""

    def __init__(
        self,
        name: str,
        start: int,
        length: int,
        big_endian: bool,
        signed: bool,
        kind: int,
        scale: float,
        offset: float,
        frame_length: int,
        minimum: float = -math.inf,
        maximum: float = math.inf,
    ) -> None:
        if length < 1 or kind not in (IDENTITY, LINEAR_INTEGER, LINEAR):
            raise CodecError(f"signal {name}: length {length}, conversion {kind}")
        if kind != LINEAR and length > INTEGER_BITS_MAX:
            raise CodecError(f"signal {name}: {length} bits with an integer conversion is not supported (values pass "
                             f"through a float here, exact to {INTEGER_BITS_MAX} bits; cantools keeps them integers)")
        self.name = name
        self.length = length
        self.big_endian = big_endian
        self.signed = signed
        self.kind = kind
        self.scale = scale
        self.offset = offset
        #: integer scale and offset, for LINEAR_INTEGER (cantools computes those in integers)
        self.int_scale = int(scale)
        self.int_offset = int(offset)
        #: the DBC's [min|max]: what ``FrameCodec.encode_saturated`` saturates to
        self.minimum = minimum
        self.maximum = maximum
        # The signal's lowest bit, counted in the payload read as one integer: a little-endian
        # one for a little-endian signal (the DBC's start bit), a big-endian one for a big-endian
        # signal, whose DBC start bit is its most significant bit numbered within its byte from
        # the least significant end (cantools' start_bit(): 0 is the msb of byte 0).
        if big_endian:
            msb_network = 8 * (start // 8) + (7 - start % 8)
            lowest = 8 * frame_length - msb_network - length
        else:
            lowest = start
        if lowest < 0 or lowest + length > 8 * frame_length:
            raise CodecError(f"signal {name}: bits outside the {frame_length}-byte frame")
        spanned = range(lowest // 8, (lowest + length - 1) // 8 + 1)  # bytes of the payload integer
        #: the payload bytes the signal spans, least significant first
        self.byte_indices: list[int] = [frame_length - 1 - k if big_endian else k for k in spanned]
        #: the signal's lowest bit within the least significant of them
        self.shift = lowest % 8
        self.mask = (1 << length) - 1
        self.raw_min = -(1 << (length - 1)) if signed else 0
        self.raw_max = (1 << (length - 1)) - 1 if signed else self.mask

    def to_raw(self, value: float) -> int:
        """The raw integer for a physical value, rounded as cantools rounds it. A raw value the
        signal's bits cannot carry raises ``OverflowError``, as cantools does."""
        kind = self.kind
        if kind == IDENTITY:
            raw = round_half_even(value)
        elif kind == LINEAR:
            raw = round_half_even((value - self.offset) / self.scale)
        else:  # cantools' LinearIntegerConversion: exact when the division is, else a float division
            shifted = value - self.int_offset
            quotient, remainder = divmod(shifted, self.int_scale)
            raw = round_half_even(quotient) if remainder == 0 else round_half_even(shifted / self.int_scale)
        if raw < self.raw_min or raw > self.raw_max:
            raise OverflowError(f"signal {self.name}: raw value {raw} out of range {self.raw_min}..{self.raw_max}")
        return raw

    def put(self, payload: list[int], value: float) -> None:
        """OR the signal's bits for a physical value into ``payload`` (one int per byte)."""
        bits = (self.to_raw(value) & self.mask) << self.shift
        for index in self.byte_indices:
            payload[index] |= bits & 0xFF
            bits >>= 8

    def get(self, payload: bytes) -> float | int:
        """The signal's physical value in ``payload``."""
        indices = self.byte_indices
        bits = 0
        for i in range(len(indices) - 1, -1, -1):
            bits = (bits << 8) | payload[indices[i]]
        raw = (bits >> self.shift) & self.mask
        if self.signed and raw > self.raw_max:
            raw -= self.mask + 1
        kind = self.kind
        if kind == IDENTITY:
            return raw
        if kind == LINEAR:
            return raw * self.scale + self.offset
        return raw * self.int_scale + self.int_offset


class FrameCodec:
    """Encodes and decodes one frame: its signals in DBC order, ``length`` bytes."""

    def __init__(self, name: str, length: int, signals: list[SignalLayout]) -> None:
        self.name = name
        self.length = length
        self.signals = signals
        self.names = [s.name for s in signals]

    def encode(self, values: list[float]) -> bytes:
        """The payload for physical ``values``, one per signal in DBC order, as cantools encodes them."""
        if len(values) != len(self.signals):
            raise CodecError(f"{self.name}: {len(values)} values for {len(self.signals)} signals")
        payload = [0] * self.length
        for signal, value in zip(self.signals, values):
            signal.put(payload, value)
        return bytes(payload)

    def encode_saturated(self, head: list[float], values: Mapping[str, float]) -> tuple[bytes, int]:
        """The payload for the first signals' values ``head`` (as they are) and every further
        signal's ``values[name]`` saturated to its [min|max]; and how many were saturated.
        A non-finite value cannot be saturated meaningfully: ``ValueError``."""
        signals = self.signals
        count = len(head)
        payload = [0] * self.length
        saturated = 0
        for i in range(len(signals)):
            signal = signals[i]
            if i < count:
                value = head[i]
            else:
                value = values[signal.name]
                lo = signal.minimum
                hi = signal.maximum
                if not lo <= value <= hi:  # also true for NaN
                    if not math.isfinite(value):
                        raise ValueError(f"{self.name}.{signal.name} = {value} is not finite")
                    saturated += 1
                    value = hi if value > hi else lo
            signal.put(payload, value)
        return bytes(payload), saturated

    def decode(self, data: bytes | bytearray) -> dict[str, float | int]:
        """{signal: physical value} of a payload of exactly ``length`` bytes (``CodecError`` otherwise),
        in DBC order, as cantools returns them."""
        if len(data) != self.length:
            raise CodecError(f"{self.name}: {len(data)} bytes, the frame has {self.length}")
        payload = data if isinstance(data, bytes) else bytes(data)  # compiled, indexing bytes is C
        values: dict[str, float | int] = {}
        for signal in self.signals:
            values[signal.name] = signal.get(payload)
        return values
