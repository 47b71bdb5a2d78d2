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

import numpy as np

#: Set in the environment: run without the kernels.
PURE_PYTHON = os.environ.get("AVIS_PURE_PYTHON", "").strip() not in ("", "0")

compiled: ModuleType | None = None
_off = "pure Python (AVIS_PURE_PYTHON set)"
if not PURE_PYTHON:
    try:
        import avis._kernels as _compiled_module

        compiled = _compiled_module
    except ImportError:  # built without a compiler: the Python paths run
        _off = "pure Python (avis._kernels not built: no C compiler at install time?)"


def describe() -> str:
    """``compiled`` or why not, for the status, the demo and the benchmark table."""
    return "compiled (avis._kernels)" if compiled is not None else _off


def as_float4(values: object) -> np.ndarray:
    """Four values as the contiguous float64 array a kernel takes (what numpy would accept)."""
    return np.ascontiguousarray(values, dtype=float).reshape(4)


@contextmanager
def disabled() -> Iterator[None]:
    """Objects constructed inside bind no kernel and run their Python paths (for comparisons:
    the benchmarks measure both in one run, the tests compare them)."""
    global compiled, _off
    saved = compiled, _off
    compiled, _off = None, "pure Python (kernels disabled for a comparison)"
    try:
        yield
    finally:
        compiled, _off = saved
