"""The E2E protection against an independent statement of it, not against itself.

The older tests encode and check frames with the same ``e2e_crc``, so a CRC that covered the data
id wrongly would still agree with itself. Here the CRC is computed bit by bit from its catalogue
definition (CRC-8 SAE J1850: polynomial 0x1D, initial value 0xFF, final XOR 0xFF) over the data id
(low byte, high byte) and the payload after byte 0, as the module's docstring and AUTOSAR E2E
profile 1 (data-id mode "both") say; the table is rebuilt and compared entry by entry; and the
checker's edges: a 2-byte frame (SYNC), an age exactly at the staleness limit, gaps that add up.

Written against the mutation check (benchmarks/mutation.py).
"""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.can import e2e
from drivers.can.e2e import E2EChecker, RxStatus, crc8_sae_j1850, e2e_crc
from drivers.can.protocol import default_protocol

P = default_protocol()


def _bitwise_crc8_j1850(data: bytes, init: int = 0xFF, xorout: int = 0xFF) -> int:
    crc = init
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ xorout


def _frame(data_id: int, body: bytes) -> bytearray:
    """A frame whose byte 0 is its E2E CRC, computed independently."""
    return bytearray([_bitwise_crc8_j1850(bytes([data_id & 0xFF, data_id >> 8]) + body)]) + body


def test_the_table_is_crc8_sae_j1850_entry_by_entry():
    # entry b: the register after shifting in byte b from 0, without the initial value or final XOR
    table = e2e._crc8_table(0x1D)
    assert table == tuple(_bitwise_crc8_j1850(bytes([b]), init=0, xorout=0) for b in range(256))
    assert table == e2e._SAE_J1850


@settings(max_examples=300, deadline=None)
@given(data_id=st.integers(0, 0x7FF), body=st.binary(min_size=1, max_size=63))
def test_e2e_crc_covers_the_data_id_low_then_high_byte_and_the_payload_after_byte_0(data_id, body):
    payload = bytes([0xA5]) + body  # byte 0 (the CRC's own place) is not covered
    expected = _bitwise_crc8_j1850(bytes([data_id & 0xFF, data_id >> 8]) + body)
    assert e2e_crc(data_id, payload) == expected
    assert crc8_sae_j1850(bytes([data_id & 0xFF, data_id >> 8]) + body) == expected


def test_known_answers():
    assert _bitwise_crc8_j1850(b"123456789") == 0x4B  # the catalogue's check value: the reference is right
    # RobotState_X of node 1 (id 0x201): the high byte 0x02 is covered too
    assert e2e_crc(0x201, b"\x00\x03\x10\x20\x30\x40\x50\x60") == _bitwise_crc8_j1850(b"\x01\x02\x03\x10\x20\x30\x40\x50\x60")
    assert e2e_crc(0x201, b"\x00\x03") != e2e_crc(0x101, b"\x00\x03")  # ids that differ only in the high byte


def test_every_frame_of_the_dbc_carries_the_independently_computed_crc():
    for name in sorted(P.specs):
        spec = P.spec(name)
        node = 7 if spec.node_addressed else 0
        message, _ = P.encode(spec, node, dict.fromkeys(spec.signals, 0.0), counter=5)
        data = bytes(message.data)
        assert data[0] == _bitwise_crc8_j1850(bytes([message.arbitration_id & 0xFF, message.arbitration_id >> 8]) + data[1:]), name


def test_a_two_byte_frame_is_checked_like_any_other():
    # SYNC is 2 bytes: the CRC and the counter
    message, _ = P.encode(P.spec("Sync"), 0, {}, counter=1)
    assert len(message.data) == 2
    checker = E2EChecker()
    assert checker.check(message.arbitration_id, message.data, 1, 0.0) is RxStatus.OK
    two = _frame(0x080, b"\x02")
    assert checker.check(0x080, two, 2, 0.0) is RxStatus.OK
    assert checker.check(0x080, two[:1], 3, 0.0) is RxStatus.CORRUPTED  # a CRC alone covers nothing


def test_a_frame_exactly_as_old_as_the_limit_is_not_stale():
    checker = E2EChecker(staleness_limit_s=0.005)
    frame = _frame(0x201, b"\x00" * 7)
    assert checker.check(0x201, frame, 0, age_s=0.005) is RxStatus.OK  # "longer than" the limit is stale
    assert checker.check(0x201, frame, 1, age_s=0.0050001) is RxStatus.STALE


def test_missing_frames_add_up_over_gaps_and_rejections_are_counted_each():
    checker = E2EChecker()
    frame = _frame(0x201, b"\x00" * 7)
    statuses = [checker.check(0x201, frame, c, 0.0) for c in (0, 3, 4, 9, 1)]
    assert statuses == [RxStatus.OK, RxStatus.LOST, RxStatus.OK, RxStatus.LOST, RxStatus.LOST]
    assert checker.missing == 2 + 4 + 7  # 1-2, 5-8, 10-15 and 0 (the counter wraps)
    for _ in range(3):
        checker.count_rejected()
    assert checker.counts[RxStatus.REJECTED] == 3
    checker.reset()
    assert checker.check(0x201, frame, 7, 0.0) is RxStatus.OK  # after reset: a new sequence


def test_counter_source_counts_every_id_from_zero_and_wraps_at_16():
    source = e2e.CounterSource()
    assert [source.next(0x201) for _ in range(18)] == [*range(16), 0, 1]
    assert [source.next(0x202) for _ in range(2)] == [0, 1]
