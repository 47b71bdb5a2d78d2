"""Host and Origin checks of the live page and /metrics (runtime/service/web_guard.py)."""
from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avis.runtime.service.web_guard import HostGuard

LOOP = HostGuard.for_site("127.0.0.1", 28765)

#: Every form a red-team pass got through the old prefix check, and a few more.
REBINDING = ["127.0.0.1.rebind.attacker.example:28765", "127.attacker.example:28765", "[::1].evil:28765",
             "127.0.0.1 evil:28765", "127.0.0.1:28765@evil", "127.0.0.1:28765 ", " 127.0.0.1:28765",
             "127.0.0.2:28765", "127.0.0.1:8765", "127.0.0.1", "evil.example:28765", "localhost.:28765",
             "localhost:28765.evil", "127.0.0.1:28765\x00", "0x7f000001:28765", "2130706433:28765", ""]


@pytest.mark.parametrize("host", REBINDING)
def test_a_rebinding_host_is_refused(host):
    assert not LOOP.host_ok(host)


@pytest.mark.parametrize("host", ["127.0.0.1:28765", "localhost:28765", "LOCALHOST:28765", "[::1]:28765"])
def test_this_machine_s_names_are_accepted(host):
    assert LOOP.host_ok(host)


def test_origin_is_the_server_s_own_never_the_request_s_host():
    assert LOOP.origin_ok(None)  # curl, a script: no browser, no rebinding
    assert LOOP.origin_ok("http://127.0.0.1:28765") and LOOP.origin_ok("http://localhost:28765")
    for o in ("http://127.0.0.1.rebind.attacker.example:28765", "http://evil.example", "null",
              "https://127.0.0.1:28765", "http://127.0.0.1:28765/", "http://127.0.0.1"):
        assert not LOOP.origin_ok(o), o


def test_an_explicit_name_and_a_non_loopback_bind():
    g = HostGuard.for_site("192.0.2.7", 80, names=("lab-table.example.org",))
    assert g.host_ok("192.0.2.7") and g.host_ok("192.0.2.7:80") and g.host_ok("lab-table.example.org")
    assert not g.host_ok("localhost:80")  # not bound to loopback: not reachable as localhost
    assert g.origin_ok("http://lab-table.example.org") and not g.origin_ok("http://other.example")
    wild = HostGuard.for_site("0.0.0.0", 8765)
    assert wild.host_ok("127.0.0.1:8765") and not wild.host_ok("192.0.2.7:8765")  # names only when given
    v6 = HostGuard.for_site("::1", 9000)
    assert v6.host_ok("[::1]:9000") and v6.host_ok("localhost:9000") and not v6.host_ok("::1:9000")


@settings(max_examples=500, deadline=None)
@given(st.text(max_size=60))
def test_only_the_exact_names_pass_property(host):
    """Whatever the header holds, it passes only if it is one of the listed names (case aside)."""
    assert LOOP.host_ok(host) == (host.lower() in {"127.0.0.1:28765", "localhost:28765", "[::1]:28765"})


@settings(max_examples=300, deadline=None)
@given(prefix=st.sampled_from(["127.0.0.1", "localhost", "[::1]", "127.0.0.1:28765"]),
       suffix=st.text(min_size=1, max_size=30))
def test_a_trusted_name_with_anything_after_it_is_refused_property(prefix, suffix):
    host = prefix + suffix
    if host.lower() not in LOOP.hosts:
        assert not LOOP.host_ok(host)
        assert not LOOP.origin_ok("http://" + host)
