"""``avis run``: the controller daemon in the foreground (systemd-friendly, logs to stderr).

SIGTERM and SIGINT ramp the forces to zero and exit 0; SIGHUP reloads the payload file (design
and checks off the loop thread; a reload that fails its checks changes nothing). Under
systemd (``Type=notify``) it reports READY and feeds the watchdog while the loop ticks.
"""
from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading

from avis.config import ConfigError
from avis.drivers.base import DriverError
from avis.drivers.options import parse_option_text

from avis.runtime.bundle import SwapError
from avis.cli.common import fail
from avis.runtime.service.daemon import Daemon, DaemonOptions
from avis.runtime.commands import CommandRejected
from avis.client import default_socket_path
from avis.runtime.service.server import SocketInUse
from avis.runtime.service.sdnotify import configure_logging
from avis.runtime.service.web import DEFAULT_WEB_ADDR, WebOptions
from avis.runtime.service.epics import EpicsOptions

log = logging.getLogger("avis.daemon")


def add_driver_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--driver", default="sim", help="driver name: sim (default), can, serial")
    parser.add_argument("--driver-opt", metavar="KEY=VALUE", action="append", default=[],
                        help="driver option, repeatable (e.g. --driver-opt channel=can0 for can, "
                             "--driver-opt seed=3 for sim)")


def parse_driver_options(items: list[str]) -> dict[str, str]:
    """``--driver-opt`` values (each ``KEY=VALUE`` or ``K1=V1,K2=V2``) merged into one mapping."""
    out: dict[str, str] = {}
    for item in items:
        out.update(parse_option_text(item))
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", default=None, help="payload YAML (default: the embedded default)")
    add_driver_arguments(parser)
    parser.add_argument("--rate", metavar="HZ", type=float, default=None, help="loop rate (default: runtime.rate_hz)")
    parser.add_argument("--record", metavar="DIR", default=None,
                        help="record from the start into DIR (the always-on archive; 'avis ctl recording start' "
                             "records beside it)")
    parser.add_argument("--format", dest="record_format", choices=("csv", "h5"), default=None,
                        help="file format of --record: csv (the interchange format) or h5 (the compressed HDF5 "
                             "archive, about a third of the size); default: runtime.record_format of the payload, csv")
    parser.add_argument("--rotate-s", dest="record_rotate_s", metavar="SECONDS", type=float, default=None,
                        help="start a new --record file after SECONDS too (default: runtime.record_rotate_s; "
                             "files rotate by size, runtime.record_rotate_mb, in any case)")
    parser.add_argument("--socket", metavar="PATH", default=None,
                        help=f"control socket (default: {default_socket_path()})")
    parser.add_argument("--no-socket", action="store_true", help="run without a control socket")
    rt = parser.add_mutually_exclusive_group()
    rt.add_argument("--realtime", dest="realtime", action="store_true", default=None,
                    help="ask for SCHED_FIFO (default: runtime.realtime of the payload file)")
    rt.add_argument("--no-realtime", dest="realtime", action="store_false", help="normal scheduling")
    parser.add_argument("--web", metavar="ADDR", nargs="?", const=DEFAULT_WEB_ADDR, default=None,
                        help=f"serve the live page on HOST:PORT or unix:PATH (default {DEFAULT_WEB_ADDR}: this "
                             "machine only); read-only unless --web-control")
    parser.add_argument("--web-control", action="store_true",
                        help="let the page change mode, reset faults and start/stop excitation")
    parser.add_argument("--web-host", metavar="NAME", action="append", default=[],
                        help="a further name the page and metrics are reached as (this PC's DNS name, a "
                             "reverse proxy's); repeatable. Every other Host header is refused (DNS rebinding)")
    parser.add_argument("--metrics", metavar="ADDR", default=None,
                        help="serve Prometheus metrics at http://ADDR/metrics (HOST:PORT or unix:PATH)")
    parser.add_argument("--epics", metavar="PREFIX", default=None,
                        help="serve EPICS Channel Access process variables named PREFIX... (e.g. AVIS:T1:); "
                             "read-only unless --epics-control; interfaces and ports from EPICS_CAS_INTF_ADDR_LIST "
                             "and EPICS_CA_SERVER_PORT")
    parser.add_argument("--epics-control", action="store_true",
                        help="let CA clients change mode, reset faults and start/stop excitation (separate from "
                             "--web-control: CA answers the whole network and has no authentication)")
    parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))


def setup_logging(level: str) -> None:
    """stderr; under journald with syslog priority prefixes and journald's timestamp only."""
    configure_logging(level, "avis", sys.stderr)


def options_from_args(args: argparse.Namespace) -> DaemonOptions:
    socket_path = None if args.no_socket else str(args.socket or default_socket_path())
    web = WebOptions(args.web, args.metrics, args.web_control, tuple(args.web_host))
    web.validate(socket_path)  # a bad address is refused before anything starts
    epics = EpicsOptions(args.epics, args.epics_control)
    epics.validate(socket_path)
    if args.record_rotate_s is not None and not args.record_rotate_s > 0:
        raise ValueError(f"--rotate-s must be > 0 s, got {args.record_rotate_s}")
    return DaemonOptions(config=args.config, driver=args.driver, driver_options=parse_driver_options(args.driver_opt),
                         rate_hz=args.rate, record_dir=args.record, record_format=args.record_format,
                         record_rotate_s=args.record_rotate_s, socket_path=socket_path,
                         realtime=args.realtime, web=web, epics=epics)


def run(args: argparse.Namespace) -> int:
    setup_logging(args.log_level)
    try:
        options = options_from_args(args)
    except (ValueError, DriverError) as exc:
        return fail(str(exc))
    daemon = Daemon(options)

    def on_term(signum, _frame):
        log.info("%s: ramping forces to zero and stopping", signal.Signals(signum).name)
        daemon.shutdown(f"{signal.Signals(signum).name} received")

    def on_hup(_signum, _frame):
        def work():
            try:
                result = daemon.reload()
                log.info("SIGHUP: reloaded %s: %s", daemon.config_path, result)
            except (CommandRejected, ConfigError, SwapError) as exc:
                log.error("SIGHUP: reload rejected, nothing changed: %s", exc)
        threading.Thread(target=work, name="avis-reload", daemon=True).start()

    previous = {s: signal.signal(s, h) for s, h in
                ((signal.SIGTERM, on_term), (signal.SIGINT, on_term), (signal.SIGHUP, on_hup))}
    try:
        try:
            daemon.start()
        except (ConfigError, SwapError, DriverError, SocketInUse, OSError, ValueError) as exc:
            return fail(str(exc))
        daemon.wait()
        status = daemon.close()
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    loop = daemon.loop
    log.info("stopped after %d ticks (%s); exit %d", loop.tick if loop else 0,
             (loop.exit_reason if loop else None) or daemon.loop_error, status)
    return status
