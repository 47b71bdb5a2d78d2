"""Helpers for the runtime's hardware-in-the-loop tests: the real daemon as a subprocess, and the
loop in-process in lockstep against the simulated plant with floor excitation."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from avis.config import load_payload
from avis.drivers.sim.driver import SimDriver
from avis.runtime.bundle import prepare_bundle
from avis.runtime.clock import SimClock
from avis.runtime.loop import ControlLoop
from avis.runtime.recorder import Recorder
from avis.client import Client
from avis.runtime.settings import runtime_settings

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"


class DaemonProcess:
    """``avis run`` in a subprocess with its own socket and recording folder."""

    def __init__(self, tmp: Path, *extra: str, config: Path | None = None, env: dict | None = None) -> None:
        self.socket = tmp / "avis.sock"
        self.record = tmp / "rec"
        self.log = tmp / "daemon.log"
        cmd = [sys.executable, "-m", "avis", "run", "--no-realtime", "--socket", str(self.socket),
               "--record", str(self.record), "--config", str(config or CONFIG / "default.yaml"), *extra]
        self._log = open(self.log, "wb")
        self.proc = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT, cwd=tmp,
                                     env={**os.environ, **(env or {})})
        self.wait_ready()

    def wait_ready(self, timeout_s: float = 60.0) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                raise AssertionError(f"daemon exited with {self.proc.returncode}:\n{self.output()}")
            if self.socket.exists():
                try:
                    if self.request("status")["ok"]:
                        return
                except OSError:
                    pass
            time.sleep(0.05)
        raise AssertionError(f"daemon not ready after {timeout_s} s:\n{self.output()}")

    def request(self, cmd: str, **args) -> dict:
        with Client(self.socket, timeout_s=60.0) as c:
            return c.call(cmd, **args)

    def status(self) -> dict:
        return self.request("status")["status"]

    def set_mode(self, mode: str) -> dict:
        """Request a mode; one retry after 1 s if refused, failing with both replies.

        On the loaded 2-core CI machine the first mode request right after start was refused
        twice in ~40 daemon starts (reply not captured then); the retry keeps the suite about
        what it tests, and the assertion message carries the replies if it happens again.
        """
        first = self.request("mode", mode=mode)
        if first["ok"]:
            return first
        time.sleep(1.0)
        second = self.request("mode", mode=mode)
        assert second["ok"], (first, second, self.status())
        sys.stderr.write(f"note: first mode request refused: {first}\n")
        return second

    def wait_ticks(self, n: int, timeout_s: float = 60.0) -> dict:
        """Wait until the loop has run ``n`` more ticks; returns the status."""
        start = self.status()["tick"]
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            st = self.status()
            if st["tick"] >= start + n:
                return st
            time.sleep(0.05)
        raise AssertionError(f"the loop did not advance {n} ticks in {timeout_s} s")

    def signal(self, sig: int) -> None:
        self.proc.send_signal(sig)

    def wait_exit(self, timeout_s: float = 30.0) -> int:
        try:
            return self.proc.wait(timeout_s)
        finally:
            self._log.close()

    def output(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log.read_text(errors="replace")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        if not self._log.closed:
            self._log.close()


@pytest.fixture
def daemon_factory(tmp_path):
    started: list[DaemonProcess] = []

    def start(*extra: str, config: Path | None = None, env: dict | None = None, sub: str = "d") -> DaemonProcess:
        d = tmp_path / f"{sub}{len(started)}"
        d.mkdir()
        proc = DaemonProcess(d, *extra, config=config, env=env)
        started.append(proc)
        return proc

    yield start
    for p in started:
        p.stop()


def lockstep(tmp: Path, config: Path | str | None = None, designer=None, seed: int = 1, record: bool = True,
             sim_settings=None):
    """A ControlLoop against SimDriver in simulated time (SimClock), recording into ``tmp``."""
    cfg = load_payload(config)
    rs = runtime_settings(cfg)
    bundle = prepare_bundle(cfg, rs.rate_hz, designer) if designer else prepare_bundle(cfg, rs.rate_hz)
    drv = SimDriver(cfg, rs.rate_hz, settings=sim_settings, seed=seed)
    drv.activate()
    rec = Recorder(tmp, rs.rate_hz, True, {}, prefix="hil") if record else None
    return ControlLoop(drv, bundle, rs, SimClock(), rec), drv


def max_step(u: np.ndarray) -> float:
    return float(np.abs(np.diff(u, axis=0)).max())
