"""``--scheduler`` and ``--workers`` of the batch jobs (``avis design --tune/--certify``, ``avis diagnose DIR/``).

Only argparse here: Dask is imported by :mod:`avis.tools.batch` when a job opens its map, never
when the command line is built (``avis --help`` and ``avis ctl`` stay light).
"""
from __future__ import annotations

import argparse
import contextlib
import os
from typing import Any, Iterator


def add_batch_arguments(parser: argparse.ArgumentParser, what: str) -> None:
    """Add ``--scheduler ADDRESS|local|serial`` and ``--workers N`` to a command's parser."""
    parser.add_argument("--scheduler", metavar="ADDRESS", default=None,
                        help=f"{what} on dask.distributed: a scheduler address (tcp://HOST:PORT), 'local' (a "
                             "LocalCluster of worker processes on this machine) or 'serial' (this process); "
                             "default: $DASK_SCHEDULER_ADDRESS if set, else local")
    parser.add_argument("--workers", metavar="N", type=int, default=None,
                        help="worker processes of the local cluster (default: one per CPU)")


def wants_cluster(args: argparse.Namespace) -> bool:
    """``--scheduler`` or ``--workers`` given, or ``DASK_SCHEDULER_ADDRESS`` set."""
    from avis.tools.batch import SCHEDULER_ENV

    return (getattr(args, "scheduler", None) is not None or getattr(args, "workers", None) is not None
            or bool(os.environ.get(SCHEDULER_ENV, "").strip()))


@contextlib.contextmanager
def open_map(args: argparse.Namespace, label: str, quiet: bool = False, chunk: int | None = None) -> Iterator[Any]:
    """The job's batch map from ``--scheduler``/``--workers`` (:func:`avis.tools.batch.resolve`)."""
    from avis.tools.batch import batch_map, resolve

    where = resolve(args.scheduler, args.workers)
    with batch_map(where, label, progress=False if quiet else None, chunk=chunk) as m:
        yield m
