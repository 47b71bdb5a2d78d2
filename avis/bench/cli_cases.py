"""Benchmark case ``cli_startup``: whole-process time of the light commands against Python itself.

Each command runs in a fresh interpreter through the installed ``avis`` console script (the
entry point a user types; ``python -m avis`` when the script is not beside this interpreter),
``N`` times; the row is the median wall time and its ratio to ``python -c pass`` measured in
the same run. ``avis ctl status`` talks to a socket that does not exist, so it measures the
start-up and the failed connect (exit 2), not a daemon's reply. Goal (issue 28): <= 0.2 s.
"""
from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from avis.bench.rows import Row

GOAL_S = 0.2


def avis_command() -> list[str]:
    """The ``avis`` entry point of this interpreter's environment."""
    script = Path(sys.executable).parent / "avis"
    return [str(script)] if script.is_file() and os.access(script, os.X_OK) else [sys.executable, "-m", "avis"]


def _wall_s(argv: list[str], n: int, env: dict[str, str]) -> list[float]:
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, check=False)
        out.append(time.perf_counter() - t0)
    return out


def cli_startup_rows(quick: bool, runs: int | None = None) -> list[Row]:
    """Median whole-process wall time of ``avis --version``, ``--help``, ``ctl status``.

    Parameters
    ----------
    quick : bool
        5 runs of each instead of 21.
    runs : int, optional
        Runs of each (overrides ``quick``).

    Returns
    -------
    list of Row
        ``python -c pass`` first, then each command with its ratio to it.
    """
    n = runs if runs is not None else (5 if quick else 21)
    avis = avis_command()
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, AVIS_SOCKET=str(Path(tmp) / "no-daemon.sock"))
        cases = [("python -c pass", [sys.executable, "-c", "pass"]),
                 ("avis --version", avis + ["--version"]),
                 ("avis --help", avis + ["--help"]),
                 ("avis ctl status (no daemon)", avis + ["ctl", "status"])]
        _wall_s(cases[1][1], 1, env)  # warm the page cache
        rows: list[Row] = []
        base = float("nan")
        for label, argv in cases:
            t = _wall_s(argv, n, env)
            med = statistics.median(t)
            if label.startswith("python"):
                base = med
                note = "the floor: the interpreter alone"
            else:
                verdict = "meets" if med <= GOAL_S else "misses"
                note = f"{med / base:.2f}x python; {verdict} the {GOAL_S:g} s goal"
            rows.append(Row("cli start-up (whole process)", label, med * 1e6, value=med, unit="s",
                            note=f"median of {n} (max {max(t):.3f} s); " + note))
        return rows
