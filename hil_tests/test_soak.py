"""Soak: the daemon for 10 minutes at 2 kHz (sim driver, wall clock, real socket, recorder
process), with 20 clients polling status from another process, a mode switch every 5 s, a
payload swap every 20 s and a sensor fault injected every 30 s. Claims: no memory growth, no
lost recording rows, every fault reaching zero force within the ramp time, the daemon answering
throughout.

The daemon runs in the test process so that the test can inject sensor faults into the
simulated plant (``SimDriver.inject_fault``: NaN, frozen, dropped-out, stale frames); the 20
clients are threads of a separate process, as real clients would be.
``pytest -m slow hil_tests/test_soak.py -s`` prints the figures docs/runtime.md quotes;
``AVIS_SOAK_S`` shortens the run (e.g. 60 for a rehearsal).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from avis.recording import read_recording
from avis.runtime.service.daemon import Daemon, DaemonOptions
from avis.client import Client

from conftest import CONFIG

pytestmark = [pytest.mark.hil, pytest.mark.slow]

SOAK_S = float(os.environ.get("AVIS_SOAK_S", "600"))
FAULT_EVERY_S = 30.0
KINDS = ("nan", "freeze", "dropout", "stale")

POLLERS = r"""
import json, socket, sys, threading, time
path, seconds = sys.argv[1], float(sys.argv[2])
counts = {"replies": 0, "errors": 0}
def client():
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            with socket.socket(socket.AF_UNIX) as s:
                s.settimeout(10); s.connect(path); f = s.makefile("rwb")
                while time.monotonic() < end:
                    f.write(b'{"cmd":"status"}\n'); f.flush()
                    if json.loads(f.readline())["ok"]: counts["replies"] += 1
                    else: counts["errors"] += 1
                    time.sleep(0.1)
        except (OSError, ValueError):
            counts["errors"] += 1; time.sleep(0.5)
ts = [threading.Thread(target=client) for _ in range(20)]
[t.start() for t in ts]; [t.join() for t in ts]
print(json.dumps(counts))
"""


def _rss_mib() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def test_soak(tmp_path):
    sock = tmp_path / "avis.sock"
    d = Daemon(DaemonOptions(config=str(CONFIG / "default.yaml"), record_dir=str(tmp_path / "rec"),
                             socket_path=str(sock), realtime=False)).start()
    pollers = subprocess.Popen([sys.executable, "-c", POLLERS, str(sock), str(SOAK_S)], stdout=subprocess.PIPE,
                               text=True)
    ramps: list[dict] = []
    rss: list[tuple[float, float]] = []
    swaps = refusals = 0
    unexpected: list[dict] = []
    try:
        with Client(sock) as c:
            modes = ("loop_shaping", "lqg", "pole_placement")
            payloads = (str(CONFIG / "heavy_instrument.yaml"), str(CONFIG / "default.yaml"))
            t0 = time.monotonic()
            next_mode, next_swap, next_fault, next_rss = t0, t0 + 10.0, t0 + FAULT_EVERY_S, t0
            k = 0
            while time.monotonic() - t0 < SOAK_S:
                now = time.monotonic()
                if now >= next_fault:
                    kind = KINDS[len(ramps) % len(KINDS)]
                    st = c.call("status")["status"]
                    if st["fault"] is not None:  # not one of ours (e.g. timing, on a loaded VM)
                        unexpected.append(st["fault"])
                        assert c.call("fault-reset")["ok"]
                    if st["mode"] == "passive" or st["fault"] is not None:
                        assert c.call("mode", mode="loop_shaping")["ok"]
                    d.driver.inject_fault(kind, channel=1 + len(ramps) % 4)
                    st = _wait(c, lambda s: s["fault"] is not None and s["last_ramp"] is not None
                               and s["last_ramp"]["tick"] >= s["fault"]["tick"])
                    ramps.append({"kind": kind, "code": st["fault"]["code"], **st["last_ramp"]})
                    d.driver.clear_faults()
                    time.sleep(0.05)
                    assert c.call("fault-reset")["ok"]
                    next_fault = now + FAULT_EVERY_S
                if now >= next_mode:
                    c.call("mode", mode=modes[k % len(modes)])
                    k += 1
                    next_mode = now + 5.0
                if now >= next_swap:
                    reply = c.call("payload", path=payloads[swaps % 2])
                    swaps += 1
                    refusals += not reply["ok"]
                    next_swap = now + 20.0
                if now >= next_rss:
                    rss.append((now - t0, _rss_mib()))
                    next_rss = now + 10.0
                time.sleep(0.2)
            final = c.call("status")["status"]
        polled = json.loads(pollers.communicate(timeout=60)[0])
    finally:
        if pollers.poll() is None:
            pollers.kill()
        d.shutdown("soak over")
        d.wait(30)
        d.close()
    rec = final["recording"]
    rows = sum(read_recording(f).n_samples for f in sorted((tmp_path / "rec").glob("*.csv")))
    t = np.array(rss)
    half = t[len(t) // 2:]
    growth = float(np.polyfit(half[:, 0], half[:, 1], 1)[0] * 60) if len(half) > 2 else float("nan")
    took = np.array([r["took_s"] for r in ramps])
    report = {"seconds": SOAK_S, "ticks": final["tick"], "rows_on_disk": rows, "dropped_rows": rec["dropped_rows"],
              "rss_first_mib": float(t[0, 1]), "rss_last_mib": float(t[-1, 1]),
              "rss_growth_second_half_mib_per_min": growth, "faults": len(ramps),
              "fault_codes": sorted({r["code"] for r in ramps}),
              "zero_force_after_ms": [round(x * 1e3, 1) for x in took], "status_replies": polled["replies"],
              "client_errors": polled["errors"], "swaps": swaps, "swap_refusals": refusals,
              "overruns": final["timing"]["overruns"], "skipped_slots": final["timing"]["skipped_slots"],
              "lateness_p99_us": final["timing"]["lateness_p99_us"], "load_average": os.getloadavg(),
              "other_faults": [f"{f['code']}: {f['message']}" for f in unexpected]}
    print("\nsoak:", json.dumps(report, indent=1))
    assert rec["dropped_rows"] == 0 and rec["error"] is None, report
    assert rows >= final["tick"] - 2 * 2000, report  # the rows of the last second may still be in the ring
    assert growth < 1.0, report  # MiB per minute over the second half
    assert len(ramps) >= int(SOAK_S // FAULT_EVERY_S) - 1, report
    # within the ramp plus the tick that ends it; a stall of the whole VM shows here too
    assert took.max() <= 0.02 + 0.02, report
    assert polled["errors"] == 0 and refusals == 0, report


def _wait(c: Client, pred, timeout_s: float = 30.0) -> dict:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        st = c.call("status")["status"]
        if pred(st):
            return st
        time.sleep(0.02)
    raise AssertionError(f"not within {timeout_s} s: {st['fault']}, {st['last_ramp']}")
