"""Benchmark cases of the running loop: the full tick, lockstep speed, loop timing at each
rate and scheduling, and the daemon's memory while recording."""
from __future__ import annotations

import os
import time
from dataclasses import replace
from typing import Any

import numpy as np

from avis import kernels
from avis.bench.rows import Row, or_nan, time_calls
from avis.cli.common import fmt_us


def _sim_loop(rate_hz: float, mode: str, record_dir: str | None, clock: Any = None,
              apply_rt: bool = False, window: int | None = None):
    """A ControlLoop on the sim driver, in ``mode``, optionally recording (the daemon's tick)."""
    from avis.config import load_payload
    from avis.drivers.sim.driver import SimDriver

    from avis.runtime.bundle import prepare_bundle
    from avis.runtime.clock import SimClock
    from avis.runtime.loop import ControlLoop
    from avis.runtime.recorder import Recorder
    from avis.runtime.settings import runtime_settings

    cfg = load_payload()  # the loop-shaping roll-off defaults to min(500 Hz, rate / 4)
    rs = runtime_settings(cfg, rate_hz)
    if window is not None:
        rs = replace(rs, jitter_window=window)
    if not apply_rt:
        rs = replace(rs, realtime=False, lock_memory=False)
    drv = SimDriver(cfg, rate_hz, seed=3)
    drv.activate()
    rec = Recorder(record_dir, rate_hz, True, {}, prefix="bench") if record_dir else None
    loop = ControlLoop(drv, prepare_bundle(cfg, rate_hz), rs, clock if clock is not None else SimClock(), rec,
                       apply_rt=apply_rt)
    loop.set_mode(mode)
    loop.run(50)  # drains the mode request and warms the caches
    return loop


def full_tick_rows(quick: bool) -> list[Row]:
    """One full tick (read, supervise, control, limit, write, record) with the sim driver."""
    import tempfile

    rows = []
    n = 4_000 if quick else 40_000
    for mode, plain in (("passive", False), ("loop_shaping", False), ("lqg", False), ("lqg", True),
                        ("loop_shaping+ff", False), ("lqg+ff", False), ("loop_shaping+fxlms", False)):
        if plain and kernels.compiled is None:
            continue  # the rows above already ran the Python paths
        with tempfile.TemporaryDirectory() as d:
            with _maybe_disabled(plain):
                loop = _sim_loop(2000.0, mode, d)
                if "+" in mode:  # past the feedforward's warm-up, with its force applied
                    loop.run(int(round(loop.bundle.feedforward["model"].settle_s * 2000.0)) + 2000)
            med, p99 = time_calls(loop._tick, n, block=10, warmup=100)
            ok = loop.supervisor.fault is None and ("+" not in mode or loop.floor.gain == 1.0)
            loop.recorder.close()
            loop.driver.close()
        rows.append(Row("full tick, sim driver, recording", mode + (", numpy paths" if plain else ""), med, p99,
                        note="target <= 20 us" + ("" if ok else "; FAULT during run")))
    return rows


def _maybe_disabled(plain: bool):
    """``kernels.disabled()`` when ``plain``: the same case without the compiled kernels."""
    import contextlib

    return kernels.disabled() if plain else contextlib.nullcontext()


def lockstep_rows(quick: bool) -> list[Row]:
    """Simulated seconds per wall second of the lockstep loop (HIL tests' speed) at 2 kHz."""
    import tempfile

    seconds = 2.0 if quick else 20.0
    rows = []
    for mode, plain in (("loop_shaping", False), ("lqg", False), ("lqg", True)):
        if plain and kernels.compiled is None:
            continue
        with tempfile.TemporaryDirectory() as d:
            with _maybe_disabled(plain):
                loop = _sim_loop(2000.0, mode, d)
            t0, c0 = time.perf_counter(), time.process_time()
            loop.run_for(seconds)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            loop.recorder.close()
            loop.driver.close()
        # The process's CPU time too (loop and recorder thread): on a shared machine the wall
        # time holds whatever else ran, the CPU time what lockstep itself costs.
        rows.append(Row("lockstep HIL speed at 2 kHz", mode + (", numpy paths" if plain else ""),
                        wall / (seconds * 2000) * 1e6, value=seconds / wall, unit="x real time",
                        note=f"target >= 50x; median column is wall us per tick (mean); "
                             f"{seconds / cpu:.1f}x real time per CPU second ({cpu / (seconds * 2000) * 1e6:.2f} "
                             f"us CPU per tick)"))
    return rows


def loop_timing_rows(quick: bool) -> list[Row]:
    """Wall-clock loop timing at 1, 2, 5, 10 kHz: lateness percentiles and overruns."""
    from avis.runtime.clock import WallClock

    seconds = 1.0 if quick else 10.0
    rows = []
    variants = [("normal scheduling", False), ("SCHED_FIFO + mlock when permitted", True)]
    for rate in (1000.0, 2000.0, 5000.0, 10000.0):
        for label, rt in variants:
            loop = _sim_loop(rate, "loop_shaping", None, clock=WallClock(), apply_rt=rt,
                             window=int(seconds * rate) + 1000)
            loop.stats.reset()
            loop.run_for(seconds)
            s = loop.stats.summary()
            used = (loop.realtime or {}).get("scheduler", "SCHED_OTHER") if rt else "SCHED_OTHER"
            loop.driver.close()
            if rt:
                # Leave the benchmark thread as it was for the next case.
                try:
                    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
                except (OSError, AttributeError):
                    pass
            ticks = max(1, s["ticks"])
            rows.append(Row(f"loop timing {rate / 1000:g} kHz, {seconds:g} s", label,
                            or_nan(s["lateness_p50_us"]), or_nan(s["lateness_p99_us"]),
                            value=100.0 * s["overruns"] / ticks, unit="% overruns",
                            note=f"used {used}; max lateness {s['max_lateness_us']:.0f} us; "
                                 f"exec p50 {fmt_us(s['exec_p50_us'])} us"))
            if rt and used == "SCHED_OTHER":
                rows[-1] = replace(rows[-1], note=rows[-1].note + " (real-time not permitted here)")
    return rows


def memory_rows(quick: bool) -> list[Row]:
    """Resident size of the daemon while it records (sim driver, loop shaping active)."""
    import signal
    import subprocess
    import sys
    import tempfile

    from avis.client import Client

    seconds = 10.0 if quick else 600.0
    with tempfile.TemporaryDirectory() as d:
        sock = f"{d}/ctl.sock"
        proc = subprocess.Popen([sys.executable, "-m", "avis", "run", "--driver", "sim", "--record", f"{d}/rec",
                                 "--socket", sock, "--no-realtime", "--log-level", "WARNING"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            t_end = time.monotonic() + 30
            while not os.path.exists(sock) and time.monotonic() < t_end:
                time.sleep(0.1)
            with Client(sock) as c:
                c.call("mode", mode="loop_shaping")
            samples = []
            t0 = time.monotonic()
            while time.monotonic() - t0 < seconds and proc.poll() is None:
                time.sleep(min(5.0, seconds / 20))
                with open(f"/proc/{proc.pid}/status") as fh:
                    rss = next(int(ln.split()[1]) for ln in fh if ln.startswith("VmRSS"))
                samples.append((time.monotonic() - t0, rss / 1024))
            with Client(sock) as c:
                status = c.call("status").get("status", {})
        finally:
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=30)
    ts, mb = np.array(samples).T
    half = len(mb) // 2
    slope = np.polyfit(ts[half:], mb[half:], 1)[0] * 60 if len(mb) > 3 else float("nan")
    ticks = status.get("tick", 0)
    return [Row(f"daemon memory, {seconds:g} s recording at 2 kHz", "resident size", value=float(mb[-1]), unit="MiB",
                note=f"first sample {mb[0]:.1f} MiB, growth over the second half {slope:+.2f} MiB/min, "
                     f"{ticks} ticks, mode {status.get('mode')}")]
