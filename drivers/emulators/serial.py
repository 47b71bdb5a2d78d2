"""Emulator of the serial DAQ board, with the plant behind it, on a pseudo-terminal.

:class:`SerialBoardEmulator` is the board's firmware logic: it decodes the host's bytes
(:meth:`SerialBoardEmulator.feed`) with the same :class:`StreamDecoder` the driver uses and
answers in ``outbox``: every accepted COMMAND steps the plant one loop period with the
amplifiers' output and is answered with the next SENSOR frame (lockstep); a HEARTBEAT with the
resync bit produces a sample too, and every heartbeat is answered with a STATUS frame.

:class:`BoardTransport` puts it on the master side of a pseudo-terminal published at a stable
path, so the driver opens the slave side with pyserial across processes. Faults (drop,
corrupt, stale, duplicate, delay, late, garbage, silent, unplug) are scheduled by sample number.

Run as a process: ``python -m avis.drivers.emulators.serial --link /tmp/avis-serial ...`` or
``avis emulate serial ...``.
"""
from __future__ import annotations

import argparse
import sys
import time
from typing import Any, Callable, Sequence

import numpy as np

from avis.drivers.emulators.core import (Amplifiers, LockstepNode, add_common_arguments, build_common, emulator_main,
                                        run_until_signalled)
from avis.drivers.emulators.faults import FaultPlan
from avis.drivers.emulators.pty import PtyPort, PtyTransport
from avis.drivers.serial import protocol as p


class SerialBoardEmulator(LockstepNode):
    """The DAQ board: four accelerometers, four floor accelerometers, four amplifier outputs.

    Parameters
    ----------
    plant : object with ``step(force_N) -> (accel, base_accel)``
    rate_hz : float
    amplifiers : Amplifiers, optional
    faults : FaultPlan, optional
    sensor_range_m_per_s2 : float
        Beyond this the over-range flag of the channel is set.
    seed : int
        Seed of the garbage fault's bytes.
    clock : callable
        Wall clock for the silent fault [s].
    """

    def __init__(self, plant: Any, rate_hz: float, amplifiers: Amplifiers | None = None,
                 faults: FaultPlan | None = None, sensor_range_m_per_s2: float = 20.0, seed: int = 0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(plant, rate_hz, amplifiers, faults, sensor_range_m_per_s2, seed, clock)
        self.decoder = p.StreamDecoder(accept=(p.COMMAND, p.HEARTBEAT))
        self._status_seq = 0
        self._crc_seen = 0

    def feed(self, data: bytes) -> None:
        """Bytes from the host."""
        dec = self.decoder
        dec.feed(data)
        while True:
            fr = dec.next_frame()
            if fr is None:
                break
            if fr.msg_type == p.HEARTBEAT:
                enable, resync = p.decode_heartbeat(fr)
                self.amps.heartbeat(fr.seq, enable, self.t_s, modulo=1 << 16)
                self.outbox.append(p.encode_status(self._status_seq, int(self.amps.check(self.t_s)),
                                                   self.amps.command_errors, dec.crc_errors))
                self.amps.command_errors = 0
                self._status_seq = (self._status_seq + 1) & 0xFFFF
                if resync:
                    self._produce()
            elif fr.msg_type == p.COMMAND:
                enable, force = p.decode_command(fr)
                self.amps.command(np.asarray(force), fr.seq, enable, modulo=1 << 16)
                self._produce()
        if dec.crc_errors != self._crc_seen:
            # A torn or corrupted command: that tick's force is not trusted.
            self._crc_seen = dec.crc_errors
            self.amps.command(None, None, False)

    def _counter(self, n: int) -> int:
        return n & 0xFFFF

    def _encode_sample(self, counter: int, accel: np.ndarray, base: np.ndarray) -> list[bytes]:
        flags = sum(int(o) << ch for ch, o in enumerate(self.over_range(accel) + self.over_range(base)))
        return [p.encode_sensor(counter, accel, base, flags)]

    def _corrupt(self, frame: bytes) -> bytes:
        bad = bytearray(frame)
        bad[10] ^= 0x10  # one bit of accel 1, after the CRC was computed
        return bytes(bad)

    def _garbage(self) -> bytes:
        return self._rng.integers(0, 256, 23, dtype=np.uint8).tobytes()

    def take_outbox(self) -> bytes:
        out = b"".join(self.outbox)
        self.outbox = []
        return out


class BoardTransport(PtyTransport):
    """The board on the master side of a pseudo-terminal (the host opens ``port.link_path``)."""

    def __init__(self, board: SerialBoardEmulator, port: PtyPort) -> None:
        super().__init__(board, port)
        self.board = board

    def _feed(self, data: bytes) -> None:
        self.board.feed(data)

    def _take_output(self) -> bytes:
        return self.board.take_outbox()

    def _on_unplug(self) -> None:
        self.board.decoder.reset()


add_arguments = add_common_arguments


def serve(args: argparse.Namespace) -> int:
    """Run the serial board emulator until SIGTERM / SIGINT."""
    s = build_common(args)
    board = SerialBoardEmulator(s.plant, s.rate_hz, s.amplifiers, s.faults, s.sensor_range_m_per_s2, s.seed)
    transport = BoardTransport(board, PtyPort(args.link))
    banner = f"avis emulate serial: pty at {args.link} ({transport.port.device}), {s.rate_hz:g} Hz"
    return run_until_signalled(transport, board, args.events, banner, transport.port.close)


def main(argv: Sequence[str] | None = None) -> int:
    return emulator_main(argv, "python -m avis.drivers.emulators.serial", __doc__, add_arguments, serve)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
