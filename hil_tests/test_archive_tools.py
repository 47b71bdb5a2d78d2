"""The recorder's HDF5 archive is read by every tool as its CSV is: a lockstep run of the real
loop records a Hadamard multisine excitation into ``.h5`` segments (the format the daemon writes
with ``--format h5``); ``avis identify`` finds the seed's pre-update table from the archive
itself, and from its ``avis export`` to CSV the same parameters; ``avis diagnose`` reads it too."""
from __future__ import annotations

import json

import pytest

from avis.cli.main import main
from avis.config import load_payload
from avis.drivers.sim.driver import SimDriver
from avis.runtime.bundle import prepare_bundle
from avis.runtime.clock import SimClock
from avis.runtime.excitation import ExcitationSpec
from avis.runtime.loop import ControlLoop
from avis.runtime.recorder import Recorder
from avis.runtime.session import session_files
from avis.runtime.settings import runtime_settings

from test_commission import TRUTH, table_config

pytestmark = [pytest.mark.hil, pytest.mark.slow]


def test_identify_reads_the_recorders_archive_and_its_csv_export_alike(tmp_path, capsys):
    cfg_path = table_config(tmp_path)
    cfg = load_payload(cfg_path)
    rs = runtime_settings(cfg)
    drv = SimDriver(cfg, rs.rate_hz, seed=3)
    drv.activate()
    rec = Recorder(tmp_path / "arch", rs.rate_hz, True, {}, prefix="a", fmt="h5")
    loop = ControlLoop(drv, prepare_bundle(cfg, rs.rate_hz), rs, SimClock(), rec)
    loop.run_for(1.0)
    loop.start_excitation(ExcitationSpec(kind="multisine", channels=(1, 2, 3, 4), level_N=1.5, f_lo_hz=1.0,
                                         f_hi_hz=100.0, period_s=4.0, periods_per_block=4, seed=1))
    loop.run_for(66.0)
    rec.close()
    files = session_files(tmp_path / "arch")
    assert all(f.suffix == ".h5" for f in files)
    (excited,) = [str(f) for f in files if json.loads(_attrs(f)).get("excitation_plan")]
    csv = str(tmp_path / "excited.csv")
    assert main(["export", excited, csv]) == 0
    results = {}
    for name, path in (("h5", excited), ("csv", csv)):
        js = tmp_path / f"id_{name}.json"
        rc = main(["identify", path, "--json", str(js)])
        assert rc == 0, capsys.readouterr().err
        results[name] = json.loads(js.read_text())["parameters"]
    for p, true in TRUTH.items():
        h5 = results["h5"][p]
        assert abs(h5["updated"] - true) < 0.01 * true and abs(h5["updated"] - true) < 3 * h5["std"], (p, h5)
        # the CSV keeps 9 significant digits of what the archive holds bit for bit
        assert results["csv"][p]["updated"] == pytest.approx(h5["updated"], rel=1e-6), p
    assert main(["diagnose", excited, "--json", str(tmp_path / "diag.json")]) == 0
    assert json.loads((tmp_path / "diag.json").read_text())["parameters"]


def _attrs(path) -> str:
    import h5py

    with h5py.File(path, "r") as f:
        return f.attrs["meta_json"]
