"""The compiled hot-path kernels (:mod:`avis._kernels`), when they were built.

``avis._kernels`` is an optional C extension: ``pip install`` builds it where a C compiler
exists and installs without it where none does. Each user (the sim plant, the controller
step, the force limiter, the recorder) keeps its numpy/plain-float code as the reference and
as the fallback, and binds a kernel when it is built; the tests run both and compare them.

Set ``AVIS_PURE_PYTHON=1`` in the environment to run without the kernels (what a machine
without a compiler gets), for comparisons and benchmarks.
"""
from __future__ import annotations

import os
from contextlib import contextmanager
from types import ModuleType
from typing import Iterator

compiled: ModuleType | None
if os.environ.get("AVIS_PURE_PYTHON", "").strip() not in ("", "0"):
    compiled = None
else:
    try:
        from avis import _kernels as compiled
    except ImportError:  # built without a compiler: the Python paths run
        compiled = None


def describe() -> str:
    """``compiled`` or why not, for the status, the demo and the benchmark table."""
    if compiled is not None:
        return "compiled (avis._kernels)"
    if os.environ.get("AVIS_PURE_PYTHON", "").strip() not in ("", "0"):
        return "pure Python (AVIS_PURE_PYTHON set)"
    return "pure Python (avis._kernels not built: no C compiler at install time?)"


@contextmanager
def disabled() -> Iterator[None]:
    """Objects constructed inside bind no kernel and run their Python paths (for comparisons:
    the benchmarks measure both in one run, the tests compare them)."""
    global compiled
    saved, compiled = compiled, None
    try:
        yield
    finally:
        compiled = saved
