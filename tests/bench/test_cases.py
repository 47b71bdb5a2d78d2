"""Benchmarks (pytest-benchmark; run with ``--benchmark-enable``): the cost of one full tick
(read -> supervise -> control -> limit -> write -> record) with the simulated plant, and the
lockstep speed as a multiple of real time. Targets: tick <= 20 us median, lockstep >= 50x at
2 kHz. Each case runs with the compiled kernels (avis.kernels) and on the numpy paths. No timing
is asserted; the numbers are reported."""
from __future__ import annotations

import contextlib

import numpy as np
import pytest

from avis import kernels
from avis.config import load_payload
from avis.drivers.sim.driver import SimDriver
from avis.runtime.bundle import prepare_bundle
from avis.runtime.clock import SimClock
from avis.runtime.loop import ControlLoop
from avis.runtime.recorder import Recorder
from avis.runtime.settings import runtime_settings


@pytest.fixture(scope="module")
def bundle():
    cfg = load_payload()
    return cfg, prepare_bundle(cfg, runtime_settings(cfg).rate_hz)


PATHS = pytest.mark.parametrize("path", ["kernels", "numpy"])


def _loop(bundle, tmp_path, record: bool, mode: str = "loop_shaping", writer: str = "thread", path: str = "kernels"):
    if path == "kernels" and kernels.compiled is None:
        pytest.skip(kernels.describe())
    cfg, b = bundle
    rs = runtime_settings(cfg)
    with kernels.disabled() if path == "numpy" else contextlib.nullcontext():
        # (the controllers were designed with kernels: the numpy case rebuilds them)
        if path == "numpy":
            b = prepare_bundle(cfg, rs.rate_hz)
        drv = SimDriver(cfg, rs.rate_hz, seed=3)
        drv.activate()  # (the sim driver builds its plant here)
        rec = Recorder(tmp_path, rs.rate_hz, True, {}, prefix="bench", writer=writer) if record else None
        loop = ControlLoop(drv, b, rs, SimClock(), rec)
    assert (drv.plant._kern is None) == (path == "numpy")
    loop.set_mode(mode)
    loop.run(200)
    return loop


@PATHS
@pytest.mark.parametrize("mode", ["loop_shaping", "lqg"])
def test_bench_full_tick_with_sim_driver(benchmark, bundle, tmp_path, mode, path):
    loop = _loop(bundle, tmp_path, record=True, mode=mode, path=path)
    benchmark.extra_info["target_us"] = 20.0
    benchmark(loop._tick)
    assert loop.supervisor.fault is None and loop.mode == mode
    if loop.recorder is not None:
        loop.recorder.close()


@PATHS
@pytest.mark.parametrize("writer", ["none", "thread", "process"])
def test_bench_lockstep_speed(benchmark, bundle, tmp_path, writer, path):
    loop = _loop(bundle, tmp_path, record=writer != "none", writer="thread" if writer == "none" else writer,
                 path=path)
    ticks = 2000  # one simulated second at 2 kHz per round
    benchmark.pedantic(loop.run, args=(ticks,), rounds=3, iterations=1)
    stats = getattr(benchmark, "stats", None)
    if stats is not None and stats.stats.median:
        benchmark.extra_info["realtime_factor"] = (ticks / 2000.0) / stats.stats.median
    benchmark.extra_info["target_realtime_factor"] = 50.0
    assert loop.supervisor.fault is None
    assert np.all(np.isfinite(loop.limiter.out))
    if loop.recorder is not None:
        loop.recorder.close()


def test_every_quick_case_of_the_hot_path_runs_without_an_error_row():
    """run_cases turns a broken case into an ``error`` row so the others still report; that
    must not hide a broken case from the suite (a NameError once did)."""
    from avis.bench.cases import run_cases

    rows = run_cases(["controller", "tick", "lockstep"], quick=True)
    assert rows and not [r for r in rows if r.variant == "error"], [r.note for r in rows if r.variant == "error"]


def test_cli_startup_case_runs_the_entry_point():
    """The cli_startup case times the real commands (each exits as it should) against Python."""
    from avis.bench.cli_cases import avis_command, cli_startup_rows
    import subprocess

    assert subprocess.run(avis_command() + ["--version"], capture_output=True, timeout=60).returncode == 0
    rows = cli_startup_rows(quick=True, runs=1)
    assert [r.variant for r in rows] == ["python -c pass", "avis --version", "avis --help",
                                         "avis ctl status (no daemon)"]
    assert all(r.value is not None and r.value > 0 and r.unit == "s" for r in rows)
    assert "x python" in rows[1].note
