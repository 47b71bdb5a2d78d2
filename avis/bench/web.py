"""Benchmark: the loop's tick in the real daemon with the live web view open and a client
streaming from it, beside the same daemon without the web view.

Both run ``avis run`` (sim driver, loop_shaping, 2 kHz, real-time scheduling when permitted)
as a subprocess; the figures are the daemon's own timing statistics (``status.timing`` over its
4096-tick window) sampled twice a second, median over the samples. The web variant has
``--web`` and ``--metrics`` and one client reading every server-sent event (traces, spectra,
transmissibility, status) the whole time, plus a metrics scrape per second. Variants alternate
(without, with, without, with, ...) so that load from other jobs on the machine falls on both.
The issue's bar: medians no more than 10 % apart.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from typing import Any

import numpy as np

from avis.bench.rows import Row


def _daemon(tmp: str, web: bool) -> tuple[subprocess.Popen, str]:
    sock = os.path.join(tmp, f"ctl-{int(web)}.sock")
    cmd = [sys.executable, "-m", "avis", "run", "--driver", "sim", "--socket", sock, "--log-level", "WARNING"]
    if web:
        cmd += ["--web", "127.0.0.1:0", "--metrics", "127.0.0.1:0"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return proc, sock


def _run_one(web: bool, seconds: float) -> dict[str, Any]:
    from avis.client import Client, DaemonError

    with tempfile.TemporaryDirectory() as tmp:
        proc, sock = _daemon(tmp, web)
        stop = threading.Event()
        got = {"messages": 0, "scrapes": 0}
        threads = []
        try:
            end = time.monotonic() + 90
            while True:
                try:
                    client = Client(sock, timeout_s=30)
                    break
                except DaemonError:
                    if proc.poll() is not None or time.monotonic() > end:
                        raise RuntimeError(f"the daemon did not start (exit {proc.poll()})") from None
                    time.sleep(0.2)
            with client:
                client.set_mode("loop_shaping")
                st = client.status()
                if web:
                    urls = st.raw["web"]["urls"]

                    def stream() -> None:
                        with Client(sock, timeout_s=30) as c:
                            for _ in c.subscribe(None, url=urls["web"]):
                                got["messages"] += 1
                                if stop.is_set():
                                    return

                    def scrape() -> None:
                        while not stop.wait(1.0):
                            with urllib.request.urlopen(urls["metrics"] + "metrics", timeout=10) as r:
                                r.read()
                            got["scrapes"] += 1

                    threads = [threading.Thread(target=stream, daemon=True), threading.Thread(target=scrape, daemon=True)]
                    for t in threads:
                        t.start()
                time.sleep(2.5)  # a full timing window (4096 ticks) measured in this state
                samples = []
                t_end = time.monotonic() + seconds
                tick0, over0 = st.tick, st.timing.overruns
                while time.monotonic() < t_end:
                    time.sleep(0.5)
                    samples.append(client.status())
                last = samples[-1]
        finally:
            stop.set()
            proc.terminate()
            proc.wait(30)
            for t in threads:
                t.join(2.0)
    ex = [s.timing.exec_p50_us for s in samples if s.timing.exec_p50_us is not None]
    late = [s.timing.lateness_p50_us for s in samples if s.timing.lateness_p50_us is not None]
    late99 = [s.timing.lateness_p99_us for s in samples if s.timing.lateness_p99_us is not None]
    ticks = max(1, last.tick - tick0)
    return {"exec_p50_us": float(np.median(ex)), "lateness_p50_us": float(np.median(late)),
            "lateness_p99_us": float(np.median(late99)), "overrun_pct": 100.0 * (last.timing.overruns - over0) / ticks,
            "scheduler": (last.raw.get("realtime") or {}).get("scheduler"), "messages": got["messages"],
            "scrapes": got["scrapes"], "fault": last.fault}


def web_view_rows(quick: bool) -> list[Row]:
    """Tick execution and lateness with the web view open and streaming, beside without."""
    try:
        import aiohttp  # noqa: F401
        import prometheus_client  # noqa: F401
    except ImportError:
        return [Row("daemon tick (exec p50), sim, loop_shaping, 2 kHz", "web view",
                    note="skipped: the web view needs pip install 'avis[web]'")]
    rounds, seconds = (1, 4.0) if quick else (3, 10.0)
    runs: dict[bool, list[dict]] = {False: [], True: []}
    for _ in range(rounds):
        for web in (False, True):
            runs[web].append(_run_one(web, seconds))
    rows = []
    med = {}
    for web, label in ((False, "without web view"), (True, "web view open, one client streaming + metrics")):
        r = runs[web]
        med[web] = float(np.median([x["exec_p50_us"] for x in r]))
        note = (f"lateness p50 {np.median([x['lateness_p50_us'] for x in r]):.1f} us, p99 "
                f"{np.median([x['lateness_p99_us'] for x in r]):.0f} us; overruns "
                f"{np.median([x['overrun_pct'] for x in r]):.2f} %; {r[-1]['scheduler']}")
        if web:
            note += f"; {sum(x['messages'] for x in r)} events streamed, {sum(x['scrapes'] for x in r)} scrapes"
        if any(x["fault"] for x in r):
            note += "; FAULT during run"
        rows.append(Row("daemon tick (exec p50), sim, loop_shaping, 2 kHz", label, med[web],
                        float(np.median([x["lateness_p99_us"] for x in r])), note=note))
    diff = 100.0 * (med[True] - med[False]) / med[False]
    rows.append(Row("daemon tick (exec p50), sim, loop_shaping, 2 kHz", "difference with the web view",
                    value=diff, unit="%", note="target: within 10 % (p99 column: lateness p99 [us])"))
    return rows
