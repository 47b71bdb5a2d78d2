"""The daemon's status snapshot: a client that changed the state reads the change."""
from __future__ import annotations

import json
import threading

from avis.runtime.service.monitor import Monitor


class SlowDaemon:
    """status() waits for ``release`` while ``hold`` is set (a status computed on a loaded machine)."""

    def __init__(self) -> None:
        self.mode = "passive"
        self.hold = threading.Event()
        self.entered = threading.Event()
        self.release = threading.Event()

    def status(self) -> dict:
        mode = self.mode
        if self.hold.is_set():
            self.entered.set()
            assert self.release.wait(5)
        return {"mode": mode}


def test_a_status_computed_across_a_state_change_is_not_served_after_it():
    d = SlowDaemon()
    m = Monitor(d)  # type: ignore[arg-type]
    d.hold.set()
    t = threading.Thread(target=m.refresh)  # the monitor thread's periodic refresh, begun before
    t.start()
    assert d.entered.wait(5)
    d.mode = "loop_shaping"  # a mode request is carried out meanwhile ...
    m.invalidate()  # ... and its handler invalidates the snapshot before replying
    d.hold.clear()
    d.release.set()
    t.join(5)
    assert json.loads(m.status_reply())["status"]["mode"] == "loop_shaping"
