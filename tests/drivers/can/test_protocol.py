"""The CAN layout: DBC placement of checksum and counter, CRC-8, encode/decode, random frames."""
from __future__ import annotations

import can
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from avis.drivers.base import DriverTimeoutError, LinkFault
from avis.drivers.can import CanDriver, FrameError, crc8_j1850, load_database, load_layout
from avis.drivers.can.protocol import checksum_ok, signal_limit

LAYOUTS = [load_layout("classic", True), load_layout("classic", False), load_layout("fd", True)]


def test_crc8_check_value_and_single_bit_errors():
    assert crc8_j1850(b"123456789") == 0x4B  # CRC-8/SAE-J1850 catalogue check value
    spec = load_layout().sensors[0]
    good = spec.encode({"Counter": 3, "Accel1": 0.5, "Accel2": -0.25, "OverRange1": 0, "OverRange2": 0})
    assert checksum_ok(spec, good)
    # A CRC detects every single-bit error: flip each bit of the frame in turn.
    for bit in range(8 * len(good)):
        bad = bytearray(good)
        bad[bit // 8] ^= 1 << (bit % 8)
        assert not checksum_ok(spec, bad), bit


def test_every_message_has_checksum_in_byte0_and_counter_in_bits_8_to_11():
    db = load_database()
    assert {m.name for m in db.messages} >= {"AMP_HEARTBEAT", "AMP_CMD_12", "AMP_CMD_34", "FD_CMD", "ACCEL_12",
                                            "ACCEL_34", "FLOOR_12", "FLOOR_34", "FD_SENSORS", "AMP_STATUS"}
    for m in db.messages:
        cs, ctr = m.get_signal_by_name("Checksum"), m.get_signal_by_name("Counter")
        assert (cs.start, cs.length, ctr.start, ctr.length) == (0, 8, 8, 4)


def test_channels_resolution_is_24_bits():
    for layout in LAYOUTS:
        for spec in (*layout.sensors, *layout.commands):
            for sig, _, _ in spec.channels:
                assert spec.message.get_signal_by_name(sig).length == 24


def test_frame_on_the_wrong_id_fails_its_checksum():
    a, b = load_layout().sensors[:2]
    data = a.encode({"Counter": 1, "Accel1": 1.0, "Accel2": 2.0, "OverRange1": 0, "OverRange2": 0})
    assert checksum_ok(a, data) and not checksum_ok(b, data)
    with pytest.raises(FrameError, match="ACCEL_34.*checksum"):
        b.decode(data)
    with pytest.raises(FrameError, match="3 bytes, expected 8"):
        a.decode(data[:3])


def test_unknown_layout_is_an_error():
    with pytest.raises(ValueError, match="unknown CAN layout 'can3'"):
        load_layout("can3")


@settings(max_examples=200, deadline=None)
@given(values=st.lists(st.floats(-20.9, 20.9, allow_nan=False), min_size=8, max_size=8),
       counter=st.integers(0, 15), layout=st.sampled_from(LAYOUTS))
def test_round_trip_within_half_an_lsb(values, counter, layout):
    for spec in layout.sensors:
        sent = {"Counter": counter, **{n: 0 for n, _, _ in spec.flags}}
        for i, (sig, _, _) in enumerate(spec.channels):
            sent[sig] = values[i]
        got = spec.decode(spec.encode(dict(sent)))
        assert got["Counter"] == counter
        lsb = spec.message.get_signal_by_name(spec.channels[0][0]).scale
        for sig, _, _ in spec.channels:
            assert abs(got[sig] - sent[sig]) <= lsb / 2 + 1e-12


@settings(max_examples=200, deadline=None)
@given(data=st.binary(min_size=0, max_size=64), layout=st.sampled_from(LAYOUTS))
def test_random_bytes_are_rejected_unless_their_checksum_holds(data, layout):
    for spec in layout.sensors + layout.commands:
        try:
            values = spec.decode(data)
        except FrameError:
            continue
        # Accepted: then it really is a frame of this id (length and CRC right).
        assert len(data) == spec.length and checksum_ok(spec, data)
        assert 0 <= values["Counter"] <= 15


_ALL_SPECS = {s.name: s for lay in LAYOUTS for s in (*lay.sensors, *lay.commands, lay.heartbeat, lay.status)}


def test_every_message_of_the_dbc_has_compiled_bit_fields():
    """The hot path's decoder covers every message (none falls back to cantools)."""
    assert all(s.fields is not None for s in _ALL_SPECS.values())
    names = {m.name for m in load_database().messages}
    assert names == {s.name for s in _ALL_SPECS.values()}


@settings(max_examples=300, deadline=None)
@given(name=st.sampled_from(sorted(_ALL_SPECS)), payload=st.binary(min_size=64, max_size=64))
def test_bit_field_decode_equals_cantools(name, payload):
    """Same keys, same values, same types (int or float) as cantools' own decode, for any bytes
    of the frame's length with a valid checksum (the decode's only accepted input)."""
    from avis.drivers.can.protocol import seal

    spec = _ALL_SPECS[name]
    data = bytes(seal(spec, bytearray(payload[:spec.length])))
    got = spec.decode(data)
    want = spec.message.decode(data, decode_choices=False, scaling=True)
    assert list(got) == list(want)
    for k in want:
        assert type(got[k]) is type(want[k]) and got[k] == want[k], k


@settings(max_examples=300, deadline=None)
@given(name=st.sampled_from(sorted(_ALL_SPECS)), unit=st.lists(st.floats(-1.2, 1.2, allow_nan=False), min_size=16,
                                                                max_size=16))
def test_bit_field_encode_equals_cantools(name, unit):
    """The same bytes as cantools' encode for values across (and a little beyond) each signal's
    DBC range; beyond a field's bits the encode is cantools' own (whatever it does there)."""
    from avis.drivers.can.protocol import seal

    spec = _ALL_SPECS[name]
    values = {}
    for u, sig in zip(unit, spec.message.signals):
        lo, hi = float(sig.minimum), float(sig.maximum)
        v = lo + (u + 1.0) / 2.0 * (hi - lo)
        values[sig.name] = v if sig.scale != 1 else int(round(v))
    try:
        want = bytes(seal(spec, bytearray(spec.message.encode(dict(values, Checksum=0), scaling=True, padding=False,
                                                              strict=False))))
    except Exception as exc:  # out of the field's bits: the fast path must fail the same way
        with pytest.raises(type(exc)):
            spec.encode(dict(values))
        return
    assert bytes(spec.encode(dict(values))) == want


_SENSOR_IDS = [s.frame_id for s in load_layout().sensors]


@st.composite
def traffic(draw):
    """Frames on the bus: valid sensor frames with any counter, random bytes, error frames."""
    layout = load_layout()
    msgs = []
    for _ in range(draw(st.integers(1, 12))):
        kind = draw(st.sampled_from(["valid", "random", "error"]))
        if kind == "error":
            msgs.append(can.Message(is_error_frame=True))
            continue
        spec = layout.sensors[draw(st.integers(0, len(layout.sensors) - 1))]
        if kind == "valid":
            v = {"Counter": draw(st.integers(0, 15)), **{n: 0 for n, _, _ in spec.flags}}
            v.update({n: draw(st.floats(-20, 20, allow_nan=False)) for n, _, _ in spec.channels})
            data = bytes(spec.encode(v))
        else:
            data = draw(st.binary(min_size=0, max_size=8))
        msgs.append(can.Message(arbitration_id=draw(st.sampled_from(_SENSOR_IDS + [spec.frame_id, 0x7FF])),
                                is_extended_id=False, data=data))
    return msgs


@settings(max_examples=60, deadline=None)
@given(msgs=traffic())
def test_driver_uses_nothing_that_fails_its_checks(msgs):
    layout = load_layout()
    drv = CanDriver(rate_hz=1000, settings={"interface": "virtual", "channel": "hyp", "read_timeout_s": 0.001})
    peer = can.Bus(interface="virtual", channel="hyp")
    try:
        drv.activate()
        for m in msgs:
            peer.send(m)
        accepted = {}
        for m in msgs:
            spec = layout.by_id.get(m.arbitration_id)
            if m.is_error_frame or spec is None or spec not in layout.sensors or not checksum_ok(spec, m.data):
                continue
            for sig, ch, kind in spec.channels:
                accepted.setdefault((kind, ch), set()).add(spec.decode(m.data)[sig])
        try:
            frame = drv.read()
        except DriverTimeoutError:
            return
        if not accepted:  # what arrived failed its checks: flagged, nothing usable
            assert not frame.valid.any() and frame.link_faults & LinkFault.MISSING
            assert frame.link_faults & (LinkFault.CORRUPT | LinkFault.BUS_ERROR | LinkFault.STALE | LinkFault.REORDERED)
            return
        for ch in range(4):
            if frame.valid[ch]:
                assert frame.accel_m_per_s2[ch] in accepted.get(("accel", ch), set())
        if any(m.is_error_frame for m in msgs[:1]):
            assert frame.link_faults & LinkFault.BUS_ERROR
    finally:
        drv.close()
        peer.shutdown()


def test_force_limit_is_the_dbc_range():
    spec = load_layout().commands[0]
    lo, hi = signal_limit(spec, "Force1")
    assert lo == pytest.approx(-33.554432) and hi == pytest.approx(33.554428)
    assert np.isclose(spec.message.get_signal_by_name("Force1").scale, 4e-6)
