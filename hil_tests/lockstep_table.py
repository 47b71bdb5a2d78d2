"""The real daemon's request handling in simulated time, for commissioning in lockstep.

:class:`LockstepTable` builds an :class:`avis.runtime.service.daemon.Daemon` around a lockstep
ControlLoop (SimClock, SimDriver) without its threads: every request line is validated by the
real protocol parser and carried out by the real ``Daemon.handle``; where the daemon would wait
for the loop thread to take a command at a tick boundary, the loop is stepped one tick at a
time until it has. ``advance`` runs the loop for that much simulated time. Not a test module.
"""
from __future__ import annotations

import json
from pathlib import Path

from avis.config import load_payload
from avis.drivers.sim.driver import SimDriver
from avis.runtime.bundle import default_designer, prepare_bundle
from avis.runtime.clock import SimClock
from avis.runtime.loop import ControlLoop
from avis.runtime.service.daemon import Daemon, DaemonOptions
from avis.runtime.service.protocol import encode, parse_request
from avis.runtime.settings import runtime_settings


class _LockstepDaemon(Daemon):
    def _loop_call(self, fut):
        while not fut.done():
            self.loop.run(max_ticks=1)
        return fut.result()


class LockstepTable:
    """A daemon in lockstep: ``request(cmd, **args)`` and ``advance(seconds)`` like the socket."""

    def __init__(self, config: str | Path, record_dir: str | Path, seed: int = 1) -> None:
        cfg = load_payload(config)
        rs = runtime_settings(cfg)
        # The designer runs in this process (no design subprocess in lockstep).
        d = _LockstepDaemon(DaemonOptions(config=str(config), record_dir=str(record_dir)), clock=SimClock(),
                            designer=lambda c, r, m: default_designer(c, r, m))
        d.settings = rs
        d.config_path = cfg.path
        d._overridden = frozenset()  # no command-line overrides of the payload's runtime settings
        d.driver = SimDriver(cfg, rs.rate_hz, seed=seed)
        d.driver.activate()
        d.loop = ControlLoop(d.driver, prepare_bundle(cfg, rs.rate_hz), rs, SimClock())
        d.loop.run(max_ticks=2)
        self.daemon = d
        self.requests: list[dict] = []

    @property
    def loop(self) -> ControlLoop:
        return self.daemon.loop

    def request(self, cmd: str, **args) -> dict:
        line = json.dumps({"cmd": cmd, **args})
        self.requests.append({"cmd": cmd, **args})
        try:
            req = parse_request(line)
        except ValueError as exc:
            return {"ok": False, "error": str(exc)}
        reply = self.daemon.handle(req)
        # A status comes already encoded (the monitor's snapshot); other replies are dicts.
        return json.loads(reply if isinstance(reply, bytes) else encode(reply))

    def advance(self, seconds: float, progress=None) -> None:
        self.loop.run_for(seconds)
        if progress:
            progress(seconds)

    def close(self) -> None:
        rec = self.loop.recorder
        if rec is not None:
            rec.close()
        self.daemon.driver.close()
