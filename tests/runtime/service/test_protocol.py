"""The control-socket protocol: every request is validated, and nothing but ProtocolError escapes."""
from __future__ import annotations

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avis.runtime.excitation import ExcitationSpec
from avis.runtime.service.protocol import COMMANDS, MAX_LINE_BYTES, ProtocolError, encode, parse_request

_json = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=16),
    lambda c: st.lists(c, max_size=5) | st.dictionaries(st.text(max_size=10), c, max_size=5), max_leaves=12)
_keys = st.sampled_from(["cmd", "mode", "path", "action", "kind", "channels", "level_N", "f_lo_hz", "f_hi_hz",
                         "duration_s", "period_s", "seed", "id", "dir", "x"])


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_arbitrary_bytes_give_a_request_or_a_protocol_error(data):
    try:
        req = parse_request(data)
    except ProtocolError as exc:
        assert str(exc)
    else:
        assert req.cmd in COMMANDS


@settings(max_examples=200, deadline=None)
@given(st.dictionaries(_keys, _json, max_size=6), st.sampled_from(sorted(COMMANDS) + ["bogus"]))
def test_structured_junk_is_rejected_with_a_reason_or_fully_validated(obj, cmd):
    obj = dict(obj, cmd=cmd)
    try:
        line = json.dumps(obj)
    except ValueError:
        return
    try:
        req = parse_request(line)
    except ProtocolError as exc:
        assert str(exc)
        return
    # accepted: then every argument was of the right type and in range
    assert req.cmd == cmd
    if cmd == "excitation" and req.args["action"] == "start":
        assert isinstance(req.args["spec"], ExcitationSpec)
    if cmd == "mode":
        assert req.args["mode"] in ("passive", "loop_shaping", "pole_placement", "lqg")


@pytest.mark.parametrize("line,needle", [
    ('{"cmd": "status", "x": 1}', "takes no arguments"),
    ('{"cmd": "mode", "mode": 3}', "'mode' must be a non-empty string"),
    ('{"cmd": "excitation", "action": "start", "kind": "random", "channels": [1, 1], "level_N": 1}', "twice"),
    ('{"cmd": "excitation", "action": "start", "kind": "random", "channels": [1], "level_N": -1}', "> 0"),
    ('{"cmd": "excitation", "action": "start", "kind": "random", "channels": [1], "level_N": NaN}', "finite"),
    ('{"cmd": "excitation", "action": "start", "kind": "random", "channels": [1], "level_N": 1, "f_lo_hz": 50,'
     ' "f_hi_hz": 10}', "below"),
    ('{"cmd": "excitation", "action": "start", "channels": [1], "level_N": 1}', "needs 'kind'"),
    ('{"cmd": "excitation", "action": "pause"}', "must be one of start, stop"),
    ('{"cmd": "recording", "action": "stop", "dir": "/tmp"}', "unknown recording argument"),
    ('{"cmd": "status", "id": [1]}', "'id'"),
    ('"status"', "JSON object"),
    ("", "malformed JSON"),
])
def test_specific_bad_requests_name_the_problem(line, needle):
    with pytest.raises(ProtocolError, match=needle.replace("(", r"\(")):
        parse_request(line)


def test_valid_requests_and_ids():
    r = parse_request(b'{"cmd": "excitation", "action": "start", "kind": "multisine", "channels": [2, 4], '
                      b'"level_N": 0.5, "f_lo_hz": 5, "f_hi_hz": 80, "identify": false, "id": 7}')
    assert r.id == 7 and r.args["spec"].channels == (2, 4) and r.args["spec"].kind == "multisine"
    assert parse_request('{"cmd": "mode", "mode": "lqg"}').args == {"mode": "lqg"}
    # the old name of the LQG mode stays accepted and selects the LQG design
    assert parse_request('{"cmd": "mode", "mode": "observer"}').args == {"mode": "lqg"}
    assert parse_request('{"cmd": "recording", "action": "start", "dir": "x"}').args == {"action": "start", "dir": "x"}


def test_overlong_and_deeply_nested_requests_are_refused():
    with pytest.raises(ProtocolError, match="longer"):
        parse_request(b"{" + b" " * MAX_LINE_BYTES + b"}")
    with pytest.raises(ProtocolError):
        parse_request("[" * 100000 + "]" * 100000)


def test_replies_are_strict_json_lines():
    line = encode({"ok": True, "x": float("nan"), "y": [float("inf"), 1.5]})
    assert line.endswith(b"\n") and json.loads(line) == {"ok": True, "x": None, "y": [None, 1.5]}


def test_duplicate_keys_and_huge_numbers_are_refused():
    with pytest.raises(ProtocolError, match='key "cmd" appears twice'):
        parse_request('{"cmd": "status", "cmd": "shutdown"}')
    with pytest.raises(ProtocolError, match="appears twice"):
        parse_request('{"cmd": "excitation", "action": "start", "kind": "random", "channels": [1], '
                      '"level_N": 1, "level_N": 900}')
    for number in ("9" * 5000, "1" + "0" * 60 + ".5", "1e" + "9" * 50):
        with pytest.raises(ProtocolError, match="number longer than"):
            parse_request('{"cmd": "status", "id": %s}' % number)


_token = st.sampled_from(['{', '}', '[', ']', ',', ':', '"cmd"', '"status"', '"mode"', '"lqg"', '"id"', '1', '-0.5e3',
                          '9' * 50, 'NaN', 'Infinity', 'true', 'null', '"\\u0000"', ' ', '"cmd":"shutdown"'])


@settings(max_examples=400, deadline=200)  # deadline: no request may take long to refuse
@given(st.lists(_token, max_size=40).map("".join), st.binary(max_size=40))
def test_fuzz_json_shaped_lines_give_a_request_or_a_protocol_error_quickly(text, tail):
    """Lines built from JSON's own tokens (the parser's corners, unlike random bytes), with
    random bytes appended: a validated request or a ProtocolError, each in bounded time."""
    for line in (text.encode(), text.encode() + tail):
        try:
            req = parse_request(line)
        except ProtocolError as exc:
            assert str(exc)
        else:
            assert req.cmd in COMMANDS
            assert json.dumps(req.args, default=str)


def test_recording_stop_names_what_it_stops():
    from avis.runtime.service.protocol import parse_request

    assert parse_request('{"cmd": "recording", "action": "stop", "prefix": "avis_1"}').args == \
        {"action": "stop", "prefix": "avis_1"}
    assert parse_request('{"cmd": "recording", "action": "stop", "target": "archive"}').args == \
        {"action": "stop", "target": "archive"}
    for bad, why in (('{"cmd": "recording", "action": "stop", "target": "all"}', "must be one of"),
                     ('{"cmd": "recording", "action": "stop", "prefix": "a", "target": "archive"}', "not both"),
                     ('{"cmd": "recording", "action": "start", "prefix": "a"}', "unknown recording argument")):
        with pytest.raises(ProtocolError, match=why):
            parse_request(bad)
