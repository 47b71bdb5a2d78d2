"""EPICS Channel Access against the real daemon (``avis run --epics``, sim driver with floor
excitation), read and written with caproto's own client over loopback.

Channel Access is kept to loopback at free ports (tests/ca_loopback.py), so parallel runs and
an IOC elsewhere on the network cannot collide with the test.
"""
from __future__ import annotations

import math
import os
import time

import pytest

from conftest import DaemonProcess
from tests.ca_loopback import ca_env

pytestmark = pytest.mark.hil
ca = pytest.importorskip("caproto.sync.client", reason="caproto is not installed (pip install -e '.[test]')")
from caproto import AlarmSeverity, AlarmStatus, ErrorResponseReceived  # noqa: E402

P = "AVIST:"


@pytest.fixture(scope="module")
def ioc(tmp_path_factory):
    env = ca_env()
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)  # the client in this process searches where the daemon's server listens
    # /metrics beside it: two readers of the one tick ring, the same physical signals.
    d = DaemonProcess(tmp_path_factory.mktemp("epics"), "--epics", P, "--epics-control", "--metrics", "127.0.0.1:0",
                      env=env)
    yield d
    d.stop()
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def get(name: str, data_type: str | None = None):
    return ca.read(P + name, timeout=5.0, repeater=False, data_type=data_type)


def value(name: str):
    r = get(name)
    v = r.data[0] if len(r.data) else b""
    if isinstance(v, bytes):
        return v.decode()
    if r.data.dtype.kind == "u" and len(r.data) > 1 or name.endswith("MSG"):  # a CHAR waveform
        return bytes(r.data).rstrip(b"\0").decode()
    return v.item() if hasattr(v, "item") else v


def put(name: str, data) -> None:
    ca.write(P + name, data, notify=True, timeout=20.0, repeater=False)


def wait_for(pred, timeout_s: float, what: str, poll_s: float = 0.1):
    end = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < end:
        last = pred()
        if last:
            return last
        time.sleep(poll_s)
    raise AssertionError(f"{what} not within {timeout_s} s (last: {last!r})")


def test_every_group_reads_physical_values_in_passive(ioc):
    st = ioc.status()
    assert st["epics"]["prefix"] == P and st["epics"]["control"] and st["epics"]["alive"]
    assert value("UP") == 1 and value("MODE") == "passive" and value("PAYLOAD") == "default"
    assert value("FAULT") == 0 and value("FAULT:CODE") == "" and value("LOOP:RATE") == 2000.0
    t1 = value("LOOP:TICK")
    t2 = wait_for(lambda: value("LOOP:TICK") > t1 and value("LOOP:TICK"), 5.0, "the tick PV advancing")
    assert t2 > t1 > 0 and value("LOOP:OVERRUNS") >= 0
    assert math.isfinite(value("LOOP:LATE:P50")) and value("LOOP:EXEC:P99") > 0
    # The floor shakes the table: every sensor's rms is positive in both bands; the forces are zero.
    wait_for(lambda: math.isfinite(value("PLATE:Y4:RMS:10_100HZ")), 10.0, "plate rms")
    for i in range(1, 5):
        for band in ("1_10HZ", "10_100HZ"):
            rms = value(f"PLATE:Y{i}:RMS:{band}")
            assert 1e-5 < rms < 1.0, (i, band, rms)  # m/s^2
        assert value(f"FORCE:U{i}") == 0.0 and value(f"FORCE:U{i}:RMS") == 0.0
    assert get("PLATE:Y1:RMS:1_10HZ", "control").metadata.units == b"m/s^2"
    # The passive transmissibility: the mounts' resonance (model: 9.15 Hz, +22.8 dB) and
    # isolation above it (model: -18.9 dB mean over 10-100 Hz).
    # 1 s settling + 8192 ticks; a loaded 2-core machine runs the loop at half speed (skipped slots).
    wait_for(lambda: value("ISO:PASSIVE:AVG") >= 1, 60.0, "a passive transmissibility average")
    assert 7.5 < value("ISO:PASSIVE:PEAK_HZ") < 11.0 and value("ISO:PASSIVE:PEAK") > 12.0
    assert -30.0 < value("ISO:PASSIVE:T:10_100HZ") < -8.0
    assert value("ISO:PASSIVE:COH") > 0.5
    assert math.isnan(value("ISO:ACTIVE:PEAK"))  # not measured: NaN with an INVALID alarm, not 0
    assert get("ISO:ACTIVE:PEAK", "time").metadata.severity == AlarmSeverity.INVALID_ALARM
    # /metrics (the web process, its own reader of the ring) carries the same physical signals.
    # The web process started after the EPICS one: wait for its first passive average too.
    m = wait_for(lambda: (lambda m: m[("avis_transmissibility_segments", (("side", "passive"),))] >= 1 and m)(
        metrics(ioc)), 30.0, "a passive average in /metrics", poll_s=0.5)
    rms = m[("avis_plate_acceleration_rms_meters_per_second_squared", (("band_hz", "10-100"), ("sensor", "y1")))]
    assert rms == pytest.approx(value("PLATE:Y1:RMS:10_100HZ"), rel=0.5)  # two windows a moment apart
    assert m[("avis_force_newtons", (("actuator", "1"),))] == 0.0
    assert m[("avis_force_rms_newtons", (("actuator", "4"),))] == 0.0
    peak_hz = m[("avis_transmissibility_peak_hz", (("side", "passive"),))]
    assert 7.5 < peak_hz < 11.0, peak_hz
    assert -30.0 < m[("avis_transmissibility_band_db", (("band_hz", "10-100"), ("side", "passive")))] < -8.0


def metrics(d) -> dict:
    import urllib.request

    from prometheus_client.parser import text_string_to_metric_families

    url = d.status()["web"]["urls"]["metrics"] + "metrics"
    with urllib.request.urlopen(url, timeout=30) as r:
        body = r.read().decode()
    return {(s.name, tuple(sorted(s.labels.items()))): s.value
            for fam in text_string_to_metric_families(body) for s in fam.samples}


def test_mode_follows_the_socket_and_a_put_switches_or_is_refused(ioc):
    ioc.set_mode("loop_shaping")  # what `avis ctl mode loop_shaping` sends
    wait_for(lambda: value("MODE") == "loop_shaping", 5.0, "MODE following the socket")
    wait_for(lambda: value("FORCE:U1:RMS") > 0.0, 5.0, "forces in an active mode")
    put("MODE", "passive")
    assert ioc.status()["mode"] == "passive"  # done when the put completes
    assert "accepted" in value("CMD:MSG")
    with pytest.raises(ErrorResponseReceived, match="must be one of"):
        put("MODE", "bogus")
    assert ioc.status()["mode"] == "passive" and value("MODE") == "passive"
    assert "refused" in value("CMD:MSG") and "bogus" in value("CMD:MSG")
    md = get("MODE", "time").metadata
    assert md.status == AlarmStatus.WRITE and md.severity == AlarmSeverity.MAJOR_ALARM
    put("MODE", "observer")  # the protocol's alias, as the socket takes it
    assert ioc.status()["mode"] == "lqg" and value("MODE") == "lqg"
    assert get("MODE", "time").metadata.severity == AlarmSeverity.NO_ALARM
    put("MODE", "passive")


def test_excitation_and_fault_reset_through_puts(ioc):
    put("EXC:LEVEL", 1.0)
    put("EXC:CHANNELS", "1, 2, 3, 4")
    put("EXC:START", 1)
    exc = ioc.status()["excitation"]
    assert exc and exc["level_N"] == 1.0 and exc["kind"] == "random" and exc["duration_s"] == 30.0
    wait_for(lambda: value("EXC:ACTIVE") == 1, 5.0, "EXC:ACTIVE")
    put("EXC:STOP", 1)
    wait_for(lambda: ioc.status()["excitation"] is None, 10.0, "the excitation to end")
    put("EXC:CHANNELS", "1,9")  # validated as the socket validates, only when it is used
    with pytest.raises(ErrorResponseReceived, match="channels"):
        put("EXC:START", 1)
    assert ioc.status()["excitation"] is None
    # A latched fault (300 N saturates the force limit), shown with a MAJOR alarm, reset by a put.
    assert ioc.request("excitation", action="start", kind="random", channels=[1, 2, 3, 4], level_N=300.0, saturate=True,
                       identify=False)["ok"]
    wait_for(lambda: value("FAULT") == 1, 5.0, "the fault PV")
    assert value("FAULT:CODE") == ioc.status()["fault"]["code"] and value("FAULT:MSG")
    assert get("FAULT", "time").metadata.severity == AlarmSeverity.MAJOR_ALARM
    put("FAULT:RESET", 1)
    assert ioc.status()["fault"] is None
    wait_for(lambda: value("FAULT") == 0 and value("FAULT:CODE") == "", 5.0, "the fault PVs clearing")
