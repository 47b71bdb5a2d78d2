"""The benchmark table's rows and how they are measured and printed."""
from __future__ import annotations

import os
import platform
import time
from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np

from avis import kernels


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


def or_nan(value: float | None) -> float:
    """A status figure as a table number (``None``, not yet measured, becomes NaN)."""
    return float("nan") if value is None else float(value)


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
