"""``avis ctl``: talk to a running daemon over its control socket.

    avis ctl status                  # mode, payload, fault, timing (--json for everything)
    avis ctl status --watch [S]      # the same, refreshed every S seconds (default 1) until Ctrl-C
    avis ctl mode loop_shaping       # passive | loop_shaping | pole_placement | lqg (observer = lqg)
    avis ctl payload config/heavy_instrument.yaml
    avis ctl reload | fault-reset | shutdown
    avis ctl excitation start --kind random --channels 1,2,3,4 --level 1.0 [--f-lo 2 --f-hi 200]
    avis ctl excitation stop
    avis ctl recording start [--dir DIR] | recording stop [--prefix P | --archive]
    avis ctl raw '{"cmd": "status"}'

``--json`` may stand before or after the request (``avis ctl --json status`` or
``avis ctl status --json``). The socket defaults to ``$AVIS_SOCKET``, else the system service's
``/run/avis/avis.sock`` when it exists, else where ``avis run`` listens by default
(:func:`avis.client.default_socket_path`).

Exit status 0 when the daemon carried the request out, 1 when it replied with an error,
2 when it cannot be reached.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

# Light imports only (a test holds it): the client, the kinds' names, nothing of numpy, scipy,
# python-control or the plant, so that `avis ctl status` starts in about the time of Python.
from avis.client import Client, DaemonError, default_socket_path
from avis.cli.common import fmt_us
from avis.runtime.excitation_kinds import KINDS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--socket", metavar="PATH", default=None, help=f"control socket (default: {default_socket_path()})")
    parser.add_argument("--json", action="store_true", help="print the daemon's reply as JSON")
    parser.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for a reply")
    sub = parser.add_subparsers(dest="ctl", metavar="REQUEST", required=True)
    st = sub.add_parser("status", help="mode, payload, fault, timing")
    st.add_argument("--watch", metavar="SECONDS", type=float, nargs="?", const=1.0, default=None,
                    help="refresh every SECONDS (default 1) until Ctrl-C")
    st.add_argument("--count", metavar="N", type=int, default=None, help="with --watch: stop after N refreshes")
    m = sub.add_parser("mode", help="switch mode at a tick boundary (bumpless)")
    # No local choices: the modes come from the design registry (python-control, scipy), and the
    # daemon's registry is the one that counts; it refuses an unknown name and lists its modes.
    m.add_argument("mode", help="mode to run: passive, a design (lqg, ...) or a design with its stage "
                                "(lqg+ff, ...); the daemon checks the name; observer is an alias of lqg")
    p = sub.add_parser("payload", help="load, design, check and swap to a payload file")
    p.add_argument("path")
    sub.add_parser("reload", help="reload the current payload file (as SIGHUP)")
    sub.add_parser("fault-reset", help="clear a latched fault (mode becomes passive)")
    sub.add_parser("shutdown", help="ramp forces to zero and stop the daemon")
    e = sub.add_parser("excitation", help="inject excitation on actuators (recorded as e1..e4)")
    e.add_argument("action", choices=("start", "stop"))
    e.add_argument("--kind", choices=KINDS, default="random")
    e.add_argument("--channels", default="1,2,3,4", help="comma-separated actuators 1..4")
    e.add_argument("--level", type=float, default=1.0, help="rms (random, multisine) or amplitude (sweep) [N]")
    e.add_argument("--f-lo", type=float, default=None, help="band start [Hz]")
    e.add_argument("--f-hi", type=float, default=None, help="band end [Hz]")
    e.add_argument("--duration", type=float, default=None, help="stop after this long [s]")
    e.add_argument("--period", type=float, default=None, help="signal period / sweep length [s]")
    e.add_argument("--seed", type=int, default=None)
    e.add_argument("--periods-per-block", type=int, default=None,
                   help="whole periods per Hadamard block (multisine, sweep; the first is the transient)")
    e.add_argument("--no-identify", action="store_true",
                   help="allow an excitation that cannot identify the 4 x 4 FRF (fewer channels, short period)")
    e.add_argument("--saturate", action="store_true",
                   help="play it even when its peak exceeds the force limit (a deliberate fault injection only)")
    r = sub.add_parser("recording", help="start or stop an ad-hoc recording (beside the --record archive, which "
                                         "continues; the archive stops only with stop --archive)")
    r.add_argument("action", choices=("start", "stop"))
    r.add_argument("--dir", default=None, help="folder (default: the daemon's --record folder)")
    r.add_argument("--prefix", default=None, help="stop: only the recording started under this prefix")
    r.add_argument("--archive", action="store_true", help="stop: the --record archive itself")
    raw = sub.add_parser("raw", help="send one JSON request line as is")
    raw.add_argument("line")
    for p in sub.choices.values():
        p.allow_abbrev = False  # as every avis parser (main.build_parser says why)
        # --socket and --timeout after the request too (`avis ctl status --socket PATH`), as a
        # user types them; SUPPRESS keeps the value given before the request when absent here.
        p.add_argument("--socket", metavar="PATH", default=argparse.SUPPRESS, help="control socket")
        p.add_argument("--timeout", type=float, default=argparse.SUPPRESS, help="seconds to wait for a reply")
        # SUPPRESS: an absent --json after the request leaves the one before it standing. After
        # the request the flag also takes '-' (stdout, where the reply goes), as every command's
        # --json does; before it a value would be taken for the request.
        p.add_argument("--json", metavar="-", nargs="?", const=True, type=_stdout_only, default=argparse.SUPPRESS,
                       help="print the reply as JSON (to stdout: '--json' or '--json -')")


def _stdout_only(value: str) -> str:
    if value != "-":
        raise argparse.ArgumentTypeError(f"avis ctl prints its reply to stdout: --json takes '-' or nothing, "
                                         f"got {value!r} (redirect stdout to keep it in a file)")
    return value


def build_request(args: argparse.Namespace) -> dict:
    c = args.ctl
    if c == "mode":
        return {"cmd": "mode", "mode": args.mode}
    if c == "payload":
        return {"cmd": "payload", "path": os.path.abspath(args.path)}
    if c == "excitation":
        if args.action == "stop":
            return {"cmd": "excitation", "action": "stop"}
        try:
            channels = [int(x) for x in args.channels.split(",") if x.strip()]
        except ValueError:
            raise SystemExit(f"avis ctl: --channels must be numbers like 1,2,3,4, got {args.channels!r}")
        req = {"cmd": "excitation", "action": "start", "kind": args.kind, "channels": channels, "level_N": args.level}
        for key, val in (("f_lo_hz", args.f_lo), ("f_hi_hz", args.f_hi), ("duration_s", args.duration),
                         ("period_s", args.period), ("seed", args.seed),
                         ("periods_per_block", args.periods_per_block)):
            if val is not None:
                req[key] = val
        if args.no_identify:
            req["identify"] = False
        if args.saturate:
            req["saturate"] = True
        return req
    if c == "recording":
        req = {"cmd": "recording", "action": args.action}
        if args.action == "start" and args.dir:
            req["dir"] = os.path.abspath(args.dir)
        if args.action == "stop" and args.archive:
            req["target"] = "archive"
        if args.action == "stop" and args.prefix:
            req["prefix"] = args.prefix
        return req
    return {"cmd": c}


def format_status(st: dict) -> str:
    t = st.get("timing", {})
    fault = st.get("fault")
    pay = st.get("payload", {})
    rt = st.get("realtime") or {}
    lines = [
        f"mode {st.get('mode')}  payload {pay.get('payload')} ({pay.get('config')})  tick {st.get('tick')}  "
        f"uptime {st.get('uptime_s', 0):.1f} s",
        "fault: " + ("none" if not fault else f"{fault['code']}: {fault['message']} (tick {fault['tick']})"),
        f"timing: lateness p50 {fmt_us(t.get('lateness_p50_us'))} us, p99 "
        f"{fmt_us(t.get('lateness_p99_us'))} us, max {fmt_us(t.get('max_lateness_us'))} us; "
        f"exec p50 {fmt_us(t.get('exec_p50_us'))} us; overruns {t.get('overruns')} "
        f"(skipped {t.get('skipped_slots')} slots)",
        f"scheduling: {rt.get('scheduler')}" + (f" ({rt['scheduler_error']})" if rt.get("scheduler_error") else "")
        + f", mlock {'yes' if rt.get('mlock') else 'no'}" + (f" ({rt['mlock_error']})" if rt.get("mlock_error") else ""),
        f"hot path: {st.get('kernels', 'unknown')}",
        f"forces [N]: {', '.join(f'{f:+.3f}' for f in st.get('forces_N', []))}",
    ]
    if st.get("excitation"):
        e = st["excitation"]
        lines.append(f"excitation: {e['kind']} {e['level_N']} N on {e['channels']}")
    if st.get("recording"):
        for r in st["recording"].get("recorders") or [st["recording"]]:  # an ad-hoc one beside the archive
            lines.append(f"{r.get('role', 'recording')}: {r['directory']}/{r['prefix']}_*.{r.get('format', 'csv')}, "
                         f"{r['rows_written']} rows, {r['dropped_rows']} dropped")
    return "\n".join(lines)


def _flat(prefix: str, value: object) -> list[tuple[str, str]]:
    if isinstance(value, dict):
        return [kv for k, v in value.items() for kv in _flat(f"{prefix}.{k}" if prefix else str(k), v)] or [(prefix, "-")]
    if isinstance(value, (list, tuple)):
        if all(not isinstance(v, (dict, list, tuple)) for v in value):
            return [(prefix, ", ".join(str(v) for v in value) or "-")]
        return [kv for i, v in enumerate(value) for kv in _flat(f"{prefix}[{i}]", v)]
    if isinstance(value, float):
        return [(prefix, f"{value:.6g}")]
    return [(prefix, "-" if value is None else str(value))]


def format_reply(request: str, reply: dict) -> str:
    """A daemon's successful reply as text for people: ``avis ctl REQUEST: done`` and one
    ``key: value`` line per field (nested fields dotted); ``--json`` gives the reply itself.

    Parameters
    ----------
    request : str
        The ctl request (``mode``, ``fault-reset``, ``recording`` ...).
    reply : dict
        The daemon's reply (``ok`` true).

    Returns
    -------
    str
        The text, one line per field.
    """
    rows = [kv for k, v in reply.items() if k != "ok" for kv in _flat(k, v)]
    width = max((len(k) for k, _ in rows), default=0)
    return "\n".join([f"avis ctl {request}: done"] + [f"  {k.ljust(width)}  {v}" for k, v in rows])


def watch(path: str, args: argparse.Namespace) -> int:
    """``status --watch``: the status view refreshed in place (a TTY) or appended (a pipe)."""
    tty = sys.stdout.isatty()
    n = 0
    last: dict | None = None
    try:
        with Client(path, timeout_s=args.timeout) as client:
            while args.count is None or n < args.count:
                reply = client.call("status")
                if not reply.get("ok"):
                    print(f"avis ctl: {reply.get('error')}", file=sys.stderr)
                    return 1
                st = reply["status"]
                if args.json:
                    frame = json.dumps(st)
                else:
                    frame = format_status(st)
                    if last is not None:
                        dt = st.get("uptime_s", 0) - last.get("uptime_s", 0)
                        dticks = st.get("tick", 0) - last.get("tick", 0)
                        dover = (st.get("timing", {}).get("overruns") or 0) - (last.get("timing", {}).get("overruns") or 0)
                        if dt > 0:
                            frame += f"\nsince last refresh: {dticks / dt:.0f} ticks/s, {dover} overruns"
                    frame = f"avis ctl status --watch {args.watch:g} s  ({time.strftime('%H:%M:%S')}, {path})\n" + frame
                sys.stdout.write(("\x1b[H\x1b[2J" if tty and not args.json else ("\n" if n and not args.json else ""))
                                 + frame + "\n")
                sys.stdout.flush()
                last, n = st, n + 1
                if args.count is None or n < args.count:
                    time.sleep(args.watch)
    except KeyboardInterrupt:
        return 0
    except (OSError, DaemonError) as exc:
        print(f"avis ctl: lost the daemon at {path}: {exc}", file=sys.stderr)
        return 2
    return 0


def run(args: argparse.Namespace) -> int:
    path = args.socket or default_socket_path()
    if args.ctl == "status" and args.watch is not None:
        if not args.watch > 0:
            print("avis ctl: --watch needs a positive number of seconds", file=sys.stderr)
            return 2
        return watch(str(path), args)
    try:
        line = args.line.encode() if args.ctl == "raw" else json.dumps(build_request(args)).encode()
        with Client(path, timeout_s=args.timeout) as client:
            reply = client.send_line(line)
    except DaemonError as exc:
        print(f"avis ctl: {exc}", file=sys.stderr)
        return 2
    if args.json or args.ctl == "raw":
        json.dump(reply, sys.stdout, indent=2)
        sys.stdout.write("\n")
    elif not reply.get("ok"):
        pass
    elif args.ctl == "status":
        print(format_status(reply["status"]))
    else:
        print(format_reply(args.ctl, reply))
    if not reply.get("ok"):
        print(f"avis ctl: {reply.get('error')}", file=sys.stderr)
        return 1
    return 0
