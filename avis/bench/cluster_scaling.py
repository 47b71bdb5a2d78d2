"""Benchmark case ``cluster_scaling``: the loop-shaping tuner on dask.distributed, 1, 2 and all local workers.

One short differential-evolution run (the default payload, weight 0.3, a fixed seed; the real
tuning is 3 weights x 40 generations of the same generations) is timed

* serially in this process through the same deferred search (the reference: every cluster run
  must give its result exactly, and the row says whether it did), which also measures the time
  of each candidate's evaluation (the task) and the fixed part outside the candidates (the
  evaluators built, the chosen design realised and judged on the fine grid);
* on a ``LocalCluster`` of 1, 2 and all local worker processes (one thread each; start-up timed
  apart, not in the run);

with the workers' own compute time of the tasks (Dask's task stream: a candidate slower there
than serially is CPU contention, not the cluster's overhead), and the cluster's cost is
measured apart with no-op tasks on the one-worker cluster: the round
trip of one map (one generation's barrier: submit, wait, gather) and the cost per extra task.
From those the time of one generation on w workers is projected as

    T_gen(w) = n t / w + h + k w o        (n candidates of t each, h the round trip, o per task;
                                            :class:`avis.tools.batch.DaskMap` sends k = 2 tasks a worker)

and the tuning's speed-up on 8 workers as (F + G n t) / (F + G T_gen(8)) for the real budget
(G = 3 x 41 generations of n = 64). This machine has 2 cores shared with whatever else runs, so
8 workers can only be projected here, and the measured 2-worker figure is a floor of what 2
free cores give.
"""
from __future__ import annotations

import os
import time
from typing import Any, Callable

import numpy as np

from avis.bench.rows import Row

#: The goal of issue 28 for 8 workers against one.
GOAL_X = 6.0
#: The real tuning: generations (initial population + maxiter), weights, candidates a generation
#: (popsize 10 x 6 parameters, rounded up to a power of two by the Sobol initialisation).
REAL_GENERATIONS, REAL_WEIGHTS, REAL_CANDIDATES = 41, 3, 64


class _TimedMap:
    """The serial map, timing each call of ``fn`` (the tasks' own time)."""

    def __init__(self) -> None:
        self.seconds: list[float] = []
        self.calls = 0

    def __call__(self, fn: Callable[[Any], Any], items) -> list:
        self.calls += 1
        out = []
        for item in items:
            t0 = time.perf_counter()
            out.append(fn(item))
            self.seconds.append(time.perf_counter() - t0)
        return out


def _noop(x: Any) -> Any:
    return x


def cluster_scaling_rows(quick: bool) -> list[Row]:
    """Serial, 1, 2 and all local workers; per-task time and overhead; the 8-worker projection."""
    import importlib
    import logging

    from distributed import Client, LocalCluster

    from avis.config import load_payload
    from avis.controllers.tuning import tune_loop_shaping
    from avis.tools.batch import DaskMap, Where

    p = load_payload().table
    kw: dict[str, Any] = dict(maxiter=1 if quick else 4, popsize=2 if quick else 10, weights=(0.3,), seed=0)

    def tune(map_: Any):
        t0 = time.perf_counter()
        r = tune_loop_shaping(p, 2000.0, 20.0, 1e-4, map_=map_, **kw)
        return r, time.perf_counter() - t0

    timed = _TimedMap()
    ref, t_serial = tune(timed)
    n_tasks = len(timed.seconds)
    t_task = float(np.mean(timed.seconds))
    fixed = t_serial - float(np.sum(timed.seconds))
    per_gen = n_tasks / timed.calls
    rows = [Row("cluster_scaling: tuning", f"serial, this process ({n_tasks} candidates, {timed.calls} generations)",
                value=t_serial, unit="s",
                note=f"task (one candidate) mean {t_task * 1e3:.1f} ms, median {np.median(timed.seconds) * 1e3:.1f} ms; "
                     f"fixed part {fixed:.2f} s")]
    cpus = os.cpu_count() or 1
    counts = sorted({1, 2, cpus})
    h = o = float("nan")
    walls: dict[int, float] = {}
    for w in counts:
        t0 = time.perf_counter()
        with LocalCluster(n_workers=w, threads_per_worker=1, processes=True, dashboard_address=None,
                          silence_logs=logging.ERROR) as lc, Client(lc) as client:
            client.wait_for_workers(w)
            start = time.perf_counter() - t0
            m = DaskMap(client, Where("local", workers=w), "bench", progress=False)
            # Warm-up: the workers import the tuner once (what a long run pays once, not per generation).
            client.run(importlib.import_module, "avis.controllers.tuning")
            from distributed import get_task_stream

            with get_task_stream(client) as stream:
                res, wall = tune(m)
            walls[w] = wall
            compute = sum(ss["stop"] - ss["start"] for t in stream.data for ss in t.get("startstops", ())
                          if ss.get("action") == "compute")
            same = (res.parameters, res.objectives, res.runs, res.evaluations) == (
                ref.parameters, ref.objectives, ref.runs, ref.evaluations)
            if w == 1:
                h, o = _overheads(client, lc.scheduler_address)
            m.close()
        label = f"LocalCluster, {w} worker" + ("s" if w > 1 else "") + (" (all local)" if w == cpus else "")
        rows.append(Row("cluster_scaling: tuning", label, value=wall, unit="s",
                        note=f"{walls[1] / wall:.2f}x one worker, {t_serial / wall:.2f}x serial; the workers computed "
                             f"{compute:.1f} s ({compute / n_tasks * 1e3:.1f} ms a candidate; serial {t_task * 1e3:.1f}); "
                             f"start-up {start:.1f} s (not in the run); identical to serial: {'yes' if same else 'NO'}"))
    rows.append(Row("cluster_scaling: overhead", "per map round trip (one generation's barrier)",
                    median_us=h * 1e6, note=f"per extra task {o * 1e3:.2f} ms (no-op tasks, one worker)"))
    rows.append(_projection(t_task, fixed, h, o, per_gen))
    return rows


def _overheads(client: Any, address: str) -> tuple[float, float]:
    """(round trip of a one-task map, cost per extra task) [s], from no-op tasks."""
    from avis.tools.batch import DaskMap, Where

    m = DaskMap(client, Where("address", address), "overhead", progress=False, chunk=1)
    m(_noop, [0])
    one = []
    for _ in range(15):
        t0 = time.perf_counter()
        m(_noop, [0])
        one.append(time.perf_counter() - t0)
    many = []
    for _ in range(3):
        t0 = time.perf_counter()
        m(_noop, list(range(200)))
        many.append(time.perf_counter() - t0)
    h = float(np.median(one))
    return h, max(0.0, (float(np.median(many)) - h) / 199)


def _projection(t: float, fixed: float, h: float, o: float, per_gen: float) -> Row:
    """The 8-worker speed-up of the real tuning budget from the measured t, h, o (module docstring)."""
    from avis.tools.batch import TASKS_PER_THREAD

    n, g = REAL_CANDIDATES, REAL_GENERATIONS * REAL_WEIGHTS

    def wall(w: int) -> float:
        return fixed + g * (n * t / w + h + TASKS_PER_THREAD * w * o)

    one, eight = wall(1), wall(8)
    x = one / eight
    return Row("cluster_scaling: projected", "8 workers vs 1, real budget (3 x 41 generations of 64)",
               value=x, unit="x",
               note=f"projected from task {t * 1e3:.1f} ms, round trip {h * 1e3:.1f} ms, {o * 1e3:.2f} ms a task, "
                    f"fixed {fixed:.2f} s: 1 worker {one:.0f} s, 8 workers {eight:.0f} s; goal >= {GOAL_X:g}x "
                    f"{'met' if x >= GOAL_X else 'NOT met'} (projected: this machine has {os.cpu_count()} cores, "
                    f"shared; the bench ran {per_gen:.0f} candidates a generation)")
