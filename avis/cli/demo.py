"""``avis demo``: the daemon against the simulated plant, passive then active, one payload swap.

About 30 s of wall-clock time with a live status line: the real daemon (wall clock, control
socket, recorder, supervisor) runs in-process against the simulated plant with random floor
excitation; the demo drives it through its control socket like ``avis ctl`` would:

1. passive (forces zero), to measure the passive mounts;
2. ``loop_shaping`` (or ``--mode``), switched at a tick boundary, bumpless;
3. payload swap to ``heavy_instrument`` while active (designed off the loop thread);
4. SIGTERM-like shutdown: forces ramp to zero, the recording is closed.

It ends by reading its own recording and printing the measured transmissibility (plate heave
over floor acceleration, H1 estimate) passive against active at the mount resonance, and
writes the curves to a PNG.
"""
from __future__ import annotations

import argparse
import logging
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from avis.config import ConfigError, default_config_path, load_payload
from avis.drivers.base import DriverError

from avis.tools.identification.transmissibility import isolation_at_resonance, measure_transmissibility, select_segments
from avis.runtime.bundle import ACTIVE_MODES, MODE_ALIASES, SwapError
from avis.cli.common import add_json_argument, fail, fmt_us, output_dir, report_result
from avis.runtime.service.daemon import Daemon, DaemonOptions
from avis.runtime.session import read_session
from avis.client import Client, DaemonError

log = logging.getLogger("avis.demo")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", default=None, help="payload to start with (default: embedded default)")
    parser.add_argument("--swap-to", metavar="FILE", default=None,
                        help="payload to swap to while active (default: the shipped heavy_instrument.yaml)")
    parser.add_argument("--mode", default="loop_shaping", choices=list(ACTIVE_MODES) + list(MODE_ALIASES),
                        help="active mode (observer is an alias of lqg)")
    parser.add_argument("--seconds", type=float, default=30.0, help="length of the run (at least 15)")
    parser.add_argument("--out", metavar="DIR", default="avis-out", help="folder for the recording and the PNG")
    parser.add_argument("--no-realtime", dest="realtime", action="store_false", default=None,
                        help="normal scheduling even when SCHED_FIFO is permitted")
    parser.add_argument("--quiet", action="store_true", help="no live status line")
    add_json_argument(parser, "the measured figures (isolation at the resonance, at 5-100 Hz, the loop's timing)")


class _StatusLine:
    """The live status line: a tqdm bar with the daemon's state on a terminal; without one
    (a log, CI) a plain line every 5 s instead of a stream of carriage returns."""

    def __init__(self, seconds: float, quiet: bool) -> None:
        self.quiet = quiet
        self.tty = sys.stderr.isatty()
        self.bar = None
        self._shown = 0.0
        self._last_plain = -1e9
        if not quiet and self.tty:
            from tqdm import tqdm

            self.bar = tqdm(total=round(seconds), unit="s", file=sys.stderr, dynamic_ncols=True,
                            bar_format="{desc} {bar:12}| {n:.0f}/{total:.0f} s {postfix}")

    @staticmethod
    def _text(st: dict) -> str:
        t = st.get("timing", {})
        sup = st.get("supervisor", {})
        forces = np.asarray(st.get("forces_N") or [0.0] * 4)
        return (f"{st.get('payload', {}).get('payload')} | y {sup.get('accel_rms_m_per_s2', 0):.1e} m/s^2 | "
                f"u {np.abs(forces).max():.3f} N | late p99 {fmt_us(t.get('lateness_p99_us'), 0)} us | "
                f"overruns {t.get('overruns', 0)}")

    def update(self, t_s: float, phase: str, st: dict) -> None:
        if self.quiet:
            return
        if self.bar is None:
            if t_s - self._last_plain >= 5.0:
                print(f"  {t_s:5.1f} s  {phase}: {self._text(st)}", file=sys.stderr)
                self._last_plain = t_s
            return
        self.bar.set_description_str(phase, refresh=False)
        self.bar.set_postfix_str(self._text(st), refresh=False)
        step = min(t_s, self.bar.total) - self._shown
        if step > 0:
            self.bar.update(step)
            self._shown += step
        else:
            self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _request(client: Client, cmd: str, **args) -> dict:
    reply = client.call(cmd, **args)
    if not reply.get("ok"):
        raise RuntimeError(f"daemon refused {cmd}: {reply.get('error')}")
    return reply


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(stream=sys.stderr, level=logging.WARNING, format="avis %(levelname)s %(message)s")
    total = max(15.0, float(args.seconds))
    args.mode = MODE_ALIASES.get(args.mode, args.mode)  # the recording's sidecar names the mode run
    out = output_dir(args.out)
    rec_dir = out / "demo-recording"
    shutil.rmtree(rec_dir, ignore_errors=True)
    try:
        first = load_payload(args.config)
        swap_to = load_payload(args.swap_to or default_config_path().with_name("heavy_instrument.yaml"))
    except ConfigError as exc:
        return fail(str(exc))
    sock_dir = Path(tempfile.mkdtemp(prefix="avis-demo-"))
    sock = sock_dir / "avis.sock"
    daemon = Daemon(DaemonOptions(config=first.path, driver="sim", record_dir=str(rec_dir), socket_path=str(sock),
                                  realtime=args.realtime))
    # Timeline: 30 % passive, 35 % active, 35 % active after the swap.
    t_active, t_swap = 0.30 * total, 0.65 * total
    print(f"avis demo: payload {first.name}, simulated plant with random floor excitation, "
          f"{total:.0f} s: passive, then {args.mode} at {t_active:.0f} s, swap to {swap_to.name} at {t_swap:.0f} s",
          file=sys.stderr)
    try:
        daemon.start()
    except (ConfigError, SwapError, DriverError, OSError) as exc:
        return fail(str(exc))
    line = _StatusLine(total, args.quiet)
    phase = "passive"
    swap_result: dict = {}
    try:
        with Client(sock) as client:
            t0 = time.monotonic()
            done_active = done_swap = False
            while True:
                t = time.monotonic() - t0
                if t >= total:
                    break
                if not done_active and t >= t_active:
                    _request(client, "mode", mode=args.mode)
                    phase, done_active = args.mode, True
                if not done_swap and t >= t_swap:
                    phase = f"swap -> {swap_to.name}"
                    line.update(t, phase, _request(client, "status")["status"])
                    swap_result = _request(client, "payload", path=swap_to.path)
                    phase, done_swap = f"{args.mode}, swapped", True
                st = _request(client, "status")["status"]
                if st.get("fault"):
                    phase = f"FAULT {st['fault']['code']}"
                line.update(t, phase, st)
                time.sleep(0.1)
            _request(client, "shutdown")
    except (RuntimeError, OSError, DaemonError) as exc:
        line.close()
        daemon.shutdown("demo failed")
        daemon.wait(5.0)
        daemon.close()
        return fail(f"demo: {exc}")
    finally:
        line.close()
    daemon.wait(10.0)
    final = daemon.status()
    status = daemon.close()
    shutil.rmtree(sock_dir, ignore_errors=True)
    if status != 0:
        return fail(f"the daemon stopped with an error: {daemon.loop_error}")
    try:
        return _report(rec_dir, out, first, swap_to, args.mode, final, swap_result, args)
    except ValueError as exc:
        return fail(f"demo: cannot measure the transmissibility from {rec_dir}: {exc}")


def _report(rec_dir: Path, out: Path, first, swap_to, mode: str, final: dict, swap_result: dict,
            args: argparse.Namespace) -> int:
    from avis.plant import transmissibility
    from avis.tools.plots.curves import plot_transmissibility

    segs = read_session(rec_dir)
    g = first.section("geometry")
    geom = (g["L1_m"], g["L2_m"], g["a_m"])
    groups = {
        f"passive ({first.name})": lambda m: m.get("runtime_mode") == "passive" and m.get("payload") == first.name
        and not m.get("excitation"),
        f"{mode} ({first.name})": lambda m: m.get("runtime_mode") == mode and m.get("payload") == first.name,
        f"{mode} ({swap_to.name})": lambda m: m.get("runtime_mode") == mode and m.get("payload") == swap_to.name,
    }
    nperseg = 4096
    for _ in range(2):  # a second pass puts every curve on the finest grid all of them allow
        measured = {}
        for label, where in groups.items():
            try:
                measured[label] = measure_transmissibility(select_segments(segs, where), label, geometry=geom,
                                                           nperseg=nperseg)
            except ValueError:
                if not measured:  # the passive reference is indispensable
                    raise
        nperseg = min(m.nperseg for m in measured.values())
        if all(m.nperseg == nperseg for m in measured.values()):
            break
    passive, active = measured[f"passive ({first.name})"], measured.get(f"{mode} ({first.name})")
    if active is None:
        raise ValueError(f"no {mode} data on {first.name}")
    heavy = measured.get(f"{mode} ({swap_to.name})")
    curves: dict[str, np.ndarray | tuple[np.ndarray, np.ndarray]] = {f"measured {k}": v.T for k, v in measured.items()}
    f = passive.freqs_hz
    f_fine = np.geomspace(f[f > 0][0], f[-1], 2000)  # the model's peak, not its value on Welch's lines
    curves[f"model passive ({first.name})"] = (f_fine, transmissibility(first.table, f_fine))
    iso = isolation_at_resonance(passive, active)
    png = out / "demo_transmissibility.png"
    plot_transmissibility(f, curves, png, title=f"avis demo: measured transmissibility, passive vs {mode}")
    t = final.get("timing", {})
    rt = final.get("realtime") or {}
    lines = [f"\nmeasured from {rec_dir} ({len(segs)} segments):",
             f"  mount resonance {iso['resonance_hz']:.2f} Hz: passive {iso['passive_db']:+.1f} dB, "
             f"{mode} {iso['active_db']:+.1f} dB  ->  {iso['reduction_db']:.1f} dB better isolation"]
    at_hz = {}
    for fr in (5.0, 20.0, 50.0, 100.0):
        at_hz[f"{fr:g}"] = {"passive_db": passive.db_at(fr, 0.5), "active_db": active.db_at(fr, 0.5)}
        lines.append(f"  {fr:5.0f} Hz: passive {passive.db_at(fr, 0.5):+6.1f} dB, {mode} {active.db_at(fr, 0.5):+6.1f} dB")
    doc: dict = {"recordings": str(rec_dir), "segments": len(segs), "mode": mode, "payload": first.name,
                 "resonance": iso, "at_hz": at_hz, "timing": t, "scheduler": rt.get("scheduler"),
                 "fault": final.get("fault"), "plot": str(png)}
    if heavy is not None:
        hf, hdb = heavy.peak()
        doc["after_swap"] = {"payload": swap_to.name, "peak_hz": hf, "peak_db": hdb, "seconds": heavy.seconds}
        lines.append(f"  after the swap to {swap_to.name}: largest |T| {hdb:+.1f} dB at {hf:.2f} Hz "
                     f"({heavy.seconds:.1f} s of data)")
    if swap_result:
        doc["swap"] = swap_result
        lines.append(f"  payload swap: {swap_result.get('previous')} -> {swap_result.get('payload')} in mode "
                     f"{swap_result.get('mode')}")
    lines.append(f"  loop: {t.get('ticks')} ticks, lateness p50 {fmt_us(t.get('lateness_p50_us'))} us / p99 "
                 f"{fmt_us(t.get('lateness_p99_us'))} us, exec p50 {fmt_us(t.get('exec_p50_us'))} us, "
                 f"{t.get('overruns')} overruns; scheduler {rt.get('scheduler')}")
    fault = final.get("fault")
    lines.append(f"  faults: {'none' if not fault else fault['code'] + ': ' + fault['message']}")
    lines.append(f"wrote {png}")
    report_result(args, doc, "\n".join(lines))
    return 0
