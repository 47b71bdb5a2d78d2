"""Batch work on dask.distributed: the jobs that outgrow one process, and nothing of the loop.

Tuning a design (each candidate's objectives), certifying it over the uncertainty set (each
perturbed plant) and diagnosing a folder of recordings (each file) are many independent, pure
tasks. :func:`batch_map` opens where they run and hands back a map-like callable
``map_(fn, items) -> list`` (what ``scipy.optimize.differential_evolution(workers=...)`` takes):

* ``serial``: this process, one item after the other (:class:`SerialMap`; no Dask at all);
* ``local`` (the default): a ``distributed.LocalCluster`` of worker *processes* on this machine,
  one thread each (the work is numpy on small matrices: the GIL would serialise threads);
* an address (``tcp://host:8786``): a running scheduler of a real cluster. The environment
  variable ``DASK_SCHEDULER_ADDRESS`` names one when no ``--scheduler`` is given.

What makes a cluster run give the serial result: every task is a pure function of its item (no
state shared between tasks, nothing written), the results are put in the order of the items
(each task's key carries its index; completion order only drives the progress bar), and the
job's random draws are made from seeds fixed per item before anything is submitted. A worker
lost mid-run (killed, out of memory, its machine gone) loses nothing: the scheduler reruns the
tasks it held on the other workers (up to ``distributed.scheduler.allowed-failures`` times per
task, 3 by default), and since each task is pure a rerun gives what the first run would have.
An exception raised *by* a task is not retried (it would fail again): it is raised here.

The progress bar (tqdm, on stderr) is drawn only when stderr is a terminal.
"""
from __future__ import annotations

import contextlib
import itertools
import logging
import os
import sys
import uuid
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Iterator

from avis.errors import InputError

#: The environment variable naming a scheduler when ``--scheduler`` is not given (Dask's own name).
SCHEDULER_ENV = "DASK_SCHEDULER_ADDRESS"
#: The scheduler words that are not addresses.
SERIAL, LOCAL = "serial", "local"
#: Tasks a map sends per worker thread by default: few, since each costs the scheduler a round of
#: messages, but more than one, so that a slow group does not hold a whole generation alone.
TASKS_PER_THREAD = 2


@dataclass(frozen=True)
class Where:
    """Where a batch runs: ``kind`` serial, local or address; ``address`` for the last."""

    kind: str
    address: str | None = None
    workers: int | None = None

    def describe(self) -> str:
        """One line for a report: ``serial``, ``LocalCluster, 2 worker processes``, the address."""
        if self.kind == SERIAL:
            return "serial (this process)"
        if self.kind == LOCAL:
            return f"LocalCluster, {self.workers} worker processes"
        return f"scheduler {self.address}"


def resolve(scheduler: str | None = None, workers: int | None = None, default: str = LOCAL) -> Where:
    """Where a batch runs, from ``--scheduler``, then ``DASK_SCHEDULER_ADDRESS``, then ``default``.

    Parameters
    ----------
    scheduler : str, optional
        ``serial``, ``local`` or a scheduler address (``tcp://host:port``, ``host:port``).
    workers : int, optional
        Worker processes of a local cluster (default: every CPU of this machine).
    default : str
        ``local`` or ``serial`` when neither the argument nor the environment names one.

    Raises
    ------
    InputError
        An empty address, a worker count below 1, or ``workers`` given for a remote scheduler.
    """
    source = "--scheduler"
    if scheduler is None and os.environ.get(SCHEDULER_ENV, "").strip():
        scheduler, source = os.environ[SCHEDULER_ENV].strip(), SCHEDULER_ENV
    choice = (scheduler if scheduler is not None else default).strip()
    if not choice:
        raise InputError(f"{source}: empty scheduler address (give serial, local or tcp://HOST:PORT)")
    if workers is not None and workers < 1:
        raise InputError(f"--workers {workers}: needs at least 1")
    if choice == SERIAL:
        return Where(SERIAL)
    if choice == LOCAL:
        return Where(LOCAL, workers=workers or os.cpu_count() or 1)
    if workers is not None:
        raise InputError(f"--workers applies to a local cluster; the scheduler {choice} ({source}) has its own")
    if ":" not in choice:
        raise InputError(f"{source}: {choice!r} is neither serial, local nor an address (tcp://HOST:PORT)")
    return Where("address", address=choice)


def show_progress() -> bool:
    """Progress only on a terminal: a log file or a pipe gets no bar."""
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False


class _Bar:
    """One tqdm bar for every map of a job (its total grows with each map's items)."""

    def __init__(self, label: str, progress: bool | None):
        self.bar = None
        if progress if progress is not None else show_progress():
            from tqdm import tqdm

            self.bar = tqdm(total=0, desc=label, unit="task", file=sys.stderr, leave=False, dynamic_ncols=True)

    def add(self, n: int) -> None:
        if self.bar is not None:
            self.bar.total += n
            self.bar.refresh()

    def done(self, n: int = 1) -> None:
        if self.bar is not None:
            self.bar.update(n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


class SerialMap:
    """``map_(fn, items)`` in this process, in order: the reference a cluster run must equal."""

    def __init__(self, label: str = "batch", progress: bool | None = None):
        self.where = Where(SERIAL)
        self.tasks = 0
        self._bar = _Bar(label, progress)

    def __call__(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> list[Any]:
        """``[fn(item) for item in items]``, with progress."""
        items = list(items)
        self._bar.add(len(items))
        out = []
        for item in items:
            out.append(fn(item))
            self._bar.done()
        self.tasks += len(items)
        return out

    def each(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> list[Any]:
        """As calling the map, but a failed item gives its exception in its place instead of raising."""
        def guarded(item: Any) -> Any:
            try:
                return fn(item)
            except Exception as exc:
                return exc

        return self(guarded, items)

    def close(self) -> None:
        self._bar.close()


class DaskMap:
    """``map_(fn, items)`` on a dask.distributed client; results in the order of ``items``.

    ``fn`` is sent to the cluster once per distinct function object (scattered to every worker,
    so a large evaluator is not pickled into each task). The items go out in consecutive groups
    of ``chunk`` (one task each, its key ending in the group's index; default:
    :data:`TASKS_PER_THREAD` tasks per worker thread, so the scheduler's cost per task is paid a
    few times per worker, not once per item); the results are put back in item order.
    Completion order drives only the progress bar.

    Parameters
    ----------
    client : distributed.Client
    where : Where
        What the client is connected to (for the report).
    label : str
        The progress bar's and the task keys' prefix.
    progress : bool, optional
        Draw the bar; default: only when stderr is a terminal.
    chunk : int, optional
        Items per task (1: one task per item, as a folder's diagnosis has it).
    """

    def __init__(self, client: Any, where: Where, label: str = "batch", progress: bool | None = None,
                 chunk: int | None = None):
        self.client, self.where, self.label, self.chunk = client, where, label, chunk
        self.tasks = 0
        self._bar = _Bar(label, progress)
        self._calls = itertools.count()
        self._fn: tuple[Callable | None, Any] = (None, None)

    def _remote(self, fn: Callable) -> Any:
        if self._fn[0] is not fn:  # scipy and the jobs hand the same object every generation
            self._fn = (fn, self.client.scatter(fn, broadcast=True, hash=False))
        return self._fn[1]

    def threads(self) -> int:
        """Worker threads the cluster has now."""
        return max(1, sum(self.client.nthreads().values()))

    def __call__(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> list[Any]:
        """``[fn(item) for item in items]`` on the cluster (class docstring); a task's error is raised."""
        return self._run(fn, items, keep_errors=False)

    def each(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> list[Any]:
        """As calling the map, but a failed task's items give its exception in their places.

        What a task raises, and ``KilledWorker`` (a task whose workers died more often than the
        scheduler allows), end only that task: every other item still has its result.
        """
        return self._run(fn, items, keep_errors=True)

    def _run(self, fn: Callable[[Any], Any], items: Iterable[Any], keep_errors: bool) -> list[Any]:
        from distributed import as_completed

        items = list(items)
        if not items:
            return []
        remote = self._remote(fn)
        chunk = self.chunk or max(1, -(-len(items) // (TASKS_PER_THREAD * self.threads())))
        groups = [items[i:i + chunk] for i in range(0, len(items), chunk)]
        prefix = f"avis-{self.label}-{next(self._calls):05d}-{uuid.uuid4().hex[:8]}"
        keys = [f"{prefix}-{i:07d}" for i in range(len(groups))]
        futures = self.client.map(_apply, [remote] * len(groups), groups, key=keys, retries=0)
        sizes = {k: len(g) for k, g in zip(keys, groups)}
        self._bar.add(len(items))
        try:
            for f in as_completed(futures):
                self._bar.done(sizes[f.key])
            # Ordered by the index in the key, never by completion.
            if not keep_errors:
                out = [r for group in self.client.gather(futures) for r in group]  # raises a task's error
            else:
                out = []
                for f, g in zip(futures, groups):
                    exc = f.exception() if f.status == "error" else None
                    out += [exc] * len(g) if exc is not None else f.result()
        finally:
            for f in futures:
                f.release()
        self.tasks += len(groups)
        return out

    def close(self) -> None:
        self._bar.close()


def _apply(fn: Callable[[Any], Any], group: list[Any]) -> list[Any]:
    """One task: ``fn`` of each item of its group, in order (``fn`` arrives as the scattered object)."""
    return [fn(item) for item in group]


@contextlib.contextmanager
def batch_map(where: Where, label: str = "batch", progress: bool | None = None, chunk: int | None = None,
              connect_timeout_s: float = 10.0) -> Iterator[SerialMap | DaskMap]:
    """Open where a batch runs and yield its map (module docstring); closes what it opened.

    Parameters
    ----------
    where : Where
        From :func:`resolve`.
    label : str
        Name of the job (progress bar, task keys).
    progress : bool, optional
        Draw a progress bar; default: only when stderr is a terminal.
    chunk : int, optional
        Items per task on a cluster (:class:`DaskMap`).
    connect_timeout_s : float
        How long a scheduler address may take to answer [s].

    Raises
    ------
    InputError
        The scheduler at the address cannot be reached (named in the message).
    """
    if where.kind == SERIAL:
        serial = SerialMap(label, progress)
        try:
            yield serial
        finally:
            serial.close()
        return
    from distributed import Client, LocalCluster

    with contextlib.ExitStack() as stack:
        if where.kind == LOCAL:
            cluster = stack.enter_context(LocalCluster(
                n_workers=where.workers, threads_per_worker=1, processes=True, dashboard_address=None,
                silence_logs=logging.ERROR))
            client = stack.enter_context(Client(cluster))
        else:
            try:
                client = stack.enter_context(Client(where.address, timeout=f"{connect_timeout_s}s"))
            except (OSError, TimeoutError) as exc:
                raise InputError(f"cannot reach the Dask scheduler at {where.address}: {exc}") from None
        m = DaskMap(client, where, label, progress, chunk)
        stack.callback(m.close)
        yield m


def worker_count(m: SerialMap | DaskMap) -> int:
    """Worker threads the map's tasks run on (1 for serial)."""
    return 1 if isinstance(m, SerialMap) else m.threads()

