"""The live web view, the metrics endpoint and the typed client against the real daemon
(``avis run`` subprocess, wall clock, sim driver with floor excitation).

The page test drives Debian's chromium (``apt-get install chromium``; .ci/run installs it)
through Playwright with ``executable_path``; it is skipped, saying why, where either is absent.
Its screenshots go to the test's temporary folder; the ones shown in docs/runtime.md are made by
the explicit command ``AVIS_DOCS_FIGURES=docs pytest hil_tests/test_runtime_web.py -k page``
(a test run never rewrites tracked files). ``-k page`` selects the one browser session.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from conftest import REPO, DaemonProcess

pytestmark = pytest.mark.hil

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run"]


def _screenshot_dir(tmp_path: Path) -> Path:
    """Where the page test saves its screenshots: ``$AVIS_DOCS_FIGURES`` (relative to the
    repository) when the docs' figures are being made on purpose, else the test's tmp folder."""
    chosen = os.environ.get("AVIS_DOCS_FIGURES")
    return (REPO / chosen) if chosen else tmp_path


@pytest.fixture(scope="module")
def web_daemon(tmp_path_factory):
    d = DaemonProcess(tmp_path_factory.mktemp("web"), "--web", "127.0.0.1:0", "--web-control",
                      "--metrics", "127.0.0.1:0")
    d.urls = d.status()["web"]["urls"]
    yield d
    d.stop()


def _get(url: str, data: bytes | None = None, headers: dict | None = None) -> tuple[int, bytes]:
    req = urllib.request.Request(url, data=data, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read()


def _wait(pred, timeout_s: float, what: str, poll_s: float = 0.05):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        got = pred()
        if got:
            return got
        time.sleep(poll_s)
    raise AssertionError(f"{what} not within {timeout_s} s")


def _browser():
    if not os.path.exists(CHROMIUM) and shutil.which("chromium") is None:
        pytest.skip("chromium is not installed (apt-get install -y chromium; .ci/run does it)")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install -e '.[test]')")
    pw = sync_api.sync_playwright().start()
    browser = pw.chromium.launch(executable_path=CHROMIUM if os.path.exists(CHROMIUM) else shutil.which("chromium"),
                                 args=CHROMIUM_FLAGS, headless=True)
    return pw, browser


def _scope_shown(page) -> dict:
    """What the scope's first lane draws now: its last time and a checksum of its samples."""
    return page.evaluate("""() => { const u = avisScope.plots[0];
        return {last: avisScope.shownLast, n: avisScope.shownSamples, draws: avisScope.draws,
                sum: u.data.slice(1).reduce((s, x) => s + x.reduce((a, v) => a + (v || 0), 0), 0)}; }""")


def _download(page, selector: str, dest: Path):
    with page.expect_download(timeout=10_000) as dl:
        page.click(selector)
    path = dest / dl.value.suggested_filename
    dl.value.save_as(path)
    return path


def _scope_checks(page, web_daemon, tmp_path: Path) -> None:
    """Pause holds, zoom on both axes, the archive's history, CSV and PNG export (one browser
    session with the rest of the page test; every wait is on a state, not a time)."""
    # Pause: the data keep arriving (trace messages counted) but what is drawn does not change.
    page.click("#sc-run")
    held = _scope_shown(page)
    n0 = page.evaluate("avisState.traceUpdates")
    page.wait_for_function(f"avisState.traceUpdates >= {n0 + 5}", timeout=10_000)  # a second of new data
    assert _scope_shown(page) | {"draws": 0} == held | {"draws": 0}
    assert page.evaluate("avisScope.buf.t[avisScope.buf.t.length - 1]") > held["last"]
    page.click("#sc-run")  # run again: the traces move on
    page.wait_for_function(f"avisScope.shownLast > {held['last']}", timeout=10_000)
    # Zoom: a drag over the first lane narrows both axes and pauses; a double-click fits again.
    lane = page.locator("#scope-plots .lane").first.locator(".u-over")
    box = lane.bounding_box()
    y_before = page.evaluate("(() => { const s = avisScope.plots[0].scales.y; return s.max - s.min; })()")
    page.mouse.move(box["x"] + box["width"] * 0.4, box["y"] + box["height"] * 0.3)
    page.mouse.down()
    page.mouse.move(box["x"] + box["width"] * 0.6, box["y"] + box["height"] * 0.6, steps=5)
    page.mouse.up()
    zoom = page.evaluate("(() => { const p = avisScope.plots; return {z: avisScope.zoomed, paused: avisScope.paused,"
                         " y: p[0].scales.y.max - p[0].scales.y.min, x: p[0].scales.x.max - p[0].scales.x.min,"
                         " x1: p[p.length - 1].scales.x.max - p[p.length - 1].scales.x.min}; })()")
    assert zoom["z"] and zoom["paused"] and zoom["y"] < 0.6 * y_before, (zoom, y_before)
    assert zoom["x"] < 0.3 * 10 and abs(zoom["x1"] - zoom["x"]) < 1e-6  # the other lanes follow in time
    page.click("#sc-run")
    # A single shot on a level: y1 rising through 0 on a 1 s time base (the floor keeps it moving).
    page.select_option("#sc-timebase", "1")
    page.select_option("#sc-trig-src", "y1")
    page.select_option("#sc-trig-edge", "rising")
    page.fill("#sc-trig-level", "0")
    page.click("#sc-single")
    page.wait_for_function("avisScope.trig.fired && avisScope.trig.waitUntil == null && avisScope.paused",
                           timeout=15_000)
    edge = page.evaluate("(() => { const b = avisScope.buf, t = avisScope.trig.fired.t, k = b.t.indexOf(t);"
                         " return {before: b.y[0][k - 1], at: b.y[0][k], win: avisScope.shownWindow, t}; })()")
    assert edge["before"] < 0 <= edge["at"], edge
    assert edge["win"][0] == pytest.approx(edge["t"] - 0.25) and edge["win"][1] == pytest.approx(edge["t"] + 0.75)
    page.select_option("#sc-timebase", "10")
    page.click("#sc-run")
    # History: the archive's newest rows (the daemon records with --record) drawn in place.
    page.click("#sc-hist")
    page.wait_for_function("avisScope.source === 'history' || avisScope.historyError", timeout=20_000)
    hist = page.evaluate("avisScope.historyError || {n: avisScope.history.t.length, files: avisScope.history.files,"
                         " t0: avisScope.history.t[0], t1: avisScope.history.t[avisScope.history.t.length - 1],"
                         " shown: avisScope.shownSamples}")
    assert isinstance(hist, dict), hist
    assert hist["n"] > 500 and hist["shown"] == hist["n"] and 2.0 < hist["t1"] - hist["t0"] <= 10.0
    assert all(Path(f).parent == web_daemon.record for f in hist["files"]), hist
    assert abs(hist["t1"] - web_daemon.status()["loop_time_s"]) < 5.0  # the newest rows, not old ones
    # Export: the shown window as CSV (t and the picked channels) and the plots as PNG.
    csv_path = _download(page, "#sc-csv", tmp_path)
    lines = csv_path.read_text().splitlines()
    assert lines[0] == "t,y1,y2,y3,y4,b1,u1,u2,u3,u4" and len(lines) - 1 == hist["n"]
    t = [float(x.split(",")[0]) for x in lines[1:]]
    assert t == sorted(t) and abs(t[-1] - hist["t1"]) < 1e-4
    png = _download(page, "#sc-png", tmp_path)
    assert png.suffix == ".png" and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
    page.click("#sc-run")  # back to live


def test_page_is_a_scope_with_live_transmissibility_and_a_fault_within_a_second(web_daemon, tmp_path):
    pw, browser = _browser()
    try:
        page = browser.new_page(viewport={"width": 1500, "height": 1120})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        missing: list[str] = []
        page.on("response", lambda r: missing.append(f"{r.status} {r.url}") if r.status >= 400 else None)
        _wait(lambda: web_daemon.status()["loop_time_s"] > 2.0, 30.0, "2 s of loop time")
        page.goto(web_daemon.urls["web"])
        # The first view: the recent window arrives first, so the scope has data at once.
        page.wait_for_function("window.avisState && window.avisState.firstTraces", timeout=30_000)
        first = page.evaluate("window.avisState.firstTraces")
        assert first["backlog"] and first["samples"] >= 100, first
        # Traces update: the newest sample's loop time advances while we watch.
        page.wait_for_function("window.avisState.traceUpdates > 2", timeout=30_000)
        t1 = page.evaluate("window.avisState.lastT")
        page.wait_for_function(f"window.avisState.lastT > {t1 + 0.1}", timeout=5_000)
        # Loop time, not wall time: on a loaded machine without SCHED_FIFO the loop skips slots.
        assert page.evaluate("window.avisScope.shownSamples") > 100  # ~200 samples/s of decimated trace
        # The force axis is the forces' (zero in passive: a small span around 0, not 0..100 N).
        f_span = page.evaluate("(() => { const u = avisScope.plots.find((p) => p._unit === 'N'); "
                               "return [u.scales.y.min, u.scales.y.max]; })()")
        assert f_span[0] < 0 < f_span[1] and f_span[1] - f_span[0] < 1.0, f_span
        _scope_checks(page, web_daemon, tmp_path)
        # The passive transmissibility appears (2 s segments after 1 s settling), then the active
        # one after the page itself switches the mode (a command through --web-control).
        page.wait_for_function("window.avisState.tfCurves.includes('passive')", timeout=60_000)
        # A few averages (4 s segments) before switching, for a passive curve worth showing.
        page.wait_for_function("window.avisState.tf.passive.segments >= 4", timeout=60_000)
        page.click("button[data-mode=loop_shaping]")
        page.wait_for_function("window.avisState.status && window.avisState.status.mode === 'loop_shaping'",
                               timeout=30_000)
        page.wait_for_function("window.avisState.tfCurves.includes('active')", timeout=60_000)
        page.wait_for_function("window.avisState.model && window.avisState.model.loop_shaping", timeout=60_000)
        page.wait_for_function("window.avisState.spectraUpdates > 0", timeout=10_000)
        figures = bool(os.environ.get("AVIS_DOCS_FIGURES"))
        if figures:
            page.wait_for_timeout(8000)  # more averages for the docs' picture
        assert page.inner_text("#fault-text") == "no fault latched"
        shots = _screenshot_dir(tmp_path)
        shots.mkdir(exist_ok=True)
        page.screenshot(path=str(shots / "web_view.png"), full_page=True)
        # A single shot on a fault, 2 s time base: armed before the fault is injected.
        for ch in ("b1", "b2", "b3", "b4"):
            page.uncheck(f"#sc-channels input[value={ch}]")
        for ch in ("heave", "e1", "fault"):
            page.check(f"#sc-channels input[value={ch}]")
        page.select_option("#sc-timebase", "2")
        page.select_option("#sc-trig-src", "fault")
        page.click("#sc-single")
        assert page.evaluate("avisScope.trig.armed")
        # Inject a fault: 300 N of excitation saturates the force limit (supervisor: saturation).
        reply = web_daemon.request("excitation", action="start", kind="random", channels=[1, 2, 3, 4], level_N=300.0, saturate=True,
                                   identify=False)  # a fault injection, not a measurement
        assert reply["ok"], reply
        fault = _wait(lambda: web_daemon.status()["fault"], 5.0, "the saturation fault", poll_s=0.01)
        t_fault = time.monotonic()
        page.wait_for_function("document.getElementById('fault-panel').classList.contains('latched')",
                               timeout=1000)
        shown_s = time.monotonic() - t_fault
        assert fault["code"] in page.inner_text("#fault-text"), fault
        assert shown_s < 1.0
        # The trigger fired on the fault's first row and froze 0.5 s before, 1.5 s after it.
        page.wait_for_function("avisScope.trig.fired && avisScope.trig.waitUntil == null && avisScope.paused",
                               timeout=15_000)
        shot = page.evaluate("({t: avisScope.trig.fired.t, win: avisScope.shownWindow, faults: "
                             "avisScope.plots.find((p) => p._unit === 'flag').data[1]})")
        assert abs(shot["t"] - fault["t_s"]) < 0.05, (shot["t"], fault)
        assert shot["win"][0] == pytest.approx(shot["t"] - 0.5) and shot["win"][1] == pytest.approx(shot["t"] + 1.5)
        assert shot["faults"][0] == 0 and shot["faults"][-1] == 1
        # Cursors on the shot: A at the trigger's left, B to its right; the readout gives the time between.
        lane = page.locator("#scope-plots .lane").first.locator(".u-over")
        box = lane.bounding_box()
        lane.click(position={"x": box["width"] * 0.2, "y": box["height"] / 2})
        lane.click(position={"x": box["width"] * 0.45, "y": box["height"] / 2}, modifiers=["Shift"])
        readout = page.inner_text("#sc-readout")
        gap = re.search(r"B-A (-?[0-9.]+) s", readout)
        assert readout.startswith("A ") and gap and abs(float(gap.group(1)) - 0.5) < 0.02, readout
        page.locator("#scope").screenshot(path=str(shots / "web_scope.png"))
        page.wait_for_timeout(600)
        assert fault["code"] in page.inner_text("#event-log")
        page.screenshot(path=str(shots / "web_view_fault.png"), full_page=True)
        assert not errors, errors
        assert not missing, missing  # the favicon included
        assert web_daemon.request("fault-reset")["ok"]
    finally:
        browser.close()
        pw.stop()


def test_commands_are_validated_like_the_socket_and_limited_to_the_page_set(web_daemon):
    url = web_daemon.urls["web"] + "api/command"
    js = {"Content-Type": "application/json"}
    code, body = _get(url, b'{"cmd": "mode", "mode": "fast"}', js)
    assert code == 400 and b"must be one of" in body
    code, body = _get(url, b'{"cmd": "shutdown"}', js)
    assert code == 403 and b"not offered" in body
    code, body = _get(url, b'{"cmd": "mode", "mode": "passive"}', {"Content-Type": "text/plain"})
    assert code == 415
    code, body = _get(url, b'{"cmd": "mode", "mode": "passive"}', {**js, "Origin": "http://evil.example"})
    assert code == 403 and b"cross-origin" in body
    # DNS rebinding: a foreign host name pointed at 127.0.0.1 is refused, for reads too.
    code, body = _get(url, b'{"cmd": "mode", "mode": "passive"}', {**js, "Host": "evil.example:8765",
                                                                    "Origin": "http://evil.example:8765"})
    assert code == 421 and b"this machine only" in body
    port = url.split(":")[2].split("/")[0]
    code, body = _get(web_daemon.urls["web"] + "api/status", headers={"Host": f"rebound.example:{port}"})
    assert code == 421
    code, body = _get(url, b'{"cmd": "mode", "mode": "passive"}', {**js, "Host": f"localhost:{port}"})
    assert code == 200 and json.loads(body)["ok"]
    code, body = _get(url, b'{"cmd": "mode", "mode": "passive"}', js)
    assert code == 200 and json.loads(body)["ok"]
    assert web_daemon.status()["tick"] > 0  # the daemon carried on


#: The Host forms a red-team pass sent through the old prefix check (issue 26), port appended.
REBINDING_HOSTS = ["127.0.0.1.rebind.attacker.example:{port}", "127.attacker.example:{port}", "[::1].evil:{port}",
                   "127.0.0.1 evil:{port}", "127.0.0.1:{port}@evil", "127.0.0.2:{port}"]


@pytest.mark.parametrize("form", REBINDING_HOSTS)
def test_dns_rebinding_cannot_command_or_read_the_table(web_daemon, form):
    """With --web-control, a foreign Host (and its matching Origin) is refused on the page and on
    /metrics; the mode is unchanged and no excitation starts."""
    url = web_daemon.urls["web"]
    port = url.split(":")[2].split("/")[0]
    host = form.format(port=port)
    js = {"Content-Type": "application/json", "Host": host, "Origin": f"http://{host}"}
    before = web_daemon.status()
    for body in (b'{"cmd":"mode","mode":"lqg"}',
                 b'{"cmd":"excitation","action":"start","kind":"random","channels":[1],"level_N":0.1,'
                 b'"identify":false}'):
        code, reply = _get(url + "api/command", body, js)
        assert code == 421, (host, code, reply)
    code, _ = _get(url + "api/status", headers={"Host": host})
    assert code == 421
    code, _ = _get(url + "api/history?seconds=1", headers={"Host": host})  # the archive's rows too
    assert code == 421
    mport = web_daemon.urls["metrics"].split(":")[2].split("/")[0]
    code, _ = _get(web_daemon.urls["metrics"] + "metrics", headers={"Host": form.format(port=mport)})
    assert code == 421
    after = web_daemon.status()
    assert after["mode"] == before["mode"] and not after.get("excitation")


def test_history_reads_the_archive_within_its_bounds(web_daemon):
    url = web_daemon.urls["web"] + "api/history"
    code, body = _get(url + "?seconds=2&points=100")
    got = json.loads(body)
    assert code == 200 and got["ok"] and 0 < len(got["t"]) <= 100 and len(got["y"]) == 4 and len(got["g"]) == 4
    assert all(Path(f).parent == web_daemon.record for f in got["files"])
    assert got["t"] == sorted(got["t"]) and got["t"][-1] - got["t"][0] <= 2.0
    for query, status in (("?seconds=1e9", 400), ("?seconds=abc", 400), ("?seconds=1&points=1", 400),
                          ("?seconds=-1", 400)):
        code, body = _get(url + query)
        assert code == status and (b"seconds must be" in body or b"numbers" in body), (query, code, body)
    def recent() -> dict | None:  # the web process's own window, filling from its start
        code, body = _get(web_daemon.urls["web"] + "api/recent?seconds=3")
        assert code == 200, body
        got = json.loads(body)
        return got if len(got["t"]) > 500 else None

    got = _wait(recent, 30.0, "3 s of recent traces")
    assert len(got["t"]) <= 601 and len(got["b"]) == 4 and got["step"] == 1 and got["t"][-1] - got["t"][0] <= 3.0
    assert _get(web_daemon.urls["web"] + "api/recent?seconds=1e6")[0] == 400
    code, body = _get(web_daemon.urls["web"] + "favicon.ico")
    assert code == 200 and body.startswith(b"<svg")


def test_origin_is_checked_against_the_server_not_the_host(web_daemon):
    url = web_daemon.urls["web"]
    port = url.split(":")[2].split("/")[0]
    js = {"Content-Type": "application/json", "Host": f"127.0.0.1:{port}"}
    code, body = _get(url + "api/command", b'{"cmd": "mode", "mode": "passive"}',
                      {**js, "Origin": f"http://127.0.0.1.rebind.attacker.example:{port}"})
    assert code == 403 and b"cross-origin" in body
    code, body = _get(url + "api/command", b'{"cmd": "mode", "mode": "passive"}', {**js, "Origin": f"http://localhost:{port}"})
    assert code == 200 and json.loads(body)["ok"]


def test_metrics_count_ticks_and_faults_in_prometheus_text(web_daemon):
    from prometheus_client.parser import text_string_to_metric_families

    def scrape() -> dict:
        code, body = _get(web_daemon.urls["metrics"] + "metrics")
        assert code == 200
        out = {}
        for fam in text_string_to_metric_families(body.decode()):
            for s in fam.samples:
                out[(s.name, tuple(sorted(s.labels.items())))] = s.value
        return out

    first = _wait(lambda: (m := scrape()).get(("avis_up", ())) == 1.0 and m, 10.0, "avis_up 1")
    time.sleep(1.0)
    second = scrape()
    ticks = second[("avis_ticks_total", ())] - first[("avis_ticks_total", ())]
    assert 500 < ticks < 3000  # ~2000 ticks in a second at 2 kHz (a loaded machine skips some)
    assert 0 < second[("avis_exec_p50_seconds", ())] < 1e-3
    faults0 = second[("avis_faults_total", ())]
    assert web_daemon.request("excitation", action="start", kind="random", channels=[1, 2, 3, 4], level_N=300.0, saturate=True,
                              identify=False)["ok"]
    _wait(lambda: web_daemon.status()["fault"], 5.0, "the fault")
    third = _wait(lambda: (m := scrape())[("avis_faults_total", ())] > faults0 and m, 3.0, "faults_total to rise")
    code = web_daemon.status()["fault"]["code"]
    assert third[("avis_fault_latched", (("code", code),))] == 1.0
    assert web_daemon.request("fault-reset")["ok"]


def test_read_only_page_on_a_unix_socket_refuses_commands_and_streams(tmp_path):
    import http.client
    import socket
    import stat

    import avis

    path = tmp_path / "web.sock"
    d = DaemonProcess(tmp_path, "--web", f"unix:{path}")
    try:
        assert d.status()["web"]["urls"]["web"] == f"unix:{path}"
        assert stat.S_IMODE(os.stat(path).st_mode) == 0o660

        class Conn(http.client.HTTPConnection):
            def connect(self):
                self.sock = socket.socket(socket.AF_UNIX)
                self.sock.connect(str(path))

        c = Conn("localhost", timeout=30)
        c.request("POST", "/api/command", b'{"cmd": "mode", "mode": "loop_shaping"}', {"Content-Type": "application/json"})
        r = c.getresponse()
        assert r.status == 403 and b"read-only" in r.read()
        c.request("GET", "/")
        r = c.getresponse()
        assert r.status == 200 and b"avis" in r.read()
        c.close()
        assert d.status()["mode"] == "passive"
        with avis.Client(d.socket) as table:
            msgs = list(table.subscribe(("traces", "status"), limit=6))
        assert {m.event for m in msgs} == {"traces", "status"}
    finally:
        d.stop()
    assert d.proc.returncode == 0 and not path.exists()  # the socket file goes with the daemon


def test_typed_client_drives_the_daemon_and_streams(web_daemon, tmp_path):
    import avis

    with avis.Client(web_daemon.socket) as table:
        st = table.status()
        assert isinstance(st, avis.Status) and st.rate_hz == 2000.0 and st.web_url == web_daemon.urls["web"]
        assert table.set_mode("loop_shaping")["mode"] == "loop_shaping"
        assert table.status().mode == "loop_shaping"
        with pytest.raises(avis.DaemonError, match="must be one of"):
            table.set_mode("warp")
        assert table.start_excitation("random", channels=(1, 2), level_N=0.2, f_hi_hz=100.0, identify=False)["mode"] == "loop_shaping"
        assert table.status().excitation["channels"] == [1, 2]
        table.stop_excitation()
        rec = table.start_recording(tmp_path / "rec")
        assert rec["recording"] and Path(rec["directory"]) == tmp_path / "rec"
        assert table.stop_recording()["rows"] > 0
        swapped = table.swap_payload(REPO / "config" / "heavy_instrument.yaml")
        assert swapped["payload"] == "heavy_instrument" and table.status().payload == "heavy_instrument"
        msgs = list(table.subscribe(("traces",), limit=5))
        assert [m.event for m in msgs] == ["traces"] * 5
        t = [x for m in msgs for x in m.data["t"]]
        assert t == sorted(t) and len(t) > 20 and all(len(m.data["y"]) == 4 for m in msgs)
        table.set_mode("passive")
        table.swap_payload(REPO / "config" / "default.yaml")


def test_ctl_status_watch_refreshes_and_json_follows_the_request(web_daemon):
    import subprocess
    import sys

    base = [sys.executable, "-m", "avis", "ctl", "--socket", str(web_daemon.socket), "status"]
    out = subprocess.run(base + ["--watch", "0.3", "--count", "3"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.count("avis ctl status --watch") == 3 and "ticks/s" in out.stdout
    out = subprocess.run(base + ["--json"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and json.loads(out.stdout)["status"]["tick"] > 0
    out = subprocess.run(base + ["--watch", "0.2", "--count", "2", "--json"], capture_output=True, text=True,
                         timeout=60)
    frames = [json.loads(line) for line in out.stdout.splitlines() if line.strip()]
    assert len(frames) == 2 and frames[1]["tick"] > frames[0]["tick"]
