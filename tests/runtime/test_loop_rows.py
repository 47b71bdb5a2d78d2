"""What the loop records per row when a tick has no reading of its own: ``seq`` is -1, so the
identification's untrusted-row mask (tools/identification/context.py) drops the row instead of
fitting a held reading against that tick's force."""
from __future__ import annotations

import numpy as np

from avis.drivers.base import LinkFault
from avis.recording import read_recording
from avis.runtime.clock import SimClock
from avis.runtime.loop import ControlLoop
from avis.runtime.recorder import Recorder
from avis.runtime.session import session_files

from tests.runtime.conftest import NoiseDriver, fake_bundle, settings


def test_rows_without_a_reading_of_their_own_are_marked_seq_minus_one(tmp_path):
    def hook(k, f):
        f.link_faults = LinkFault.NONE
        if k == 120:
            f.seq = 119  # the counter did not advance: stale data, held
        if k == 150:
            f.link_faults = LinkFault.STALE  # the driver says so itself (a late sample re-anchored)

    drv = NoiseDriver(hook=hook)
    drv.timeouts = {100}
    drv.activate()
    loop = ControlLoop(drv, fake_bundle(), settings(), SimClock())
    rec = Recorder(tmp_path, 2000.0, True, {}, prefix="rows")
    loop.attach_recorder(rec)
    loop.run(max_ticks=200)
    loop.attach_recorder(None)
    rec.close()
    seq = np.concatenate([read_recording(f).column("seq") for f in session_files(tmp_path)])
    assert loop.supervisor.fault is None
    assert list(np.flatnonzero(seq < 0)) == [100, 120, 150]
    held = [100, 120, 150]
    ok = np.setdiff1d(np.arange(200), held)
    np.testing.assert_array_equal(seq[ok], ok)
