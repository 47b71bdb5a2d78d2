"""A compiled reference of the controller step, the floor of what this machine can do.

The same arithmetic as a discrete state-space step, x' = A x + B u, y = C x + D u, in C, built
with the system compiler into a temporary folder and timed *inside* C (so the Python call
overhead is not part of the floor). Used only by the benchmarks; skipped when no compiler.
"""
from __future__ import annotations

import ctypes
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

_SOURCE = r"""
#include <time.h>
#include <string.h>
static inline double now_ns(void) {
    struct timespec ts; clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}
/* Steps a state-space system n_steps times on inputs u (n_steps x nu); writes each step's
   duration [ns] into t_ns when per_step != 0, else the total into t_ns[0]. */
void ss_run(int nx, int nu, int ny, const double *A, const double *B, const double *C,
            const double *D, double *x, const double *u, double *y, long n_steps,
            double *t_ns, int per_step) {
    double xn[64];
    double t0 = now_ns();
    for (long k = 0; k < n_steps; ++k) {
        double ts = per_step ? now_ns() : 0.0;
        const double *uk = u + k * nu;
        double *yk = y + k * ny;
        for (int i = 0; i < ny; ++i) {
            double acc = 0.0;
            for (int j = 0; j < nx; ++j) acc += C[i * nx + j] * x[j];
            for (int j = 0; j < nu; ++j) acc += D[i * nu + j] * uk[j];
            yk[i] = acc;
        }
        for (int i = 0; i < nx; ++i) {
            double acc = 0.0;
            for (int j = 0; j < nx; ++j) acc += A[i * nx + j] * x[j];
            for (int j = 0; j < nu; ++j) acc += B[i * nu + j] * uk[j];
            xn[i] = acc;
        }
        memcpy(x, xn, sizeof(double) * nx);
        if (per_step) t_ns[k] = now_ns() - ts;
    }
    if (!per_step) t_ns[0] = now_ns() - t0;
}
"""


class CompiledStateSpace:
    """ctypes wrapper of the C step; ``None`` from :meth:`build` when no C compiler exists."""

    def __init__(self, lib: ctypes.CDLL, workdir: tempfile.TemporaryDirectory):
        self._lib, self._workdir = lib, workdir
        dp = ctypes.POINTER(ctypes.c_double)
        self._lib.ss_run.argtypes = [ctypes.c_int] * 3 + [dp] * 7 + [ctypes.c_long, dp, ctypes.c_int]

    @classmethod
    def build(cls) -> "CompiledStateSpace | None":
        cc = shutil.which("cc") or shutil.which("gcc")
        if cc is None:
            return None
        work = tempfile.TemporaryDirectory(prefix="avis-bench-")
        src, so = Path(work.name) / "ss.c", Path(work.name) / "ss.so"
        src.write_text(_SOURCE)
        try:
            subprocess.run([cc, "-O2", "-shared", "-fPIC", str(src), "-o", str(so)], check=True,
                           capture_output=True)
        except (subprocess.CalledProcessError, OSError):
            work.cleanup()
            return None
        return cls(ctypes.CDLL(str(so)), work)

    def run(self, A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, u: np.ndarray,
            per_step: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Step the system over inputs ``u`` (n, nu); returns (outputs (n, ny), times [ns])."""
        A, B, C, D = (np.ascontiguousarray(m, dtype=float) for m in (A, B, C, D))
        u = np.ascontiguousarray(u, dtype=float)
        nx, nu, ny, n = A.shape[0], B.shape[1], C.shape[0], u.shape[0]
        if nx > 64:
            raise ValueError("compiled reference supports at most 64 states")
        x = np.zeros(nx)
        y = np.zeros((n, ny))
        t = np.zeros(n if per_step else 1)
        p = lambda a: a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))  # noqa: E731
        self._lib.ss_run(nx, nu, ny, p(A), p(B), p(C), p(D), p(x), p(u), p(y), n, p(t), int(per_step))
        return y, t
