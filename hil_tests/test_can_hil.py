"""Hardware in the loop over CAN: the daemon (``avis run --driver can``) as a subprocess, python-
can's slcan interface on a pseudo-terminal, the emulated sensor node and amplifiers
(``python -m avis.drivers.emulators.can``) with the simulated plant behind them.

Shown from the recordings: the same isolation as the sim driver (within 1 dB at the mount
resonance), and for each injected fault the supervisor's reaction: detected within a stated
number of ticks, forces to zero, fault on the control socket, recording intact up to the
fault, recovery after ``fault-reset``. :class:`Hil` is the harness the serial HIL tests share.

Timing: the daemon runs on the wall clock; the emulator is lockstep (one plant step per command
set), so the recorded closed loop is the exact discrete-time loop whatever the wall-clock
overruns of a slow machine; only the test's wall-clock waits are generous.
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.signal import csd, welch

from avis.config import load_payload
from avis.plant import db, transmissibility
from avis.recording import read_recording

pytestmark = pytest.mark.hil

RATE_HZ = 500.0  # the loop shaping design needs >= 2 kHz; the LQG design runs at 500 Hz
MODE = "lqg"
SEED = 11
#: Ticks within which each fault must be detected (supervisor stale_ticks = 3; +1 for the
#: sample in flight when a fault starts).
DETECT_TICKS = {"corrupt": 2, "garbage": 2, "drop": 4, "stale": 4, "silent": 4, "unplug": 4}
#: Generous wall-clock read timeout: the 2-core test machine can stall a process for 100 ms
#: and more; a timeout is a fault, so it must not fire on a healthy but slow link.
READ_TIMEOUT_S = 0.25
SILENT_S = 1.5  # longer than stale_ticks read timeouts
#: Faults, in the order a single run injects them (unplug last: it shifts samples against ticks).
FAULT_SCHEDULE = (("corrupt", "corrupt:{s}"), ("garbage", "garbage:{s}"), ("drop", "drop:{s}:3"),
                  ("stale", "stale:{s}:3"), ("silent", "silent:{s}:%g" % SILENT_S), ("unplug", "unplug:{s}:0.4"))
FAULT_SPACING = 1200  # samples between faults


def hil_payload(tmp: Path, rate_hz: float | None = RATE_HZ) -> Path:
    """The default payload at RATE_HZ (the loop-shaping roll-off defaults to min(500 Hz, rate / 4)).
    ``rate_hz`` None: the default payload's own rate."""
    src = Path(load_payload().path).read_text()
    # The timing watchdog at its most lenient: two Python processes in lockstep over a pty on
    # a shared 2-core VM lose most slots when the machine is loaded; these tests are about the
    # link, its faults and the isolation, not about the machine's timing.
    rate = "" if rate_hz is None else f"\nruntime:\n  rate_hz: {rate_hz}"
    text = src + f"{rate}\nsupervisor:\n  timing_fault_fraction: 0.9\n"
    path = tmp / "hil.yaml"
    path.write_text(text)
    return path


class Hil:
    """An emulator process and a daemon process, and the daemon's control socket."""

    def __init__(self, tmp: Path, bus: str, faults: tuple[str, ...] = (), config: Path | None = None,
                 seed: int = SEED, watchdog_wall_s: float = 2.0) -> None:
        self.tmp, self.bus = tmp, bus
        tmp.mkdir(parents=True, exist_ok=True)
        self.config = config or hil_payload(tmp)
        self.sock = tmp / "avis.sock"
        self.rec = tmp / "rec"
        self.events = tmp / "events.jsonl"
        self.link = tmp / "tty"
        self.emulator: subprocess.Popen | None = None
        py = sys.executable
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        if bus != "sim":
            cmd = [py, "-m", f"avis.drivers.emulators.{bus}", "--link", str(self.link), "--config", str(self.config),
                   "--seed", str(seed), "--events", str(self.events), "--watchdog-wall", str(watchdog_wall_s)]
            for f in faults:
                cmd += ["--fault", f]
            self.emulator = subprocess.Popen(cmd, stdout=open(tmp / "emulator.log", "w"), stderr=subprocess.STDOUT,
                                             env=env)
            self._wait(lambda: self.link.exists(), 30, "emulator pty")
        opts = {"sim": [f"seed={seed}"],
                # emulated_bus: slcan on a pty has no bit rate; at 2 kHz the classic layout with
                # floor sensors would need 163 % of a real 1 Mbit/s bus (refused without it).
                "can": ["interface=slcan", f"channel={self.link}", f"read_timeout_s={READ_TIMEOUT_S}",
                        "emulated_bus=true"],
                "serial": [f"port={self.link}", f"read_timeout_s={READ_TIMEOUT_S}"]}[bus]
        cmd = [py, "-m", "avis", "run", "--config", str(self.config), "--driver", bus, "--record", str(self.rec),
               "--socket", str(self.sock), "--no-realtime", "--log-level", "WARNING"]
        for o in opts:
            cmd += ["--driver-opt", o]
        self.daemon = subprocess.Popen(cmd, stdout=open(tmp / "daemon.log", "w"), stderr=subprocess.STDOUT, env=env)
        self._wait(lambda: self.sock.exists() and self.status()["tick"] > 10, 120, "daemon")

    # ---------------------------------------------------------------- control socket
    def request(self, cmd: str, **args) -> dict:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(10)
            s.connect(str(self.sock))
            s.sendall((json.dumps({"cmd": cmd, **args}) + "\n").encode())
            return json.loads(s.makefile().readline())

    def status(self) -> dict:
        reply = self.request("status")
        assert reply["ok"], reply
        return reply["status"]

    def _wait(self, pred, timeout_s: float, what: str, daemon_may_exit: bool = False):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            watched = (None if daemon_may_exit else getattr(self, "daemon", None), self.emulator)
            for p in watched:
                if p is not None and p.poll() is not None:
                    raise AssertionError(f"{what}: a process exited ({p.args[:4]}): {self.logs()}")
            try:
                value = pred()
            except (OSError, ValueError, KeyError):
                value = None
            if value:
                return value
            time.sleep(0.05)
        raise AssertionError(f"{what}: not within {timeout_s} s; {self.logs()}")

    def wait_status(self, pred, timeout_s: float, what: str) -> dict:
        return self._wait(lambda: (lambda st: st if pred(st) else None)(self.status()), timeout_s, what)

    def wait_ticks(self, n: int, timeout_s: float = 120) -> dict:
        start = self.status()["tick"]
        return self.wait_status(lambda st: st["tick"] >= start + n, timeout_s, f"{n} ticks")

    def logs(self) -> str:
        out = []
        for name in ("daemon.log", "emulator.log"):
            p = self.tmp / name
            if p.exists():
                out.append(f"--- {name}\n" + p.read_text()[-3000:])
        return "\n".join(out)

    def injected(self) -> list[dict]:
        if not self.events.exists():
            return []
        return [json.loads(line) for line in self.events.read_text().splitlines() if line.strip()]

    def close(self) -> None:
        try:
            if self.daemon.poll() is None:
                try:
                    self.request("shutdown")
                except OSError:
                    self.daemon.send_signal(signal.SIGTERM)
                self.daemon.wait(30)
        finally:
            if self.daemon.poll() is None:
                self.daemon.kill()
            if self.emulator is not None:
                self.emulator.send_signal(signal.SIGTERM)
                try:
                    self.emulator.wait(10)
                except subprocess.TimeoutExpired:
                    self.emulator.kill()

    def recording(self) -> dict[str, np.ndarray]:
        """Every segment of the session joined on the tick axis: columns + ``tick`` + ``mode``."""
        files = sorted(self.rec.glob("*.csv"))
        assert files, "no recording written"
        cols: dict[str, list] = {}
        for f in files:
            r = read_recording(f)
            tick0 = int(r.meta["start_tick"])
            n = r.n_samples
            for name in r.columns:
                cols.setdefault(name, []).append(r.column(name))
            cols.setdefault("tick", []).append(tick0 + np.arange(n))
            cols.setdefault("mode", []).append(np.full(n, r.meta.get("runtime_mode", "?"), dtype=object))
        return {k: np.concatenate(v) for k, v in cols.items()}


def active_isolation_db(rec: dict[str, np.ndarray], f0_hz: float, mode: str = MODE, rate_hz: float = RATE_HZ) -> float:
    """Heave transmissibility [dB] near ``f0_hz`` from the active-mode rows of a recording.

    Heave acceleration is the mean of the four collocated sensors (symmetric points, seed eqs.
    1 and 9-12), the floor's is the mean of b1..b4; H1 = S_by / S_bb (seed-notes item 8), the
    magnitude averaged in dB over f0 +- 1 Hz.
    """
    idx = np.flatnonzero(rec["mode"] == mode)
    nseg = int(2 * rate_hz)  # 2 s segments: 0.5 Hz resolution around the 9 Hz resonance
    assert len(idx) > 4 * nseg, f"only {len(idx)} rows in mode {mode}"
    idx = idx[nseg // 2:]  # skip the switch-on transient
    assert np.all(np.diff(rec["tick"][idx]) == 1), "active rows are not one contiguous run"
    y = np.mean([rec[f"y{i}"][idx] for i in range(1, 5)], axis=0)
    b = np.mean([rec[f"b{i}"][idx] for i in range(1, 5)], axis=0)
    f, Pbb = welch(b, fs=rate_hz, nperseg=nseg)
    _, Pby = csd(b, y, fs=rate_hz, nperseg=nseg)
    band = (f > f0_hz - 1.0) & (f < f0_hz + 1.0)
    return float(np.mean(20 * np.log10(np.abs(Pby[band] / Pbb[band]))))


def run_isolation(tmp: Path, bus: str, seconds: float = 12.0, mode: str = MODE, default_payload: bool = False) -> float:
    """Run ``seconds`` of loop time in ``mode``; the heave isolation at the mount resonance [dB].

    ``default_payload`` runs the shipped default payload (2 kHz) instead of the 500 Hz one.
    """
    cfg = load_payload()
    config = Path(cfg.path) if default_payload else None
    rate = float(cfg.section("runtime")["rate_hz"]) if default_payload else RATE_HZ
    hil = Hil(tmp, bus, config=config)
    try:
        assert hil.request("mode", mode=mode)["ok"]
        hil.wait_ticks(int((seconds + 1.5) * rate), timeout_s=600)
        st = hil.status()
        assert st["fault"] is None, st["fault"]
    finally:
        hil.close()
    return active_isolation_db(hil.recording(), mount_resonance_hz(), mode, rate)


def mount_resonance_hz() -> float:
    p = load_payload().table
    f = np.linspace(5, 15, 2001)
    return float(f[np.argmax(np.abs(transmissibility(p, f)))])


@pytest.fixture(scope="module")
def sim_isolation_db(tmp_path_factory) -> float:
    return run_isolation(tmp_path_factory.mktemp("sim"), "sim")


def check_isolation(tmp: Path, bus: str, sim_db: float, **kwargs) -> None:
    hw_db = run_isolation(tmp, bus, **kwargs)
    mode = kwargs.get("mode", MODE)
    passive_db = float(db(transmissibility(load_payload().table, np.array([mount_resonance_hz()])))[0])
    # The controller really isolates at the mount resonance, and the hardware path changes nothing.
    print(f"{bus}: heave transmissibility at the mount resonance {mount_resonance_hz():.2f} Hz: passive model "
          f"{passive_db:+.2f} dB, {mode} via sim driver {sim_db:+.2f} dB, via {bus} {hw_db:+.2f} dB")
    assert sim_db < passive_db - 6.0, (sim_db, passive_db)
    assert abs(hw_db - sim_db) < 1.0, (hw_db, sim_db)


def check_faults(tmp: Path, bus: str, kinds: tuple[str, ...]) -> list[dict]:
    """Inject each fault in turn; assert the supervisor's reaction and the recovery."""
    schedule = [(k, spec) for k, spec in FAULT_SCHEDULE if k in kinds]
    starts = {k: 1500 + i * FAULT_SPACING for i, (k, _) in enumerate(schedule)}
    hil = Hil(tmp, bus, tuple(spec.format(s=starts[k]) for k, spec in schedule))
    results = []
    try:
        for kind, _ in schedule:
            assert hil.request("mode", mode=MODE)["ok"]
            st = hil.wait_status(lambda s: s["fault"] is not None, 120, f"{kind} fault on the socket")
            fault = st["fault"]
            injected = hil._wait(lambda: [e for e in hil.injected() if e["kind"] == kind], 10,
                                 f"{kind}: the emulator's log of the injection")
            delay = fault["tick"] - injected[0]["sample"]
            results.append({"kind": kind, "code": fault["code"], "sample": injected[0]["sample"],
                            "tick": fault["tick"], "delay_ticks": delay, "message": fault["message"]})
            # An unplug can hit the write of the tick before its sample (the port closes while
            # that tick's command set is still being flushed): -1 is then the honest answer.
            assert (-1 if kind == "unplug" else 0) <= delay <= DETECT_TICKS[kind], results[-1]
            # Forces ramp to zero (ramp_time_s 0.02 s = 10 ticks) and stay there while faulted.
            st = hil.wait_status(lambda s: s["forces_N"] == [0.0, 0.0, 0.0, 0.0], 30, f"{kind}: zero forces")
            assert st["mode"] == "passive" and st["fault"]["code"] == fault["code"]
            if kind in ("silent", "unplug"):
                # The link is healthy again only after the fault's duration.
                time.sleep(max(0.0, injected[0]["wall_s"] + (SILENT_S if kind == "silent" else 0.4) + 0.2
                               - time.time()))
            hil.wait_ticks(60)  # stays latched while the loop runs on
            reply = hil.request("fault-reset")
            assert reply["ok"] and reply["cleared"]["code"] == fault["code"], reply
            st = hil.wait_ticks(200)
            assert st["fault"] is None, f"{kind}: no recovery after fault-reset: {st['fault']}"
    finally:
        hil.close()
    rec = hil.recording()
    ticks = rec["tick"]
    assert np.all(np.diff(ticks) == 1), "recording has a hole"
    for r in results:
        before = ticks < r["tick"]
        window = before & (ticks >= r["tick"] - 400)
        for c in ("u1", "u2", "u3", "u4", "y1", "y2", "y3", "y4", "b1", "b2", "b3", "b4"):
            assert np.all(np.isfinite(rec[c][window])), (r["kind"], c)
        assert np.all(rec["fault"][window] == 0.0)
        u_before = np.abs(np.column_stack([rec[f"u{i}"] for i in range(1, 5)])[window]).max()
        assert u_before > 0.0, f"{r['kind']}: the controller was not driving before the fault"
        after = (ticks >= r["tick"] + 12) & (ticks < r["tick"] + 40)
        assert np.all(rec["fault"][after] == 1.0)
        for i in range(1, 5):
            assert np.all(rec[f"u{i}"][after] == 0.0), (r["kind"], i)
    (tmp / "faults.json").write_text(json.dumps(results, indent=2))
    for r in results:
        print(f"{bus} {r['kind']:8s} injected at sample {r['sample']}, detected at tick {r['tick']} "
              f"(+{r['delay_ticks']}): {r['code']}")
    return results


def check_amplifier_watchdog(tmp: Path, bus: str) -> dict:
    """Kill the daemon while it drives the actuators (no clean shutdown, no disabling frame):
    the emulated amplifiers must drop to zero on their own and say so."""
    hil = Hil(tmp, bus, watchdog_wall_s=0.3)
    try:
        assert hil.request("mode", mode=MODE)["ok"]
        hil.wait_ticks(500)
        assert hil.status()["fault"] is None
        killed_at = time.time()
        hil.daemon.kill()
        hil.daemon.wait(10)
        trip = hil._wait(lambda: [e for e in hil.injected() if e["kind"] == "amp_state" and e["wall_s"] > killed_at
                                  and e["state"] == "WATCHDOG"], 20, "amplifier watchdog after the controller died",
                         daemon_may_exit=True)[0]
        assert any(f != 0.0 for f in trip["force_before_N"]), trip  # it was driving, and now is not
        assert hil.emulator.poll() is None  # the hardware lives on, safe
    finally:
        hil.close()
    print(f"{bus}: controller killed; amplifiers tripped to zero {trip['wall_s'] - killed_at:.2f} s later "
          f"(forces before {np.round(trip['force_before_N'], 5).tolist()} N)")
    return trip


def test_can_amplifiers_drop_to_zero_when_the_controller_dies(tmp_path):
    check_amplifier_watchdog(tmp_path, "can")


def test_can_isolation_matches_the_sim_driver(tmp_path, sim_isolation_db):
    check_isolation(tmp_path, "can", sim_isolation_db)


@pytest.mark.slow
@pytest.mark.parametrize("bus", ["can", "serial"])
def test_default_payload_at_2khz_loop_shaping_matches_the_sim_driver(tmp_path, bus):
    """The shipped payload at its own 2 kHz with the loop shaping design, through the hardware
    path (wall-clock overruns do not matter: the emulated plant steps once per tick)."""
    sim_db = run_isolation(tmp_path / "sim", "sim", seconds=8.0, mode="loop_shaping", default_payload=True)
    check_isolation(tmp_path / bus, bus, sim_db, seconds=8.0, mode="loop_shaping", default_payload=True)


def test_can_faults_are_detected_zeroed_reported_and_recovered(tmp_path):
    results = check_faults(tmp_path, "can", ("corrupt", "garbage", "drop", "stale", "silent", "unplug"))
    codes = {r["kind"]: r["code"] for r in results}
    assert codes["corrupt"] == codes["garbage"] == "link"  # CORRUPT from the driver trips at once
