"""The benchmark suite behind ``avis bench``: every speed figure the project claims, measured in
one run beside the alternative a user would otherwise use.

Each case returns :class:`Row` objects (median, p99, and a free-form note). Timings are wall
clock (``time.perf_counter_ns``) on whatever machine runs them; the machine is printed with the
table. ``quick`` shortens every case so the whole suite is a smoke test that runs in CI.
"""
from __future__ import annotations

import os
import platform
import time
from dataclasses import asdict, dataclass, replace
from typing import Callable, Iterable

import numpy as np

from avis import kernels

from avis.cli.common import fmt_us


@dataclass(frozen=True)
class Row:
    """One line of the benchmark table.

    Attributes
    ----------
    case : str
        What was measured.
    variant : str
        Which implementation / setting.
    median_us, p99_us : float
        Per-operation time [us] (NaN where a case reports a rate instead).
    value : float or None
        A case-specific figure (e.g. simulated seconds per wall second), with ``unit``.
    unit : str
    note : str
    """

    case: str
    variant: str
    median_us: float = float("nan")
    p99_us: float = float("nan")
    value: float | None = None
    unit: str = ""
    note: str = ""


def time_calls(fn: Callable[[], object], n: int, block: int = 20, warmup: int = 200) -> tuple[float, float]:
    """Median and p99 per call [us] of ``fn``, timed in blocks of ``block`` calls.

    Timing blocks rather than single calls keeps the timer's own cost (~50 ns) out of the
    figure; the p99 is over blocks, so it shows jitter at the block scale.
    """
    for _ in range(warmup):
        fn()
    nb = max(1, n // block)
    t = np.empty(nb)
    pc = time.perf_counter_ns
    for b in range(nb):
        t0 = pc()
        for _ in range(block):
            fn()
        t[b] = (pc() - t0) / block
    return float(np.median(t) / 1e3), float(np.percentile(t, 99) / 1e3)


def machine_description() -> str:
    """One line naming the machine the table ran on."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return (f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}, "
            f"{platform.system()} {platform.release()}; hot-path kernels {kernels.describe()}")


# -- controller step --------------------------------------------------------------------------
def _kernel_label(obj: object) -> str:
    return "compiled kernel" if getattr(obj, "_kern", None) is not None else "numpy path"


def controller_step_rows(quick: bool) -> list[Row]:
    """The project's step object vs dlsim per sample vs plain numpy vs compiled C, per design."""
    import scipy.signal

    from avis.config import load_payload
    from avis.controllers import design_controllers

    from avis.bench.kernel_floor import CompiledStateSpace

    n = 5_000 if quick else 100_000
    designs = design_controllers(load_payload(), rate_hz=2000.0)
    compiled = CompiledStateSpace.build()
    rng = np.random.default_rng(0)
    rows: list[Row] = []
    for name in ("loop_shaping", "lqg"):
        with kernels.disabled():
            plain = designs.make(name)
        ctrl = designs.make(name)
        A, B, C, D = ctrl.A, ctrl.B, ctrl.C, ctrl.D
        u = rng.standard_normal((n + 1000, 4)) * 1e-3
        k = [0]
        base = float("nan")
        for obj, label in ((ctrl, f"avis StepController, {_kernel_label(ctrl)}"),
                           (plain, "avis StepController, numpy path")):
            if obj is plain and ctrl._kern is None:
                continue  # no kernel: the row above is already the numpy path

            def project(obj=obj) -> None:
                i = k[0] = (k[0] + 1) % n
                obj.step(u[i])

            med, p99 = time_calls(project, n)
            if obj is ctrl:
                base = med
                rows.append(Row(f"controller step ({name}, {A.shape[0]} states)", label, med, p99))
            else:
                rows.append(Row(f"controller step ({name})", label, med, p99, note=f"{med / base:.1f}x avis"))
        x = np.zeros(A.shape[0])
        state = {"x": x}

        def naive() -> None:
            i = k[0] = (k[0] + 1) % n
            xs = state["x"]
            _y = C @ xs + D @ u[i]  # the output, as a controller must compute it
            state["x"] = A @ xs + B @ u[i]

        med, p99 = time_calls(naive, n)
        rows.append(Row(f"controller step ({name})", "numpy x = A x + B u", med, p99, note=f"{med / base:.1f}x avis"))
        sysd = (A, B, C, D, 1 / 2000.0)
        u2 = np.zeros((2, 4))
        st = {"x": np.zeros(A.shape[0])}

        def dlsim_step() -> None:
            i = k[0] = (k[0] + 1) % n
            u2[0] = u[i]
            _, _y, xo = scipy.signal.dlsim(sysd, u2, x0=st["x"])
            st["x"] = xo[1]

        med, p99 = time_calls(dlsim_step, n // 10, block=5, warmup=20)
        rows.append(Row(f"controller step ({name})", "scipy.signal.dlsim per sample", med, p99,
                        note=f"{med / base:.1f}x avis"))
        if compiled is not None:
            _, t = compiled.run(A, B, C, D, u[:n], per_step=False)
            floor = float(t[0]) / n / 1e3
            _, ts = compiled.run(A, B, C, D, u[:n], per_step=True)
            rows.append(Row(f"controller step ({name})", "compiled C (floor)", floor, float(np.percentile(ts, 99) / 1e3),
                            note=f"avis is {base / floor:.0f}x the floor"))
        else:
            rows.append(Row(f"controller step ({name})", "compiled C (floor)", note="no C compiler: skipped"))
    return rows


def _sim_loop(rate_hz: float, mode: str, record_dir: str | None, clock: object | None = None,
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
    loop = ControlLoop(drv, prepare_bundle(cfg, rate_hz), rs, clock or SimClock(), rec, apply_rt=apply_rt)
    loop.set_mode(mode)
    loop.run(50)  # drains the mode request and warms the caches
    return loop


def full_tick_rows(quick: bool) -> list[Row]:
    """One full tick (read, supervise, control, limit, write, record) with the sim driver."""
    import tempfile

    rows = []
    n = 4_000 if quick else 40_000
    for mode, plain in (("passive", False), ("loop_shaping", False), ("observer", False), ("observer", True)):
        if plain and kernels.compiled is None:
            continue  # the rows above already ran the Python paths
        with tempfile.TemporaryDirectory() as d:
            with _maybe_disabled(plain):
                loop = _sim_loop(2000.0, mode, d)
            med, p99 = time_calls(loop._tick, n, block=10, warmup=100)
            ok = loop.supervisor.fault is None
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
    for mode, plain in (("loop_shaping", False), ("observer", False), ("observer", True)):
        if plain and kernels.compiled is None:
            continue
        with tempfile.TemporaryDirectory() as d:
            with _maybe_disabled(plain):
                loop = _sim_loop(2000.0, mode, d)
            t0 = time.perf_counter()
            loop.run_for(seconds)
            wall = time.perf_counter() - t0
            loop.recorder.close()
            loop.driver.close()
        rows.append(Row("lockstep HIL speed at 2 kHz", mode + (", numpy paths" if plain else ""),
                        wall / (seconds * 2000) * 1e6, value=seconds / wall, unit="x real time",
                        note="target >= 50x; median column is wall us per tick (mean)"))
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
                            _or_nan(s["lateness_p50_us"]), _or_nan(s["lateness_p99_us"]),
                            value=100.0 * s["overruns"] / ticks, unit="% overruns",
                            note=f"used {used}; max lateness {s['max_lateness_us']:.0f} us; "
                                 f"exec p50 {fmt_us(s['exec_p50_us'])} us"))
            if rt and used == "SCHED_OTHER":
                rows[-1] = replace(rows[-1], note=rows[-1].note + " (real-time not permitted here)")
    return rows


def _or_nan(value: float | None) -> float:
    """A status figure as a table number (``None``, not yet measured, becomes NaN)."""
    return float("nan") if value is None else float(value)


def _time_driver_ticks(drv: object, peer_side: Callable[[int], None], cmd: object, n: int,
                       warmup: int = 50) -> np.ndarray:
    """Per-tick driver cost [ns]: the peer's side (not timed) then read() + write() (timed)."""
    pc = time.perf_counter_ns
    t = np.empty(n)
    for i in range(n + warmup):
        peer_side(i)
        t0 = pc()
        drv.read()  # type: ignore[attr-defined]
        drv.write(cmd)  # type: ignore[attr-defined]
        if i >= warmup:
            t[i - warmup] = pc() - t0
    return t


def driver_rows(quick: bool) -> list[Row]:
    """CAN (virtual bus) and serial (pty) per-tick driver cost: encode, send, receive, decode."""
    import tempfile
    from pathlib import Path

    import can

    from avis.drivers.base import ActuatorCommand
    from avis.drivers.can import CanDriver, load_layout
    from avis.drivers.emulators.core import PtyPort
    from avis.drivers.serial import SerialDriver
    from avis.drivers.serial import protocol as sp

    n = 1_000 if quick else 10_000
    cmd = ActuatorCommand(np.array([0.1, -0.2, 0.3, -0.4]))
    rows = []
    for layout, floor in (("classic", True), ("classic", False), ("fd", True)):
        lay = load_layout(layout, floor)
        drv = CanDriver(rate_hz=2000, settings={"channel": f"avis-bench-{layout}-{floor}", "layout": layout,
                                                "floor_sensors": floor})
        peer = can.Bus(interface="virtual", channel=f"avis-bench-{layout}-{floor}")
        samples = []
        for counter in range(16):
            msgs = []
            for spec in lay.sensors:
                v = {"Counter": counter, **{nm: 0 for nm, _, _ in spec.flags}}
                v.update({nm: 0.001 * (ch + 1) for nm, ch, _ in spec.channels})
                m = spec.can_message()
                m.data = spec.encode(v)
                msgs.append(m)
            samples.append(msgs)
        drv.activate()

        def node(i: int) -> None:
            while peer.recv(0.0) is not None:  # the node takes the commands
                pass
            for m in samples[i % 16]:
                peer.send(m)

        t = _time_driver_ticks(drv, node, cmd, n)
        drv.close()
        peer.shutdown()
        frames = len(lay.commands) + len(lay.sensors)
        rows.append(Row("CAN driver per tick (virtual bus)",
                        f"{layout} layout, {frames} frames" + ("" if floor else " (no floor sensors)"),
                        float(np.median(t) / 1e3), float(np.percentile(t, 99) / 1e3),
                        note="encode + send + receive + decode; target <= 30 us"))
    with tempfile.TemporaryDirectory() as d:
        port = PtyPort(Path(d) / "daq")
        drv = SerialDriver(rate_hz=2000, settings={"port": str(Path(d) / "daq")})
        drv.activate()
        frames = [sp.encode_sensor(k, [0.001, 0.002, 0.003, 0.004], [-0.001] * 4) for k in range(1 << 12)]

        def board(i: int) -> None:
            port.read(0.0)  # the board takes the command bytes
            port.write(frames[i % len(frames)])

        t = _time_driver_ticks(drv, board, cmd, n)
        drv.close()
        port.close()
    rows.append(Row("serial driver per tick (pty)", "framed binary + CRC-16", float(np.median(t) / 1e3),
                    float(np.percentile(t, 99) / 1e3), note="encode + write + read + decode"))
    return rows


def _recording(seconds: float, directory: str) -> str:
    from avis.config import load_payload
    from avis.drivers.sim.recording import simulate_recording
    from avis.drivers.sim.settings import SimSettings

    cfg = load_payload()
    path = f"{directory}/bench.csv"
    simulate_recording(cfg, SimSettings.from_config(cfg), seconds, 2000.0, "random", seed=1, path=path)
    return path


def offline_rows(quick: bool) -> list[Row]:
    """Identification and diagnosis time for a 60 s, 2 kHz recording (10 s in quick mode)."""
    import subprocess
    import sys
    import tempfile

    seconds = 10.0 if quick else 60.0
    rows = []
    with tempfile.TemporaryDirectory() as d:
        rec = _recording(seconds, d)
        for name, argv, target in (
            ("identify", ["identify", rec, "--json", f"{d}/id.json"], 5.0),
            ("diagnose", ["diagnose", rec, "--json", f"{d}/dg.json"], 30.0),
        ):
            t0 = time.perf_counter()
            proc = subprocess.run([sys.executable, "-m", "avis", *argv], capture_output=True, text=True)
            wall = time.perf_counter() - t0
            note = f"target <= {target:g} s for 60 s; includes interpreter start"
            if proc.returncode != 0:
                note = f"exit {proc.returncode}: {proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else ''}"
            rows.append(Row(f"avis {name}, {seconds:g} s at 2 kHz, 12 columns", "wall time", value=wall, unit="s",
                            note=note))
    return rows


def memory_rows(quick: bool) -> list[Row]:
    """Resident size of the daemon while it records (sim driver, loop shaping active)."""
    import json
    import signal
    import socket
    import subprocess
    import sys
    import tempfile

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
            with socket.socket(socket.AF_UNIX) as s:
                s.connect(sock)
                s.sendall(b'{"cmd": "mode", "mode": "loop_shaping"}\n')
                s.recv(65536)
            samples = []
            t0 = time.monotonic()
            while time.monotonic() - t0 < seconds and proc.poll() is None:
                time.sleep(min(5.0, seconds / 20))
                with open(f"/proc/{proc.pid}/status") as fh:
                    rss = next(int(ln.split()[1]) for ln in fh if ln.startswith("VmRSS"))
                samples.append((time.monotonic() - t0, rss / 1024))
            with socket.socket(socket.AF_UNIX) as s:
                s.connect(sock)
                s.sendall(b'{"cmd": "status"}\n')
                status = json.loads(s.makefile().readline()).get("status", {})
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


def web_view_rows(quick: bool) -> list[Row]:
    """The daemon's tick with the live web view open and streaming, beside without (avis/bench/web.py)."""
    from avis.bench.web import web_view_rows as rows

    return rows(quick)


CASES: dict[str, Callable[[bool], list[Row]]] = {
    "controller": controller_step_rows,
    "tick": full_tick_rows,
    "lockstep": lockstep_rows,
    "drivers": driver_rows,
    "timing": loop_timing_rows,
    "offline": offline_rows,
    "memory": memory_rows,
    "web": web_view_rows,
}


def run_cases(names: Iterable[str] | None = None, quick: bool = False,
              progress: Callable[[str], None] | None = None) -> list[Row]:
    """Run the named cases (all when ``None``) and return their rows."""
    rows: list[Row] = []
    for name in names or CASES:
        if progress:
            progress(name)
        try:
            rows.extend(CASES[name](quick))
        except Exception as exc:  # a broken case must not hide the others' figures
            rows.append(Row(name, "error", note=f"{type(exc).__name__}: {exc}"))
    return rows


def format_table(rows: list[Row]) -> str:
    """A plain-text table (also valid Markdown)."""
    head = "| case | variant | median [us] | p99 [us] | value | note |\n|---|---|---:|---:|---:|---|"
    lines = [head]
    for r in rows:
        med = "" if np.isnan(r.median_us) else f"{r.median_us:.2f}"
        p99 = "" if np.isnan(r.p99_us) else f"{r.p99_us:.2f}"
        val = "" if r.value is None else f"{r.value:.4g} {r.unit}".strip()
        lines.append(f"| {r.case} | {r.variant} | {med} | {p99} | {val} | {r.note} |")
    return "\n".join(lines)


def rows_to_json(rows: list[Row]) -> list[dict]:
    return [asdict(r) for r in rows]
