"""The EPICS options, the PV list, and the IOC over loopback without a daemon (read-only
puts refused, a daemon that does not answer shown as such, puts validated before they are sent)."""
from __future__ import annotations

import asyncio
import re
import threading
import time
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as hst

from avis.runtime.service.epics import EpicsOptionError, EpicsOptions, check_prefix
from tests.ca_loopback import ca_env

REPO = Path(__file__).resolve().parents[3]


@pytest.mark.parametrize("text", ["AVIS:", "LAB:T1:", "avis-table_2.", "X"])
def test_prefixes_that_are_pv_names_are_accepted(text):
    assert check_prefix(text) == text


@pytest.mark.parametrize("text, needle", [("", "needs a PV prefix"), ("AVIS TABLE:", "' ' is not allowed"),
                                          ("A" * 41, "at most 40"), ("AVIS:\n", "'\\n' is not allowed"),
                                          ("AVIS{1}", "'{' is not allowed")])
def test_bad_prefixes_name_the_option_and_the_character(text, needle):
    with pytest.raises(EpicsOptionError) as exc:
        check_prefix(text)
    assert needle in str(exc.value) and "--epics" in str(exc.value)


@given(hst.text(max_size=60))
def test_any_text_is_a_prefix_or_refused_clearly(text):
    try:
        assert check_prefix(text) == text
    except EpicsOptionError as exc:
        assert "--epics" in str(exc)
    else:
        assert 1 <= len(text) <= 40 and re.fullmatch(r"[A-Za-z0-9_:.\-\[\]<>;]+", text)


def test_options_refuse_what_cannot_work():
    with pytest.raises(EpicsOptionError, match="needs --epics"):
        EpicsOptions(None, control=True).validate("/tmp/s")
    with pytest.raises(EpicsOptionError, match="--no-socket"):
        EpicsOptions("AVIS:").validate(None)
    EpicsOptions("AVIS:", control=True).validate("/tmp/s")
    assert not EpicsOptions().wanted and EpicsOptions("A:").wanted


def test_avis_run_refuses_bad_epics_options_with_exit_2(capsys):
    from avis.cli.main import main

    assert main(["run", "--epics-control"]) == 2
    assert "--epics-control needs --epics" in capsys.readouterr().err
    assert main(["run", "--epics", "A B"]) == 2
    assert "not allowed in a PV name" in capsys.readouterr().err


def test_every_pv_is_documented_with_its_units():
    pytest.importorskip("caproto")
    from avis.runtime.service.epics_ioc import PVS

    doc = (REPO / "docs" / "runtime.md").read_text()
    rows = {m.group(1): m.group(2) for m in re.finditer(r"^\| `(?:PREFIX)?([A-Z0-9:_]+)` \| ([^|]*)\|", doc, re.M)}
    missing = [p.suffix for p in PVS if p.suffix not in rows]
    assert not missing, f"docs/runtime.md lacks {missing}"
    for p in PVS:
        if p.units:
            assert p.units in rows[p.suffix], (p.suffix, p.units, rows[p.suffix])


@pytest.fixture
def loopback_ca(monkeypatch):
    """Channel Access on 127.0.0.1 at free ports, for the server and the client of this test."""
    for k, v in ca_env().items():
        monkeypatch.setenv(k, v)


class _Served:
    """An Ioc whose daemon is absent, served with its status poll in a thread of its own."""

    def __init__(self, tmp_path: Path, control: bool) -> None:
        from avis.runtime.service.epics_ioc import Ioc
        from avis.runtime.service.web_tap import StreamTap

        self.tap = StreamTap(2000.0, True)
        self.ioc = Ioc(str(tmp_path / "absent.sock"), self.tap.spec, "UT:", control)
        self._started = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True)
        self._thread.start()
        assert self._started.wait(10), "the CA server did not start"

    async def _main(self) -> None:
        from caproto.asyncio.server import Context

        self._loop, self._stop = asyncio.get_running_loop(), asyncio.Event()
        ctx = Context(self.ioc.pvdb)

        async def hook(_lib):
            self._started.set()

        tasks = [asyncio.create_task(ctx.run(startup_hook=hook)), asyncio.create_task(self.ioc.poll_status())]
        await self._stop.wait()
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)

    def close(self) -> None:
        assert self._loop is not None and self._stop is not None
        self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(10)
        self.tap.close()


def test_read_only_ioc_refuses_every_put_and_shows_an_absent_daemon(tmp_path, loopback_ca):
    ca = pytest.importorskip("caproto.sync.client")
    from caproto import AlarmSeverity, AlarmStatus, ErrorResponseReceived

    served = _Served(tmp_path, control=False)
    ioc = served.ioc
    try:
        for pv, data in (("MODE", "loop_shaping"), ("FAULT:RESET", 1), ("EXC:START", 1), ("EXC:LEVEL", 5.0)):
            with pytest.raises(ErrorResponseReceived, match="cannot write|NOWTACCESS|write"):
                ca.write("UT:" + pv, data, notify=True, timeout=5, repeater=False)
        assert ioc.ch["MODE"].value == "" and ioc.ch["EXC:LEVEL"].value == 1.0  # nothing changed
        # No daemon on the socket: UP is 0 with a COMM alarm, the status PVs are INVALID.
        for _ in range(50):
            r = ca.read("UT:UP", data_type="time", timeout=5, repeater=False)
            if r.metadata.status == AlarmStatus.COMM:
                break
            time.sleep(0.1)
        assert r.data[0] == 0 and r.metadata.status == AlarmStatus.COMM
        m = ca.read("UT:LOOP:TICK", data_type="time", timeout=5, repeater=False)
        assert m.metadata.severity == AlarmSeverity.INVALID_ALARM
    finally:
        served.close()


def test_puts_are_validated_before_anything_is_sent(tmp_path, loopback_ca):
    ca = pytest.importorskip("caproto.sync.client")
    from caproto import ErrorResponseReceived

    served = _Served(tmp_path, control=True)
    try:
        with pytest.raises(ErrorResponseReceived, match="must be one of"):
            ca.write("UT:MODE", "bogus", notify=True, timeout=5, repeater=False)
        ca.write("UT:EXC:LEVEL", -3.0, notify=True, timeout=5, repeater=False)  # kept; checked when used
        with pytest.raises(ErrorResponseReceived, match=r"level_N.{1,4} must be > 0"):
            ca.write("UT:EXC:START", 1, notify=True, timeout=5, repeater=False)
        # A valid request reaches the socket, which is absent here: refused, naming it.
        with pytest.raises(ErrorResponseReceived, match="control socket"):
            ca.write("UT:MODE", "passive", notify=True, timeout=5, repeater=False)
        msg = bytes(ca.read("UT:CMD:MSG", timeout=5, repeater=False).data).rstrip(b"\0").decode()
        assert msg.startswith("MODE: refused: control socket")
        ca.write("UT:FAULT:RESET", 0, notify=True, timeout=5, repeater=False)  # the idle value: nothing to do
    finally:
        served.close()


def test_interfaces_other_than_loopback_count_as_exposed(monkeypatch):
    from avis.runtime.service.epics import interfaces_exposed

    monkeypatch.delenv("EPICS_CAS_INTF_ADDR_LIST", raising=False)
    assert interfaces_exposed()  # caproto's default: every interface
    for value, exposed in (("127.0.0.1", False), ("127.0.0.1 ::1", False), ("127.0.0.1 192.0.2.4", True),
                           ("0.0.0.0", True), ("lab-pc", True)):
        monkeypatch.setenv("EPICS_CAS_INTF_ADDR_LIST", value)
        assert interfaces_exposed() is exposed, value


def test_an_interface_that_cannot_be_bound_is_reported_not_served(tmp_path, loopback_ca, monkeypatch):
    pytest.importorskip("caproto")
    import os

    from avis.runtime.service.epics_ioc import serve
    from avis.runtime.service.web_tap import StreamTap

    monkeypatch.setenv("EPICS_CAS_INTF_ADDR_LIST", "192.0.2.1")  # TEST-NET-1: never this machine's
    tap = StreamTap(2000.0, True)
    reports: list[dict] = []
    try:
        asyncio.run(asyncio.wait_for(serve(str(tmp_path / "absent.sock"), tap.spec, "E:", False, reports.append,
                                           os.getpid()), 10))
    finally:
        tap.close()
    assert len(reports) == 1 and "cannot serve Channel Access" in reports[0]["error"], reports


def test_the_service_reads_the_web_ring_or_owns_one(tmp_path):
    import os

    from avis.runtime.service.epics import EpicsService
    from avis.runtime.service.web_tap import StreamTap

    web_tap = StreamTap(2000.0, True)
    try:
        shared = EpicsService(EpicsOptions("A:"), str(tmp_path / "s.sock"), 2000.0, True, tap=web_tap)
        assert shared.tap is web_tap  # one ring: the loop copies each tick once
        shared.close()  # not started; the web process's ring is not its to remove
        assert os.path.exists(web_tap.path)
    finally:
        web_tap.close()
    own = EpicsService(EpicsOptions("A:"), str(tmp_path / "s.sock"), 2000.0, False)
    assert own.tap.spec.rate_hz == 2000.0 and os.path.exists(own.tap.path)
    own.close()
    assert not os.path.exists(own.tap.path)
    with pytest.raises(EpicsOptionError, match="--no-socket"):
        EpicsService(EpicsOptions("A:"), "", 2000.0, True)
