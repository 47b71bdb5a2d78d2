"""The benchmark suite behind ``avis bench``: every speed figure the project claims, measured in
one run beside the alternative a user would otherwise use.

Each case returns :class:`Row` objects (median, p99, and a free-form note). Timings are wall
clock (``time.perf_counter_ns``) on whatever machine runs them; the machine is printed with the
table. ``quick`` shortens every case so the whole suite is a smoke test that runs in CI. The
controller, driver and offline cases are here, the loop's in avis.bench.loop_cases.
"""
from __future__ import annotations

import time
from typing import Any, Callable, Iterable

import numpy as np

from avis import kernels
from avis.bench.cluster_scaling import cluster_scaling_rows
from avis.bench.loop_cases import full_tick_rows, lockstep_rows, loop_timing_rows, memory_rows
from avis.bench.rows import Row, format_table, machine_description, rows_to_json, time_calls

__all__ = ["CASES", "Row", "format_table", "machine_description", "rows_to_json", "run_cases"]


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
    # hinf (issue 30) when it was designed (slycot installed): its step must stay within 2x loop shaping's.
    for name in [n for n in ("loop_shaping", "lqg", "hinf") if n in designs.names and designs[n].ok]:
        with kernels.disabled():
            plain = designs.make(name)
        ctrl: Any = designs.make(name)  # an active design: a StepController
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
    from avis.drivers.emulators.pty import PtyPort
    from avis.drivers.serial import SerialDriver
    from avis.drivers.serial import protocol as sp

    n = 1_000 if quick else 10_000
    cmd = ActuatorCommand(np.array([0.1, -0.2, 0.3, -0.4]))
    rows = []
    for layout, floor in (("classic", True), ("classic", False), ("fd", True)):
        lay = load_layout(layout, floor)
        drv = CanDriver(rate_hz=2000, settings={"interface": "virtual", "channel": f"avis-bench-{layout}-{floor}", "layout": layout,
                                                "floor_sensors": floor})
        peer = can.Bus(interface="virtual", channel=f"avis-bench-{layout}-{floor}")
        samples = []
        for counter in range(16):
            msgs = []
            for spec in lay.sensors:
                v: dict[str, float] = {"Counter": counter, **{nm: 0 for nm, _, _ in spec.flags}}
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
        sdrv = SerialDriver(rate_hz=2000, settings={"port": str(Path(d) / "daq")})
        sdrv.activate()
        def board(i: int) -> None:
            port.read(0.0)  # the board takes the command bytes
            # The frame of tick i, its u16 sequence number continuing (encoded here, untimed): a
            # table of 4096 frames replayed from seq 0 made every tick after the 4096th a
            # reordered frame the driver waited out its read timeout for (50 ms "per tick").
            port.write(sp.encode_sensor(i & 0xFFFF, [0.001, 0.002, 0.003, 0.004], [-0.001] * 4))

        t = _time_driver_ticks(sdrv, board, cmd, n)
        sdrv.close()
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
    """Identification and diagnosis time for a 60 s, 2 kHz recording (20 s in quick mode)."""
    import subprocess
    import sys
    import tempfile

    seconds = 20.0 if quick else 60.0  # identify refuses less than ~20 s: the lines must resolve the modes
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
            # A command that failed is an error row: `avis bench` then exits non-zero (a smoke test).
            rows.append(Row(f"avis {name}, {seconds:g} s at 2 kHz, 12 columns",
                            "wall time" if proc.returncode == 0 else "error", value=wall, unit="s", note=note))
    return rows


def _long_recording_rows(quick: bool) -> list[Row]:
    from avis.bench.long_recordings import long_recording_rows

    return long_recording_rows(quick)


def _rig_rows(quick: bool) -> list[Row]:
    from avis.bench.rig_cases import rig_rows

    return rig_rows(quick)


def _diagnosis_effect_rows(quick: bool) -> list[Row]:
    from avis.bench.diagnosis_cases import diagnosis_effect_rows

    return diagnosis_effect_rows(quick)


def web_view_rows(quick: bool) -> list[Row]:
    """The daemon's tick with the live web view open and streaming, beside without (avis/bench/web.py)."""
    from avis.bench.web import web_view_rows as rows

    return rows(quick)


def _cli_startup_rows(quick: bool) -> list[Row]:
    from avis.bench.cli_cases import cli_startup_rows

    return cli_startup_rows(quick)


CASES: dict[str, Callable[[bool], list[Row]]] = {
    "controller": controller_step_rows,
    "tick": full_tick_rows,
    "lockstep": lockstep_rows,
    "drivers": driver_rows,
    "timing": loop_timing_rows,
    "offline": offline_rows,
    "diagnose_effects": _diagnosis_effect_rows,
    "memory": memory_rows,
    "long_recordings": _long_recording_rows,
    "rig": _rig_rows,
    "web": web_view_rows,
    "cluster_scaling": cluster_scaling_rows,
    "cli_startup": _cli_startup_rows,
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
