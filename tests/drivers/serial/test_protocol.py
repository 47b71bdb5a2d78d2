"""The serial DAQ protocol: CRC-16, framing, and the stream decoder's resynchronisation."""
from __future__ import annotations

import pytest
from hypothesis import given, settings, strategies as st

from avis.drivers.serial import protocol as p


def test_crc16_check_value():
    assert p.crc16_ccitt(b"123456789") == 0x29B1  # CRC-16/CCITT-FALSE catalogue check value


def _crc16_table_loop(data: bytes, crc: int = 0xFFFF) -> int:
    """The table-driven CRC the module used before binascii.crc_hqx: the reference."""
    table = []
    for byte in range(256):
        c = byte << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021) & 0xFFFF if c & 0x8000 else (c << 1) & 0xFFFF
        table.append(c)
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ table[(crc >> 8) ^ b]
    return crc


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=200), init=st.integers(0, 0xFFFF), cut=st.integers(0, 200))
def test_crc16_equals_the_table_loop(data, init, cut):
    """Same output for any bytes, any start register, bytes / bytearray / memoryview, and a CRC
    continued over a split (the decoder passes a memoryview of its buffer)."""
    want = _crc16_table_loop(data, init)
    assert p.crc16_ccitt(data, init) == want
    assert p.crc16_ccitt(bytearray(data), init) == want
    assert p.crc16_ccitt(memoryview(bytearray(b"xx" + data))[2:], init) == want
    cut = min(cut, len(data))
    assert p.crc16_ccitt(data[cut:], p.crc16_ccitt(data[:cut], init)) == want


def test_layout_of_a_sensor_frame():
    f = p.encode_sensor(0x1234, [1.0, -1.0, 0, 0], [0.5, 0, 0, 0], overrange=0b1)
    assert f[:2] == b"\xA5\x5A" and f[2] == 33 and f[3:5] == b"\x34\x12" and f[5] == p.SENSOR
    assert len(f) == 6 + 33 + 2
    assert int.from_bytes(f[7:11], "little", signed=True) == 400000  # 1 m/s^2 / 2.5 um/s^2
    assert int.from_bytes(f[-2:], "little") == p.crc16_ccitt(f[2:-2])


def test_partial_frames_wait_for_the_rest():
    f = p.encode_command(7, [1.0, 2.0, 3.0, 4.0], True)
    dec = p.StreamDecoder()
    for i in range(len(f) - 1):
        dec.feed(f[i:i + 1])
        assert dec.next_frame() is None
    dec.feed(f[-1:])
    fr = dec.next_frame()
    assert fr.seq == 7 and p.decode_command(fr) == (True, (1.0, 2.0, 3.0, 4.0))
    assert dec.errors == 0


def test_a_corrupted_frame_is_dropped_and_the_next_one_found():
    a = bytearray(p.encode_heartbeat(1, True, False))
    b = p.encode_heartbeat(2, True, True)
    a[6] ^= 0x40
    dec = p.StreamDecoder()
    dec.feed(bytes(a) + b)
    fr = dec.next_frame()
    assert fr.seq == 2 and p.decode_heartbeat(fr) == (True, True)
    assert dec.crc_errors == 1 and dec.next_frame() is None


def test_oversized_payload_is_refused():
    with pytest.raises(ValueError, match="exceeds 64"):
        p.encode_frame(p.SENSOR, 0, bytes(65))


frames = st.builds(
    lambda kind, seq, vals, flag: {
        "sensor": lambda: p.encode_sensor(seq, vals[:4], vals[4:], flag),
        "status": lambda: p.encode_status(seq, flag & 3, flag, seq),
        "command": lambda: p.encode_command(seq, vals[:4], bool(flag & 1)),
        "heartbeat": lambda: p.encode_heartbeat(seq, bool(flag & 1), bool(flag & 2)),
    }[kind](),
    st.sampled_from(["sensor", "status", "command", "heartbeat"]), st.integers(0, 0xFFFF),
    st.lists(st.floats(-100, 100, allow_nan=False), min_size=8, max_size=8), st.integers(0, 255))


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=400), chunk=st.integers(1, 50))
def test_random_bytes_never_crash_and_every_frame_out_passes_its_checks(data, chunk):
    dec = p.StreamDecoder()
    out = []
    for i in range(0, len(data), chunk):
        dec.feed(data[i:i + chunk])
        while (fr := dec.next_frame()) is not None:
            out.append(fr)
    for fr in out:
        assert len(fr.payload) == p.PAYLOAD_SIZES[fr.msg_type]
        again = p.encode_frame(fr.msg_type, fr.seq, fr.payload)
        assert again in data  # only bytes that really formed a valid frame come out
    assert dec.buffered <= p.HEADER_SIZE + p.MAX_PAYLOAD + p.CRC_SIZE


@settings(max_examples=300, deadline=None)
@given(items=st.lists(st.tuples(frames, st.binary(max_size=60)), min_size=1, max_size=10),
       chunk=st.integers(1, 64))
def test_frames_between_garbage_are_all_recovered_in_order(items, chunk):
    stream = b"".join(g + f for f, g in items) + bytes(80)  # trailing bytes flush a false header
    sent = [f for f, _ in items]
    dec = p.StreamDecoder()
    got = []
    for i in range(0, len(stream), chunk):
        dec.feed(stream[i:i + chunk])
        while (fr := dec.next_frame()) is not None:
            got.append(p.encode_frame(fr.msg_type, fr.seq, fr.payload))
    it = iter(got)
    assert all(any(g == f for g in it) for f in sent), "a real frame was lost"
    if all(p.SYNC[:1] not in g for _, g in items):
        assert got == sent and dec.crc_errors == 0
