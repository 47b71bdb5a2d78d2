"""Batch work on dask.distributed (tools/batch.py): a LocalCluster of two worker processes.

One cluster for the module (its start-up is the expensive part). What is asserted: a cluster
run equals the serial run exactly for a fixed seed (tuning, certification, a folder's rows, in
item order); a worker killed in the middle of a run is survived (its task reruns elsewhere and
the result is still the serial one); no progress output when stderr is not a terminal; the
command line's --scheduler, its summary tables and its exit statuses.
"""
from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avis.cli.main import main
from avis.errors import InputError
from avis.tools.batch import SCHEDULER_ENV, DaskMap, SerialMap, Where, batch_map, resolve, worker_count

RATE = 2000.0


@pytest.fixture(scope="module")
def cluster():
    import sys

    import cloudpickle
    from distributed import Client, LocalCluster

    # This module's helpers travel by value: the workers need not import the test suite.
    cloudpickle.register_pickle_by_value(sys.modules[__name__])

    with LocalCluster(processes=True, n_workers=2, threads_per_worker=1, dashboard_address=None,
                      silence_logs=logging.ERROR) as lc, Client(lc) as client:
        client.wait_for_workers(2)
        yield client, lc.scheduler_address


@pytest.fixture
def dask_map(cluster):
    client, address = cluster
    m = DaskMap(client, Where("address", address), "test", progress=None)
    yield m
    m.close()


class KillOnce:
    """``fn(item)``, but the worker that first runs item ``victim`` dies there (os._exit).

    The marker file, created exclusively, makes it happen once: the rerun finds it and succeeds.
    """

    def __init__(self, fn, marker: Path, victim: int, client_pid: int):
        self.fn, self.marker, self.victim, self.client_pid = fn, str(marker), victim, client_pid

    def __call__(self, pair):
        i, item = pair
        if i == self.victim and os.getpid() != self.client_pid:
            try:
                fd = os.open(self.marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                pass
            else:
                os.write(fd, str(os.getpid()).encode())
                os.close(fd)
                os._exit(1)  # the worker process, mid-run, with its task unfinished
        return self.fn(item)


class KillingMap:
    """A batch map whose first call loses the worker running its middle item."""

    def __init__(self, inner: DaskMap, marker: Path):
        self.inner, self.marker, self.calls = inner, marker, 0

    def __call__(self, fn, items):
        items = list(items)
        victim = len(items) // 2 if self.calls == 0 else -1
        self.calls += 1
        return self.inner(KillOnce(fn, self.marker, victim, os.getpid()), list(enumerate(items)))


def _square(x: int) -> int:
    return x * x


def test_where_a_batch_runs_comes_from_the_option_then_the_environment(monkeypatch):
    monkeypatch.delenv(SCHEDULER_ENV, raising=False)
    assert resolve(None, 3) == Where("local", workers=3)
    assert resolve("serial").kind == "serial" and resolve(None, default="serial").kind == "serial"
    monkeypatch.setenv(SCHEDULER_ENV, "tcp://127.0.0.1:8786")
    assert resolve(None) == Where("address", "tcp://127.0.0.1:8786")
    assert resolve("local", 2).kind == "local"  # the option wins over the environment
    for bad, words in (("tcp://h:1", "applies to a local cluster"), ("nonsense", "neither serial, local")):
        with pytest.raises(InputError, match=words):
            resolve(bad, 2 if bad.startswith("tcp") else None)
    with pytest.raises(InputError, match="at least 1"):
        resolve("local", 0)


@given(st.text(max_size=40), st.one_of(st.none(), st.integers(-3, 64)))
@settings(max_examples=200, deadline=None)
def test_any_scheduler_text_is_a_place_or_a_clear_error(text, workers):
    try:
        w = resolve(text, workers)
    except InputError as exc:
        assert str(exc).startswith(("--scheduler", "--workers"))
        return
    assert w.kind in ("serial", "local", "address")
    assert (w.address == text.strip()) == (w.kind == "address") and (w.kind != "address" or ":" in text)
    assert w.kind != "local" or w.workers == (workers or os.cpu_count())


def test_results_come_in_item_order_without_progress_noise_off_a_terminal(dask_map, capsys):
    items = list(range(40))
    assert dask_map(_square, items) == [i * i for i in items] == SerialMap(progress=None)(_square, items)
    assert dask_map(_square, []) == [] and dask_map.tasks == 4  # 10 items a task: 2 per worker
    assert capsys.readouterr().err == ""  # stderr is not a terminal here: no bar
    assert worker_count(dask_map) == 2


def test_a_task_error_is_raised_not_retried_or_kept_in_its_place(dask_map):
    with pytest.raises(ZeroDivisionError):
        dask_map(lambda x: 1 / x, [1, 0, 2])
    one = DaskMap(dask_map.client, dask_map.where, "each", chunk=1)
    got = one.each(lambda x: 1 / x, [1, 0, 4])
    assert got[0] == 1.0 and isinstance(got[1], ZeroDivisionError) and got[2] == 0.25
    assert SerialMap().each(lambda x: 1 / x, [0, 2])[1] == 0.5


def test_tuning_on_the_cluster_is_the_serial_deferred_search(dask_map):
    from avis.config import load_payload
    from avis.controllers.tuning import tune_loop_shaping

    p = load_payload(None).table
    kw = dict(maxiter=1, popsize=1, weights=(0.3,), seed=5)  # 6 candidates a generation
    a = tune_loop_shaping(p, RATE, 20.0, 1e-4, map_=map, **kw)
    b = tune_loop_shaping(p, RATE, 20.0, 1e-4, map_=dask_map, **kw)
    assert a.parameters == b.parameters and a.objectives == b.objectives
    assert a.evaluations == b.evaluations > 0 and a.runs == b.runs
    assert [(q, o) for q, o in a.pareto] == [(q, o) for q, o in b.pareto]


def test_a_worker_killed_mid_certification_is_survived_with_the_serial_result(cluster, dask_map, tmp_path):
    from avis.config import load_payload
    from avis.controllers import design_controllers
    from avis.controllers.certification import certify
    from avis.controllers.objectives import UncertaintySet

    client, _ = cluster
    cfg = load_payload(None)
    designs = design_controllers(cfg, rate_hz=RATE)
    u = UncertaintySet(mass_factors=(3.0,), stiffness_factors=(0.8,), actuator_lag_hz=0.0, sensor_gain=1.0)
    before = set(client.run(os.getpid).values())
    marker = tmp_path / "killed"
    killed = certify(designs, cfg.table, 20.0, 6, seed=3, uncertainty=u, map_=KillingMap(dask_map, marker))
    serial = certify(designs, cfg.table, 20.0, 6, seed=3, uncertainty=u, map_=map)
    victim = int(marker.read_text())
    assert victim in before  # a worker process died, not this one
    assert killed == serial and len(killed.cases) == 4 + 6 + 6  # members, their pairs, random
    client.wait_for_workers(2, timeout=60)  # the nanny restarted it
    assert victim not in set(client.run(os.getpid).values())


def test_design_certify_prints_the_summary_and_its_exit_status_says_if_any_plant_failed(monkeypatch, capsys):
    """A small uncertainty set (mass x3, the delay, both, two random plants) keeps it quick."""
    from avis.controllers import certification
    from avis.controllers.objectives import UncertaintySet

    small = UncertaintySet(mass_factors=(3.0,), stiffness_factors=(), actuator_lag_hz=0.0, sensor_gain=1.0)
    monkeypatch.setattr(certification, "UncertaintySet", lambda: small)
    assert main(["design", "--certify", "2", "--scheduler", "serial"]) == 0
    out = capsys.readouterr().out
    assert "5 plants (uncertainty-set members, their pairs, 2 random, seed 0) on serial" in out
    rows = {ln.split()[0]: ln.split() for ln in out.splitlines()[2:]}
    assert set(rows) == {"loop_shaping", "pole_placement", "lqg", "hinf"} and all(r[1] == "100.0%" for r in rows.values())
    # The untuned pole placement peaks at +2.4 dB on the nominal table already.
    assert main(["design", "--certify", "2", "--scheduler", "serial", "--max-peak-db", "1"]) == 1
    err = capsys.readouterr().err
    assert "design 'pole_placement' fails on 5 of 5 plants: mass x3; +1.5 ms delay" in err
    assert main(["design", "--certify", "-1", "--scheduler", "serial"]) == 2


@pytest.mark.slow
def test_design_certify_on_a_scheduler_judges_the_whole_set(cluster, capsys):
    _, address = cluster
    rc = main(["design", "--certify", "1", "--scheduler", address, "--json", "-"])
    out = capsys.readouterr()
    doc = json.loads(out.out)
    assert doc["ran_on"] == f"scheduler {address}" and doc["cases"] == len({r["case"] for r in doc["results"]})
    assert [d["design"] for d in doc["designs"]] == ["loop_shaping", "pole_placement", "lqg"]
    failing = [d for d in doc["designs"] if d["failed"]]
    assert rc == (1 if failing else 0)
    for d in doc["designs"]:
        rows = [r for r in doc["results"] if r["design"] == d["design"]]
        assert d["stable_fraction"] == sum(r["stable"] for r in rows) / len(rows)
        assert d["failed"] == [r["case"] for r in rows if not r["passed"]]
    for d in failing:
        assert f"design '{d['design']}' fails on {len(d['failed'])} of" in out.err


def _short_recording(path: Path, seconds: float) -> Path:
    """A simulated open-loop recording (the simulator, white force on all four actuators)."""
    from avis.config import load_payload
    from avis.drivers.sim.plant import SimulatedPlant
    from avis.drivers.sim.settings import SimSettings
    from avis.recording import standard_columns, write_recording
    from avis.tools.diagnosis.concealed import forces

    cfg = load_payload(None)
    plant = SimulatedPlant(cfg, RATE, SimSettings(substeps=2), seed=1)
    u = forces(1, levels_N=(1.0,), level_s=seconds)
    y, b = plant.run(u)
    t = np.arange(u.shape[0]) / RATE
    write_recording(path, standard_columns(("u", "y", "b")), np.column_stack([t, u, y, b]), RATE,
                    {"mode": "open_loop", "excitation": ["u1", "u2", "u3", "u4"], "payload": cfg.name})
    return path


def test_diagnose_a_folder_reports_every_file_in_name_order_and_loses_none(tmp_path, capsys):
    """Serially here (the workers' import of the diagnosis costs seconds); on the cluster: the slow test below."""
    folder = tmp_path / "week"
    folder.mkdir()
    _short_recording(folder / "a_short.csv", 2.0)
    (folder / "b_broken.csv").write_text("t,u1\n0,1\n")          # no sidecar
    (folder / "notes.txt").write_text("not a recording")           # not looked at
    out = tmp_path / "folder.json"
    rc = main(["diagnose", str(folder), "--scheduler", "serial", "--json", str(out)])
    cap = capsys.readouterr()
    assert rc == 2
    lines = cap.out.splitlines()
    assert lines[0].split() == ["file", "verdict", "findings", "final", "residual"]
    assert [ln.split()[:2] for ln in lines[2:4]] == [["a_short.csv", "ERROR"], ["b_broken.csv", "ERROR"]]
    assert "too short" in lines[2] and "0 of 2 recordings diagnosed on serial (this process)" in cap.out
    assert cap.err.count("avis: error:") == 2 and "b_broken.csv" in cap.err
    doc = json.loads(out.read_text())
    assert doc["format"] == "avis-diagnosis-folder/1" and doc["errors"] == 2
    assert [Path(r["file"]).name for r in doc["rows"]] == ["a_short.csv", "b_broken.csv"]


def test_diagnose_a_folder_refuses_what_it_cannot_do(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["diagnose", str(empty), "--scheduler", "serial"]) == 2
    assert "no recording in it" in capsys.readouterr().err
    assert main(["diagnose", str(empty), "--report", str(tmp_path / "r")]) == 2
    assert "use --json" in capsys.readouterr().err


def test_an_unreachable_scheduler_is_named(capsys):
    with pytest.raises(InputError, match="cannot reach the Dask scheduler at tcp://127.0.0.1:9"):
        with batch_map(resolve("tcp://127.0.0.1:9"), connect_timeout_s=0.5):
            pass


@pytest.mark.slow
def test_diagnose_a_folder_on_the_cluster_is_the_serial_diagnosis(cluster, tmp_path, capsys):
    """A real (short) recording and a broken one: the rows equal the serial run's, in order."""
    from avis.tools.diagnosis.folder import FolderDiagnoser

    _, address = cluster
    folder = tmp_path / "seeds"
    folder.mkdir()
    _short_recording(folder / "clean_9s.csv", 9.0)
    (folder / "zz_broken.csv").write_text("garbage")
    files = sorted(str(p) for p in folder.glob("*.csv"))
    serial = [FolderDiagnoser()(f) for f in files]
    rc = main(["diagnose", str(folder), "--scheduler", address, "--json", str(tmp_path / "f.json")])
    assert rc == 2
    doc = json.loads((tmp_path / "f.json").read_text())
    assert [r["diagnosis"] for r in doc["rows"]] == [json.loads(json.dumps(s.doc)) for s in serial]
    assert [r["ok"] for r in doc["rows"]] == [True, False]
    table = capsys.readouterr().out
    assert "clean_9s.csv" in table and "x noise" in table


@pytest.mark.slow
def test_design_tune_on_a_scheduler_says_where_it_ran(cluster, tmp_path, capsys):
    _, address = cluster
    rc = main(["design", "--tune", "--generations", "1", "--scheduler", address, "--json", "-",
               "--out", str(tmp_path)])
    doc = json.loads(capsys.readouterr().out)
    assert rc in (0, 1) and doc["ran_on"] == f"scheduler {address}" and doc["evaluations"] > 0
