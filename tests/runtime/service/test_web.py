"""Addresses and options of the web process, and the metrics exposition, without a daemon."""
from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st
from prometheus_client.parser import text_string_to_metric_families

from avis.errors import InputError
from avis.runtime.service import metrics
from avis.runtime.service.web import AddressError, WebOptions, is_loopback, parse_address


@pytest.mark.parametrize("text,want", [
    ("127.0.0.1:8765", ("tcp", "127.0.0.1", 8765)),
    ("localhost:0", ("tcp", "localhost", 0)),
    ("[::1]:9000", ("tcp", "::1", 9000)),
    ("0.0.0.0:80", ("tcp", "0.0.0.0", 80)),
])
def test_addresses_parse(text, want):
    assert parse_address(text) == want


def test_unix_addresses_become_absolute(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert parse_address("unix:web.sock") == ("unix", str(tmp_path / "web.sock"))


@pytest.mark.parametrize("text,needle", [
    ("8765", "HOST:PORT"), (":8765", "HOST:PORT"), ("host:http", "port must be"), ("h:70000", "port must be"),
    ("[::1]9000", "IPv6"), ("unix:", "needs a path"),
])
def test_bad_addresses_name_the_option_and_the_problem(text, needle):
    with pytest.raises(AddressError) as exc:
        parse_address(text, "--metrics")
    assert needle in str(exc.value) and "--metrics" in str(exc.value)
    assert isinstance(exc.value, InputError)  # the CLI exits 2 with the message


@given(st.text(max_size=40))
def test_any_text_parses_or_raises_address_error(text):
    try:
        out = parse_address(text)
    except AddressError:
        return
    assert out[0] in ("tcp", "unix")
    if out[0] == "tcp":
        assert 0 <= out[2] <= 65535


@given(st.sampled_from(["127.0.0.1", "127.4.5.6", "localhost", "::1"]), st.integers(0, 65535))
def test_loopback_hosts_are_recognised(host, port):
    text = f"[{host}]:{port}" if ":" in host else f"{host}:{port}"
    assert is_loopback(parse_address(text))


def test_other_hosts_are_not_loopback():
    assert not is_loopback(("tcp", "0.0.0.0", 80)) and not is_loopback(("tcp", "lab-pc", 80))
    assert is_loopback(("unix", "/run/avis/web.sock"))


def test_options_refuse_what_cannot_work():
    with pytest.raises(AddressError, match="--no-socket"):
        WebOptions("127.0.0.1:8765").validate(None)
    with pytest.raises(AddressError, match="needs --web"):
        WebOptions(None, "127.0.0.1:9000", control=True).validate("/tmp/s")
    with pytest.raises(AddressError, match="both ask"):
        WebOptions("127.0.0.1:9000", "127.0.0.1:9000").validate("/tmp/s")
    assert WebOptions("127.0.0.1:0", "127.0.0.1:0").validate("/tmp/s")[0] == ("tcp", "127.0.0.1", 0)
    assert not WebOptions().wanted


STATUS = {"tick": 12000, "mode": "loop_shaping", "payload": {"payload": "default"}, "rate_hz": 2000.0,
          "uptime_s": 6.5, "fault": {"code": "saturation", "message": "m", "tick": 11000, "t_s": 5.5},
          "timing": {"overruns": 3, "skipped_slots": 5, "lateness_p50_us": 2.0, "lateness_p99_us": 40.0,
                     "max_lateness_us": 900.0, "exec_p50_us": 20.0, "exec_p99_us": 50.0, "max_exec_us": 80.0,
                     "period_std_us": None},
          "supervisor": {"faults_total": 2}, "limits": {"saturated_ticks": 7, "slewed_ticks": 1},
          "recording": None}


def _samples(body: bytes) -> dict:
    out = {}
    for fam in text_string_to_metric_families(body.decode()):
        for s in fam.samples:
            out[(s.name, tuple(sorted(s.labels.items())))] = s.value
    return out


def test_exposition_carries_the_counters_in_seconds_and_totals():
    import time

    m = _samples(metrics.exposition(lambda: (STATUS, time.monotonic(), {"lost_rows": 4})))
    assert m[("avis_up", ())] == 1.0
    assert m[("avis_ticks_total", ())] == 12000 and m[("avis_overruns_total", ())] == 3
    assert m[("avis_faults_total", ())] == 2 and m[("avis_saturated_ticks_total", ())] == 7
    assert m[("avis_fault_latched", (("code", "saturation"),))] == 1.0
    assert m[("avis_lateness_p99_seconds", ())] == pytest.approx(40e-6)
    assert math.isnan(m[("avis_period_std_seconds", ())])  # not measured yet: NaN, not 0
    assert m[("avis_mode_info", (("mode", "loop_shaping"), ("payload", "default")))] == 1.0
    assert m[("avis_stream_lost_rows_total", ())] == 4


def test_a_stale_snapshot_reports_down():
    m = _samples(metrics.exposition(lambda: (STATUS, 0.0, {})))
    assert m[("avis_up", ())] == 0.0
    m = _samples(metrics.exposition(lambda: (None, 0.0, {})))
    assert m[("avis_up", ())] == 0.0 and ("avis_ticks_total", ()) not in m


def test_avis_run_refuses_a_web_view_without_a_socket_with_exit_2(capsys):
    from avis.cli.main import main

    assert main(["run", "--no-socket", "--web"]) == 2
    assert "--no-socket" in capsys.readouterr().err
    assert main(["run", "--web", "nonsense"]) == 2
    assert "HOST:PORT" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["lab-pc", "lab-pc.example.org", "192.0.2.7", "[2001:db8::7]"])
def test_web_host_names_are_accepted(name):
    from avis.runtime.service.web import WebOptions

    WebOptions("127.0.0.1:0", None, False, (name,)).validate("/tmp/x.sock")


@pytest.mark.parametrize("name", ["evil:80", "a b", "x@y", "", "-lead", "a/b", "127.0.0.1:28765@evil"])
def test_web_host_names_that_are_not_names_are_refused(name):
    from avis.runtime.service.web import AddressError, WebOptions

    with pytest.raises(AddressError, match="--web-host"):
        WebOptions("127.0.0.1:0", None, False, (name,)).validate("/tmp/x.sock")
