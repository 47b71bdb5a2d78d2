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
from dataclasses import asdict, dataclass, field
from typing import Callable, Iterable

import numpy as np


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
            f"{platform.system()} {platform.release()}")


# -- controller step --------------------------------------------------------------------------
def controller_step_rows(quick: bool) -> list[Row]:
    """The project's step object vs dlsim per sample vs plain numpy vs compiled C, per design."""
    import scipy.signal

    from avis.config import load_payload
    from avis.controllers import design_controllers

    from .bench_kernel import CompiledStateSpace

    n = 5_000 if quick else 100_000
    designs = design_controllers(load_payload(), rate_hz=2000.0)
    compiled = CompiledStateSpace.build()
    rng = np.random.default_rng(0)
    rows: list[Row] = []
    for name in ("loop_shaping", "lqg"):
        ctrl = designs.make(name)
        A, B, C, D = ctrl.A, ctrl.B, ctrl.C, ctrl.D
        u = rng.standard_normal((n + 1000, 4)) * 1e-3
        k = [0]

        def project() -> None:
            i = k[0] = (k[0] + 1) % n
            ctrl.step(u[i])

        med, p99 = time_calls(project, n)
        rows.append(Row(f"controller step ({name}, {A.shape[0]} states)", "avis StepController", med, p99))
        base = med
        x = np.zeros(A.shape[0])
        state = {"x": x}

        def naive() -> None:
            i = k[0] = (k[0] + 1) % n
            xs = state["x"]
            _y = C @ xs + D @ u[i]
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


CASES: dict[str, Callable[[bool], list[Row]]] = {
    "controller": controller_step_rows,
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
