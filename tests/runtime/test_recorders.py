"""Two recorders fed by the loop at once: the always-on archive and an ad-hoc recording."""
from __future__ import annotations

import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from avis.recording import read_recording
from avis.runtime.clock import SimClock
from avis.runtime.loop import ControlLoop
from avis.runtime.recorder import Recorder
from avis.runtime.recorders import RecorderTee
from avis.runtime.session import join_session, read_session, repair_dead_archives

from tests.runtime.conftest import NoiseDriver, fake_bundle, settings

RATE = 2000.0


def test_an_ad_hoc_recording_beside_the_archive_leaves_the_archive_whole(tmp_path):
    """The loop's slot holds a tee: the archive (h5) records every tick in one file although an
    ad-hoc CSV recording starts at tick 300 and stops at 700; a payload change in between splits
    both (their sidecars must stay true)."""
    drv = NoiseDriver()
    drv.activate()
    archive = Recorder(tmp_path / "arch", RATE, True, {}, prefix="a", fmt="h5")
    loop = ControlLoop(drv, fake_bundle(), settings(), SimClock(), archive)
    loop.run(max_ticks=300)
    adhoc = Recorder(tmp_path / "nb", RATE, True, {}, prefix="n")
    loop.attach_recorder(RecorderTee([adhoc, archive], fresh=[adhoc], roles=["recording", "archive"]))
    loop.run(max_ticks=200)
    st = loop.status()["recording"]
    assert st["role"] == "recording" and st["directory"] == str(tmp_path / "nb")
    assert [r["role"] for r in st["recorders"]] == ["recording", "archive"]
    loop.set_mode("loop_shaping")
    loop.run(max_ticks=200)
    loop.attach_recorder(RecorderTee([archive], roles=["archive"]))  # the ad-hoc one stops
    loop.run(max_ticks=300)
    loop.attach_recorder(None)
    adhoc.close()
    archive.close()
    arch = read_session(tmp_path / "arch")
    assert [(s.meta["start_tick"], s.n_samples) for s in arch] == [(0, 500), (500, 500)]
    assert [s.meta["runtime_mode"] for s in arch] == ["passive", "loop_shaping"]
    nb = read_session(tmp_path / "nb")
    assert [(s.meta["start_tick"], s.n_samples) for s in nb] == [(300, 200), (500, 200)]
    t_a, a = join_session(arch)
    t_n, n = join_session(nb)
    np.testing.assert_allclose(n["y1"], a["y1"][300:700], rtol=1e-8)  # CSV keeps 9 digits
    assert np.array_equal(a["seq"], np.arange(1000))


def test_a_tee_needs_members_and_a_role_each():
    with pytest.raises(ValueError, match="at least one"):
        RecorderTee([])


_LEFT_OPEN = """
import sys, time, numpy as np
from avis.archive import ArchiveWriter
w = ArchiveWriter(sys.argv[1], ["t", "y1"], 2000.0, {"payload": "default"})
w.write_rows(np.column_stack([np.arange(3000) / 2000.0, np.ones(3000)]))
w.flush()
print("flushed", flush=True)
time.sleep(60)
"""


def test_only_archives_whose_writer_is_gone_are_repaired(tmp_path):
    procs = [subprocess.Popen([sys.executable, "-c", _LEFT_OPEN, str(tmp_path / f"{n}.h5")], stdout=subprocess.PIPE,
                              text=True) for n in ("dead", "live")]
    try:
        for p in procs:
            assert p.stdout.readline().strip() == "flushed"
        os.kill(procs[0].pid, signal.SIGKILL)
        procs[0].wait()
        (tmp_path / "other.h5").write_bytes(b"not ours")
        done = repair_dead_archives(tmp_path)
        assert done == [(tmp_path / "dead.h5", 3000)]
        assert read_recording(tmp_path / "dead.h5").meta["payload"] == "default"
    finally:
        for p in procs:
            p.kill()
            p.wait()
