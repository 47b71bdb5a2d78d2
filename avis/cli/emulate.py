"""``avis emulate can|serial``: play the CAN nodes or the serial DAQ board with the simulated
plant behind them, for hardware-in-the-loop runs of the daemon (drivers/emulator_*.py)."""
from __future__ import annotations

import argparse

from avis.cli.common import fail


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from avis.drivers.emulators import can as emulator_can, serial as emulator_serial

    sub = parser.add_subparsers(dest="bus", metavar="BUS", required=True)
    emulator_can.add_arguments(sub.add_parser("can", help="sensor node + amplifiers on CAN (slcan on a pty, "
                                                          "or python-can's virtual bus)", allow_abbrev=False))
    emulator_serial.add_arguments(sub.add_parser("serial", help="the serial DAQ board on a pty", allow_abbrev=False))


def run(args: argparse.Namespace) -> int:
    from avis.config import ConfigError
    from avis.drivers.emulators import can as emulator_can, serial as emulator_serial

    try:
        return (emulator_can if args.bus == "can" else emulator_serial).serve(args)
    except (ConfigError, ValueError, OSError) as exc:
        return fail(f"emulate {args.bus}: {exc}")
