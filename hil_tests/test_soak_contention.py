"""Soak under contention (issue 26): ``avis run --record DIR --format h5 --web --metrics`` at
2 kHz for ``AVIS_CONTENTION_S`` (default 600 s) while both cores are kept busy by other
processes at normal priority (two CPU burners and a diagnosis in a loop) and 20 clients poll
status. Claims: every row recorded (0 dropped, 0 gaps: the archive's segments are consecutive),
the daemon answering throughout, the loop's timing faults counted and named; then ``avis
commission`` passes ``AVIS_CONTENTION_COMMISSION`` times (default 5) under the same load.

``pytest -m slow hil_tests/test_soak_contention.py -s`` prints the figures docs/runtime.md
quotes. The burners are bounded in time and stop with the test.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from avis.recording import read_recording
from avis.runtime.session import session_files
from avis.tools.identification.context import join_segments
from conftest import CONFIG, DaemonProcess

pytestmark = [pytest.mark.hil, pytest.mark.slow]

SOAK_S = float(os.environ.get("AVIS_CONTENTION_S", "600"))
COMMISSIONS = int(os.environ.get("AVIS_CONTENTION_COMMISSION", "5"))

BURNER = "import time, sys\nend = time.monotonic() + float(sys.argv[1])\nwhile time.monotonic() < end: pass\n"

POLLERS = r"""
import json, sys, threading, time
from avis.client import Client, DaemonError
path, seconds = sys.argv[1], float(sys.argv[2])
counts = {"replies": 0, "errors": 0}
def client():
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            with Client(path, timeout_s=30) as c:
                while time.monotonic() < end:
                    counts["replies" if c.call("status")["ok"] else "errors"] += 1
                    time.sleep(0.1)
        except DaemonError:
            counts["errors"] += 1; time.sleep(0.5)
ts = [threading.Thread(target=client) for _ in range(20)]
[t.start() for t in ts]; [t.join() for t in ts]
print(json.dumps(counts))
"""

DIAGNOSIS_LOOP = r"""
import subprocess, sys, time
rec, seconds = sys.argv[1], float(sys.argv[2])
end = time.monotonic() + seconds
while time.monotonic() < end:
    subprocess.run([sys.executable, "-m", "avis", "diagnose", rec, "--quiet"], capture_output=True,
                   timeout=max(1.0, end - time.monotonic() + 60))
"""


def _load(tmp: Path, seconds: float) -> list[subprocess.Popen]:
    """Two burners and a diagnosis in a loop, all at normal priority, bounded by ``seconds``."""
    rec = tmp / "load" / "rec.csv"
    subprocess.run([sys.executable, "-m", "avis", "simulate", "--out", str(rec), "--duration", "30"], check=True,
                   capture_output=True)
    procs = [subprocess.Popen([sys.executable, "-c", BURNER, str(seconds)]) for _ in range(2)]
    procs.append(subprocess.Popen([sys.executable, "-c", DIAGNOSIS_LOOP, str(rec), str(seconds)],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
    return procs


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(30)
        except subprocess.TimeoutExpired:
            p.kill()


def test_nothing_lost_while_other_work_loads_every_core(tmp_path):
    total = SOAK_S + COMMISSIONS * 200.0
    load = _load(tmp_path, total)
    d = DaemonProcess(tmp_path, "--format", "h5", "--web", "127.0.0.1:0", "--metrics", "127.0.0.1:0")
    figures: dict = {}
    try:
        assert d.set_mode("loop_shaping")["ok"]
        pollers = subprocess.Popen([sys.executable, "-c", POLLERS, str(d.socket), str(SOAK_S)],
                                   stdout=subprocess.PIPE, text=True)
        t0 = time.monotonic()
        load_avg = []
        while time.monotonic() - t0 < SOAK_S:
            time.sleep(min(10.0, SOAK_S / 10))
            load_avg.append(os.getloadavg()[0])
        counts = json.loads(pollers.communicate(timeout=120)[0])
        st = d.status()
        # The commissioning runs, under the same load, against the same daemon.
        passed = 0
        for k in range(COMMISSIONS):
            r = subprocess.run([sys.executable, "-m", "avis", "commission", "--socket", str(d.socket), "--work",
                                str(tmp_path / f"commission{k}")], capture_output=True, text=True, timeout=900)
            passed += r.returncode == 0
            if r.returncode != 0:
                figures.setdefault("commission_failures", []).append(r.stdout[-1500:] + r.stderr[-1500:])
        stop = d.request("recording", action="stop", target="archive")
    finally:
        _stop(load)
        d.stop()
    files = session_files(d.record)
    segs = [read_recording(f) for f in files]
    joined = join_segments(segs)  # raises, naming the cause, on any gap
    figures.update(seconds=SOAK_S, load_avg_median=sorted(load_avg)[len(load_avg) // 2], polls=counts,
                   rows=stop.get("rows"), dropped=stop.get("dropped_rows"), segments=len(files),
                   samples=joined.n_samples, overruns=st["timing"]["overruns"],
                   skipped_slots=st["timing"]["skipped_slots"], fault=st.get("fault"),
                   commissions_passed=f"{passed}/{COMMISSIONS}")
    print("\ncontention soak:", json.dumps(figures, indent=1, default=str))
    assert stop["ok"] and stop["dropped_rows"] == 0 and stop["drops"] == [], stop
    assert joined.n_samples == stop["rows"]
    assert counts["replies"] > 20 * SOAK_S * 5 and counts["errors"] == 0, counts
    assert passed == COMMISSIONS, figures.get("commission_failures")
