"""The commissioning conversation with a running daemon, one step at a time.

Steps (each reads what the earlier ones left in the work folder, so any of them can be rerun
alone, and writes its results atomically: a file is either the old one or the new one):

``excite``   passive mode, record, play the identifying excitation (Hadamard multisine by
             default, avis.runtime.excitation), wait for it to end, stop recording;
``identify`` FRFs, mass-line check, updated k, ka, Da with standard deviations and the fit's
             checks (avis.tools.identification.commissioning); the updated payload file is
             written only when every check passed;
``design``   the controllers for the updated payload, their own checks on the model, and the
             chosen one closed around the measured FRFs;
``swap``     passive and quiet for ``quiet_s`` (the sensor offsets for the new controller's start,
             avis.runtime.offset), the updated payload into the daemon, then the active mode;
``verify``   record the active table under floor motion, measure its transmissibility and
             compare it with the one the design predicts on the identified model;
``report``   one HTML file, verdict first (avis.tools.plots.commissioning_report).

Ctrl-C (KeyboardInterrupt) at any point stops the excitation, returns the table to passive and
stops the recording before it propagates; the state file only ever records finished steps.

The workflow lives in the library (``avis commission`` only parses arguments and prints): a
notebook, a test or another front end runs the same :class:`Session`. It talks to the daemon
through :class:`avis.Client`, the one client of the control socket.

(Slightly over 400 lines: one method per step around one state file; the computations live in
avis.tools.identification.commissioning and the report in avis.tools.plots.)
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Protocol

import numpy as np

from avis.atomic import write_atomic, write_json_atomic
from avis.client import Client, DaemonError
from avis.errors import InputError
from avis.runtime.offset import SETTLE_S as OFFSET_SETTLE_S, WINDOW_S as OFFSET_WINDOW_S

STEPS = ("excite", "identify", "design", "swap", "verify", "report")
#: Recordings tried before a step gives up on rows the recorder dropped (a busy PC).
RECORD_ATTEMPTS = 2


class CommissionError(InputError):
    """A step cannot run (the daemon refused, an earlier step is missing); the message says why."""


class Table(Protocol):
    """What commissioning needs from the daemon: requests, and waiting for loop time."""

    def request(self, cmd: str, **args: Any) -> dict: ...

    def advance(self, seconds: float, progress: Callable[[float], None] | None = None) -> None: ...


class SocketTable:
    """A daemon behind its control socket; waiting polls the loop's own clock (loop_time_s)."""

    def __init__(self, path: str | Path, timeout_s: float = 60.0, poll_s: float = 0.25) -> None:
        try:
            self._client = Client(path, timeout_s)
        except DaemonError as exc:
            raise CommissionError(f"{exc} (is avis run going?)") from None
        self.poll_s = poll_s

    def request(self, cmd: str, **args: Any) -> dict:
        """One request; the daemon's whole reply (``ok`` false when refused)."""
        return self._client.call(cmd, **args)

    def advance(self, seconds: float, progress: Callable[[float], None] | None = None) -> None:
        t0 = self.request("status")["status"]["loop_time_s"]
        while True:
            t = self.request("status")["status"]["loop_time_s"] - t0
            if progress:
                progress(min(t, seconds))
            if t >= seconds:
                return
            time.sleep(min(self.poll_s, max(seconds - t, 0.01)))

    def close(self) -> None:
        self._client.close()


@dataclass(frozen=True)
class Options:
    """What to commission with. Excitation defaults: 64 s of Hadamard multisine, 0.25 Hz lines."""

    mode: str = "loop_shaping"
    kind: str = "multisine"
    level_N: float = 1.5
    band_hz: tuple[float, float] = (1.0, 100.0)
    period_s: float = 4.0
    periods_per_block: int = 4
    random_s: float = 64.0
    seed: int = 1
    settle_s: float = 2.0
    measure_s: float = 60.0
    write_config: str | None = None
    #: Passive and quiet before the swap [s]: the loop's settling and one window of its offset
    #: estimator (avis.runtime.offset), so the new controller starts in the sensor offsets'
    #: steady state; the excitation just before it moved the plate, which no estimate may use.
    quiet_s: float = OFFSET_SETTLE_S + OFFSET_WINDOW_S + 0.25


def _atomic_npz(path: Path, **arrays: Any) -> None:
    write_atomic(path, lambda tmp: np.savez(tmp, **arrays), suffix=".npz")


class Session:
    """One commissioning run in ``work`` (state.json, recordings, updated payload, report)."""

    def __init__(self, table: Table | None, work: str | Path, options: Options = Options(),
                 say: Callable[[str], None] = print, bar: Callable[..., Any] | None = None) -> None:
        self.table = table
        self.work = Path(work)
        self.work.mkdir(parents=True, exist_ok=True)
        self.opt = options
        self.say = say
        self.bar = bar
        self.state_path = self.work / "state.json"
        self.state: dict[str, Any] = json.loads(self.state_path.read_text()) if self.state_path.exists() else {}
        #: The prefix of the recording this session started and has not stopped: a stop names
        #: it, so a late or repeated stop (Ctrl-C) never ends the daemon's --record archive.
        self._recording: str | None = None

    # ------------------------------------------------------------------ plumbing
    def _save(self) -> None:
        write_json_atomic(self.state_path, self.state)

    def _need(self, *steps: str) -> None:
        missing = [s for s in steps if s not in self.state]
        if missing:
            raise CommissionError(f"step(s) {', '.join(missing)} have not run in {self.work}; run them first "
                                  f"(avis commission --step {missing[0]})")

    def _table(self) -> Table:
        if self.table is None:
            raise CommissionError("this step talks to the daemon: give --socket (or start avis run)")
        return self.table

    def _ask(self, cmd: str, **args: Any) -> dict:
        reply = self._table().request(cmd, **args)
        if not reply.get("ok"):
            raise CommissionError(f"the daemon refused {cmd}: {reply.get('error')}")
        return reply

    def _wait(self, seconds: float, what: str) -> None:
        if self.bar is None:
            self._table().advance(seconds)
            return
        with self.bar(total=round(seconds, 1), desc=what, unit="s", leave=False) as b:
            def progress(t: float) -> None:
                b.update(round(t, 1) - b.n)
            self._table().advance(seconds, progress)

    def _start_recording(self, directory: Path) -> dict:
        rec = self._ask("recording", action="start", dir=str(directory))
        self._recording = rec.get("prefix")
        return rec

    def _stop_recording(self) -> dict:
        """Stop the recording this session started (only that one); the daemon's reply."""
        args: dict[str, Any] = {"action": "stop"}
        if self._recording is not None:
            args["prefix"] = self._recording
        reply = self._table().request("recording", **args)
        self._recording = None
        return reply

    def _record_whole(self, step: str, directory: Path, body: Callable[[], None],
                      give_up: Callable[[], bool] = lambda: False) -> tuple[dict, dict, list[str]]:
        """Record while ``body`` runs; again, up to RECORD_ATTEMPTS times, while the recorder
        dropped rows (unless ``give_up`` says the attempt cannot be repeated, e.g. a fault).

        Returns
        -------
        tuple
            The last recording's start and stop replies, and what each discarded attempt lost.
        """
        drops: list[str] = []
        for attempt in range(1, RECORD_ATTEMPTS + 1):
            rec = self._start_recording(directory)
            try:
                body()
            finally:
                stop = self._stop_recording()
            lost = self._drops(stop)
            if lost is None or give_up():
                break
            drops.append(lost)
            self.say(f"{step}: attempt {attempt}: {lost}; " + ("recording again" if attempt < RECORD_ATTEMPTS
                                                              else "giving up"))
        return rec, stop, drops

    @staticmethod
    def _drops(stop: dict) -> str | None:
        """What the recorder lost (None: every row), from a ``recording stop`` reply."""
        n = int(stop.get("dropped_rows") or 0)
        if not n:
            return None
        ranges = ", ".join(f"ticks {d['first_tick']}..{d['last_tick']}" for d in stop.get("drops") or [])
        return f"{n} rows dropped by the recorder ({ranges or 'ring full'}): the controller PC was too busy for " \
               f"the recording's writer"

    def make_passive(self) -> None:
        """Stop the excitation, passive mode, stop this session's recording; never raises (Ctrl-C path)."""
        if self.table is None:
            return
        steps: list[tuple[str, dict[str, Any]]] = [("excitation", {"action": "stop"}), ("mode", {"mode": "passive"})]
        if self._recording is not None:  # only the one it started: never the archive
            steps.append(("recording", {"action": "stop", "prefix": self._recording}))
        for cmd, args in steps:
            try:
                self.table.request(cmd, **args)
            except Exception as exc:  # the table may be gone; say it and go on with the rest
                self.say(f"  could not send {cmd} while stopping: {exc}")
        self._recording = None

    def run(self, steps: tuple[str, ...] = STEPS, on_step: Callable[[str], Any] | None = None) -> dict:
        """Run ``steps`` in order; stops at the first failed judgement (later steps need it),
        writing the report when it was asked for. ``on_step(name)`` after each step."""
        for step in steps:
            try:
                ok = getattr(self, f"step_{step}")()
            except KeyboardInterrupt:
                self.say(f"interrupted in step {step}: stopping the excitation, table to passive")
                self.make_passive()
                self.state["interrupted"] = step
                self._save()
                raise
            self.state.pop("interrupted", None)
            self._save()
            if on_step is not None:
                on_step(step)
            if ok is False and step != "report":
                self.say(f"step {step} did not pass its checks; the later steps need it")
                if "report" in steps:
                    self.step_report()
                    self._save()
                break
        return self.state

    # ------------------------------------------------------------------ steps
    def step_excite(self) -> bool:
        o = self.opt
        st = self._ask("status")["status"]
        if st.get("fault"):
            raise CommissionError(f"the daemon has a latched fault ({st['fault'].get('code')}): avis ctl fault-reset first")
        self._ask("mode", mode="passive")
        rec_dir = (self.work / "excite").resolve()
        spec: dict[str, Any] = {"kind": o.kind, "channels": [1, 2, 3, 4], "level_N": o.level_N,
                                "f_lo_hz": o.band_hz[0], "f_hi_hz": o.band_hz[1], "seed": o.seed}
        if o.kind == "random":
            spec["duration_s"] = o.random_s
            length = o.random_s
        else:
            spec.update(period_s=o.period_s, periods_per_block=o.periods_per_block)
            length = 4 * o.periods_per_block * o.period_s

        def excite() -> None:
            self._ask("excitation", action="start", **spec)
            self._wait(length + 0.1, f"exciting ({o.kind}, passive)")
            for _ in range(50):  # the fade-out ends it within a few ticks
                if self._ask("status")["status"].get("excitation") is None:
                    break
                self._wait(0.05, "fade-out")

        rec, stop, drops = self._record_whole("excite", rec_dir, excite,
                                              give_up=lambda: bool(self._ask("status")["status"].get("fault")))
        after = self._ask("status")["status"]
        fault = after.get("fault")
        lost = self._drops(stop)
        self.state["excite"] = {"dir": str(rec_dir), "prefix": rec.get("prefix"), "files": stop.get("files", []),
                                "config": st.get("config"), "payload": (st.get("payload") or {}).get("payload"),
                                "rate_hz": st.get("rate_hz"), "excitation": spec, "length_s": length,
                                "fault": fault, "dropped_rows": int(stop.get("dropped_rows") or 0),
                                "earlier_attempts_lost": drops, "passed": fault is None and lost is None}
        if fault is None and lost is not None:
            self.say(f"excite: FAILED, {RECORD_ATTEMPTS} recordings lost rows ({'; '.join(drops)}); a record with gaps "
                     "is never identified. Run commissioning when the PC is less busy, or give the daemon more "
                     "priority (Nice= in its systemd unit) or a longer runtime.record_buffer_s")
            return False
        if fault is not None:
            # A fault stops the excitation and ramps the forces to zero: the record is incomplete.
            self.say(f"excite: FAILED, the daemon faulted during the excitation ({fault.get('code')}: "
                     f"{fault.get('message')}); avis ctl fault-reset, then rerun --step excite")
            return False
        self.say(f"excite: {length:g} s of {o.kind} at {o.level_N:g} N on all four actuators, recorded in {rec_dir}")
        return True

    def _excite_recording(self):
        from avis.recording import read_recording
        from avis.tools.identification.context import join_segments

        ex = self.state["excite"]
        recs = [read_recording(f) for f in ex["files"]]
        plans = [r for r in recs if r.meta.get("excitation_plan")]
        if not plans:
            raise CommissionError(f"the recording in {ex['dir']} holds no excitation segment")
        start = plans[0].meta["excitation_plan"]["start_tick"]
        return join_segments([r for r in plans if r.meta["excitation_plan"]["start_tick"] == start])

    def step_identify(self) -> bool:
        from avis.tools.identification.commissioning import identify
        from avis.tools.identification.context import payload_for_recording

        self._need("excite")
        if self.state["excite"].get("fault"):
            raise CommissionError("the excitation was cut short by a fault; rerun --step excite after fault-reset")
        rec = self._excite_recording()
        # The recording's own sidecar names the daemon's payload file; the status's path is the
        # fallback when that file is not readable from here.
        payload = payload_for_recording(rec.meta, None, rec.path)
        if payload.cfg is None and self.state["excite"].get("config"):
            payload = payload_for_recording(rec.meta, self.state["excite"]["config"], rec.path)
        if payload.cfg is None:
            raise CommissionError(f"the daemon's payload file {self.state['excite'].get('config')} is not readable here")
        ident = identify(rec, payload, band_hz=self.opt.band_hz)
        r = ident.result
        out: dict[str, Any] = ident.summary()
        self.say(f"identify: payload {payload.name} ({payload.source})")
        for n in r.names:
            v0, v, s = r.values0[n], r.values[n], r.std[n]
            self.say(f"  {n:>3s}: {v0:10.5g} -> {v:10.5g} +/- {s:.2g} ({100 * (v - v0) / v0:+.2f} %)")
        self.say(f"  chi^2/dof {r.chi2_before:.3g} -> {r.chi2_after:.3g}; {ident.mass.message}")
        for c in ident.checks:
            if not c.passed:
                self.say(f"  FAILED: {c.name} = {c.value:.4g} (needs {c.limit})")
        if ident.passed:
            from avis.tools.identification.payload_update import write_updated_config

            target = Path(self.opt.write_config) if self.opt.write_config else self.work / "updated.yaml"
            write_updated_config(payload.cfg, r, target, f"avis commission ({rec.path})")  # atomic
            out["written_config"] = str(target.resolve())
            self.say(f"  wrote {target}")
        else:
            out["written_config"] = None
            self.say("  the fit did not pass its checks: no payload file written")
        f = ident.frf
        _atomic_npz(self.work / "identify.npz", f=f.freqs_hz, H=f.H, H_std=f.H_std, H_before=r.H_before,
                    H_after=r.H_after, f_fit=r.freqs_hz, fs=np.array(f.sample_rate_hz))
        out["config"] = payload.path
        self.state["identify"] = out
        return ident.passed

    def _frf(self):
        from avis.tools.identification.frf import FrfEstimate

        z = np.load(self.work / "identify.npz")
        one = np.ones(z["H"].shape)
        return FrfEstimate(z["f"], z["H"], one, np.ones(z["H"].shape[:2]), 1.0, z["H_std"],
                           sample_rate_hz=float(z["fs"]))

    def step_design(self) -> bool:
        from avis.config import load_payload
        from avis.controllers import design_controllers
        from avis.tools.identification.commissioning import measured_loop_checks

        self._need("excite", "identify")
        written = self.state["identify"].get("written_config")
        if not written:
            raise CommissionError("the identification did not pass its checks; no updated payload to design for")
        cfg = load_payload(written)
        rate = float(self.state["excite"]["rate_hz"])
        designs = design_controllers(cfg, rate_hz=rate)
        d = designs[self.opt.mode]
        try:
            loop = measured_loop_checks(d, self._frf(), cfg.table)
        except ValueError as exc:
            raise CommissionError(f"the controller cannot be checked on the measured FRFs: {exc}; excite harder or "
                                  "longer (--level, --periods-per-block)") from None
        a = d.analysis
        out = {"mode": self.opt.mode, "config": written, "model_checks": [c.summary() for c in d.checks],
               "model_ok": d.ok, "failures": d.failures, "on_data": loop.summary(),
               "predicted": a.summary()["transmissibility"] if a is not None else None,
               "margins": a.summary()["loop_at_a_time"] if a is not None else None,
               "passed": bool(d.ok and loop.passed)}
        if a is not None:
            _atomic_npz(self.work / "design.npz", f=a.freqs_hz, T=a.transmissibility, T_passive=a.passive,
                        f_data=loop.freqs_hz, sv_measured=loop.return_difference_measured,
                        sv_model=loop.return_difference_model)
        self.say(f"design: {self.opt.mode} for {cfg.name}: model checks {'pass' if d.ok else 'FAIL'}; on the measured "
                 f"FRFs min sigma(I+L) {loop.return_difference_measured.min():.2f} (model "
                 f"{loop.return_difference_model.min():.2f}), phase margins "
                 + ", ".join(f"{m:.0f}" for m, _ in loop.phase_margins_measured) + " deg")
        for c in loop.checks:
            if not c.passed:
                self.say(f"  FAILED on the measured plant: {c.name} = {c.value:.4g} (needs {c.limit})")
        for msg in d.failures:
            self.say(f"  FAILED on the model: {msg}")
        if a is not None:
            self.say(f"  predicted active peak {a.peak_db:+.2f} dB at {a.peak_hz:.2f} Hz")
        self.state["design"] = out
        return out["passed"]

    def step_swap(self) -> bool:
        self._need("design")
        if not self.state["design"]["passed"]:
            raise CommissionError("the design did not pass its checks; not swapping it in")
        path = str(Path(self.state["design"]["config"]).resolve())
        if self.opt.quiet_s > 0:
            self._ask("mode", mode="passive")
            self._wait(self.opt.quiet_s, "passive and quiet: the sensor offsets for the new controller's start")
        reply = self._ask("payload", path=path)
        mode = self._ask("mode", mode=self.opt.mode)
        self.state["swap"] = {"payload": reply.get("payload"), "config": path, "mode": mode.get("mode")}
        self.say(f"swap: daemon runs {reply.get('payload')} ({path}) in {self.opt.mode}")
        return True

    def step_verify(self) -> bool:
        from avis.recording import read_recording
        from avis.tools.identification.commissioning import compare_transmissibility
        from avis.tools.identification.transmissibility import measure_transmissibility

        self._need("swap", "design")
        o = self.opt
        st = self._ask("status")["status"]
        if st.get("mode") != self.state["swap"]["mode"] or st.get("fault"):
            raise CommissionError(f"the daemon is in mode {st.get('mode')} (fault {st.get('fault')}), not the swapped-in "
                                  f"{self.state['swap']['mode']}: rerun --step swap")
        rec_dir = (self.work / "verify").resolve()
        _, stop, drops = self._record_whole(
            "verify", rec_dir, lambda: self._wait(o.settle_s + o.measure_s,
                                                  f"measuring active transmissibility ({o.mode})"))
        if self._drops(stop) is not None:
            self.state["verify"] = {"files": stop.get("files", []), "fault": None, "passed": False, "comparison": None,
                                    "dropped_rows": int(stop.get("dropped_rows") or 0), "earlier_attempts_lost": drops}
            (self.work / "verify.npz").unlink(missing_ok=True)
            self.say(f"verify: FAILED, {RECORD_ATTEMPTS} recordings lost rows ({'; '.join(drops)}); rerun --step "
                     "verify,report when the PC is less busy")
            return False
        after = self._ask("status")["status"]
        if after.get("fault") or after.get("mode") != o.mode:
            f = after.get("fault") or {}
            self.state["verify"] = {"files": stop.get("files", []), "fault": f, "passed": False, "dropped_rows": 0,
                                    "comparison": None, "mode_after": after.get("mode")}
            (self.work / "verify.npz").unlink(missing_ok=True)  # no stale curves in the report
            self.say(f"verify: FAILED, the daemon left {o.mode} during the measurement (now {after.get('mode')}; fault "
                     f"{f.get('code')}: {f.get('message')}); the table is passive. avis ctl fault-reset, then rerun "
                     f"--step swap,verify,report")
            return False
        segs = [read_recording(f) for f in stop.get("files", [])]
        segs = [s for s in segs if s.meta.get("runtime_mode") == o.mode]
        # 0.24 Hz lines: the loop-shaping peak is broad and lies near 1 Hz.
        meas = measure_transmissibility(segs, o.mode, skip_s=o.settle_s, nperseg=8192, band_hz=(0.2, 200.0))
        z = np.load(self.work / "design.npz")
        cmp = compare_transmissibility(meas.freqs_hz, meas.T, meas.coherence, z["f"], z["T"])
        arrays = dict(f=meas.freqs_hz, T=meas.T, coh=meas.coherence)
        passive = self._passive_measured()
        if passive is not None:
            arrays.update(f_passive=passive[0], T_passive=passive[1])
        _atomic_npz(self.work / "verify.npz", **arrays)
        passed = abs(cmp.peak_difference_db) <= 1.0
        self.state["verify"] = {"files": stop.get("files", []), "seconds": meas.seconds, "comparison": cmp.summary(),
                                "passed": passed, "dropped_rows": 0, "earlier_attempts_lost": drops}
        self.say(f"verify: measured active peak {cmp.measured_peak_db:+.2f} dB at {cmp.measured_peak_hz:.2f} Hz, "
                 f"predicted {cmp.predicted_peak_db:+.2f} dB at {cmp.predicted_peak_hz:.2f} Hz "
                 f"({cmp.peak_difference_db:+.2f} dB; largest difference {cmp.max_difference_db:.2f} dB over "
                 f"{cmp.band_hz[0]:g}-{cmp.band_hz[1]:g} Hz)")
        return passed

    def _passive_measured(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The passive transmissibility from the excitation recording (open loop, so the forces
        enter as further inputs of the H1 and are not counted as noise)."""
        from avis.tools.identification.transmissibility import estimate_transmissibility

        try:
            rec = self._excite_recording()
        except (CommissionError, OSError, InputError):
            return None
        b, y, u = rec.signals("b"), rec.signals("y"), rec.signals("u")
        if b is None or not np.any(b):
            return None
        try:
            est = estimate_transmissibility(b, y, rec.sample_rate_hz, forces=u, nperseg=4096, band_hz=(1.0, 200.0))
        except ValueError:
            return None
        return est.freqs_hz, est.H[:, 0, 0]

    def step_report(self) -> bool:
        from avis.tools.plots.commissioning_report import write_report

        path = write_report(self.state, self.work, self.work / "report")
        self.state["report"] = {"index": str(path)}
        self.say(f"report: {path}")
        return True
