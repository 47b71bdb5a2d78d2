"""Emulator of the CAN hardware: sensor node and four amplifiers, with the plant between them.

:class:`CanNodeEmulator` is the nodes' logic, independent of how frames travel: it takes the
controller's frames (:meth:`CanNodeEmulator.handle`) and leaves its answers in ``outbox``.
Every accepted command set (AMP_CMD_12 + AMP_CMD_34, or FD_CMD) steps the plant one loop
period with the amplifiers' output and is answered with the next sample (lockstep); a
heartbeat with Resync also produces a sample (controller start and reconnect). Frames are
encoded with the DBC (config/avis.dbc) exactly as the controller's driver decodes them.

Two transports carry the frames:

* :class:`VirtualTransport`: python-can's virtual bus, in-process (unit tests, benchmarks);
* :class:`SlcanTransport`: the slcan (Lawicel) ASCII protocol on the master side of a
  pseudo-terminal, so the controller uses python-can's own ``slcan`` interface on the slave
  side, across processes, as it would with a USB-CAN adapter.

Run as a process: ``python -m avis.drivers.emulators.can --link /tmp/avis-can ...`` or
``avis emulate can ...`` (see :func:`main`).
"""
from __future__ import annotations

import argparse
import sys
import time
from typing import Any, Callable, Sequence

import can
import numpy as np
from can.util import CAN_FD_DLC, len2dlc

from avis.drivers.can.protocol import COUNTER_MODULO, CanLayout, FrameError, FrameSpec, load_layout, signal_limit
from avis.drivers.emulators.core import (Amplifiers, LockstepNode, add_common_arguments, build_common, emulator_main,
                                        run_until_signalled)
from avis.drivers.emulators.faults import FaultPlan
from avis.drivers.emulators.pty import PtyPort, PtyTransport


class CanNodeEmulator(LockstepNode):
    """The sensor node and the amplifiers of the CAN layout, with a plant behind them.

    Parameters
    ----------
    plant : object with ``step(force_N) -> (accel, base_accel)``
    layout : CanLayout
    rate_hz : float
        Loop rate; plant time advances 1 / rate_hz per sample.
    amplifiers : Amplifiers, optional
    faults : FaultPlan, optional
    sensor_range_m_per_s2 : float
        Accelerometer full scale; beyond it the OverRange bit is set.
    seed : int
        Seed of the garbage fault's random bytes.
    clock : callable
        Wall clock for the silent fault [s].
    """

    def __init__(self, plant: Any, layout: CanLayout, rate_hz: float, amplifiers: Amplifiers | None = None,
                 faults: FaultPlan | None = None, sensor_range_m_per_s2: float = 20.0, seed: int = 0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(plant, rate_hz, amplifiers, faults, sensor_range_m_per_s2, seed, clock)
        self.layout = layout
        self._parts: list[dict[str, Any] | None] = [None] * len(layout.commands)
        self._last_cmd = layout.commands[-1].frame_id
        self._cmd_index = {s.frame_id: i for i, s in enumerate(layout.commands)}
        self._status_counter = 0
        lo, hi = signal_limit(layout.sensors[0], layout.sensors[0].channels[0][0])
        self._clip = min(-lo, hi)

    # receiving -------------------------------------------------------------------------------
    def handle(self, msg: can.Message) -> None:
        """Process one frame from the controller."""
        if msg.is_error_frame or msg.is_remote_frame:
            return
        spec = self.layout.by_id.get(msg.arbitration_id)
        if spec is None:
            return
        i = self._cmd_index.get(spec.frame_id)
        try:
            values = spec.decode(msg.data)
        except FrameError:
            self.amps.command_errors = min(self.amps.command_errors + 1, 3)
            if i is not None:
                self._parts[i] = None
                if spec.frame_id == self._last_cmd:
                    self._apply_commands()
            return
        if spec.frame_id == self.layout.heartbeat.frame_id:
            self.amps.heartbeat(int(values["Counter"]), bool(values["Enable"]), self.t_s)
            self.outbox.append(self._status())
            if values["Resync"]:
                self._produce()
        elif i is not None:
            self._parts[i] = values
            if spec.frame_id == self._last_cmd:
                self._apply_commands()

    def _apply_commands(self) -> None:
        force = np.zeros(4)
        counters, enables, ok = set(), [], True
        for spec, part in zip(self.layout.commands, self._parts):
            if part is None:
                ok = False
                continue
            counters.add(int(part["Counter"]))
            enables.append(bool(part["Enable"]))
            for sig, ch, _ in spec.channels:
                force[ch] = part[sig]
        # A set whose frames disagree on the counter is not one tick's command.
        ok = ok and len(counters) == 1
        self.amps.command(force if ok else None, counters.pop() if ok else None, all(enables) if ok else False)
        self._parts = [None] * len(self.layout.commands)
        self._produce()

    def _status(self) -> can.Message:
        spec = self.layout.status
        msg = spec.can_message()
        state = self.amps.check(self.t_s)
        msg.data = spec.encode({"Counter": self._status_counter, "State": int(state),
                                "CommandErrors": self.amps.command_errors})
        self.amps.command_errors = 0
        self._status_counter = (self._status_counter + 1) % COUNTER_MODULO
        return msg

    # producing (LockstepNode hooks) -----------------------------------------------------------
    def _counter(self, n: int) -> int:
        return n % COUNTER_MODULO

    def _encode_sample(self, counter: int, accel: np.ndarray, base: np.ndarray) -> list[can.Message]:
        return [self._sensor_frame(spec, counter, accel, base) for spec in self.layout.sensors]

    def _corrupt(self, frame: can.Message) -> can.Message:
        frame.data[3] ^= 0x10  # one bit flipped after the checksum was computed
        return frame

    def _garbage(self) -> can.Message:
        junk = self.layout.sensors[0].can_message()
        junk.data = bytearray(self._rng.integers(0, 256, junk.dlc, dtype=np.uint8).tobytes())
        return junk

    def _bus_error(self) -> can.Message:
        return can.Message(is_error_frame=True, arbitration_id=0x20000004, is_extended_id=True)

    def _copy(self, m: can.Message) -> can.Message:
        return can.Message(arbitration_id=m.arbitration_id, is_extended_id=False, is_fd=m.is_fd,
                           bitrate_switch=m.bitrate_switch, data=bytes(m.data))

    def _sensor_frame(self, spec: FrameSpec, counter: int, accel: np.ndarray, base: np.ndarray) -> can.Message:
        values: dict[str, Any] = {"Counter": counter}
        clip = self._clip
        for sig, ch, kind in spec.channels:
            v = float(accel[ch] if kind == "accel" else base[ch])
            values[sig] = clip if v > clip else (-clip if v < -clip else v)
        for sig, ch, kind in spec.flags:
            values[sig] = int(not abs(float(accel[ch] if kind == "accel" else base[ch])) <= self.range)
        msg = spec.can_message()
        msg.data = spec.encode(values)
        return msg

    def take_outbox(self) -> list[can.Message]:
        out, self.outbox = self.outbox, []
        return out


# --- transports --------------------------------------------------------------------------------
class VirtualTransport:
    """The emulator on python-can's virtual bus (same process as the driver).

    Call :meth:`service` from the test's loop (deterministic, single thread) or run
    :meth:`serve_forever` in a thread.
    """

    def __init__(self, emulator: CanNodeEmulator, channel: str = "avis") -> None:
        self.emulator = emulator
        self.bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self._stop = False

    def service(self, timeout_s: float = 0.0) -> int:
        """Handle every frame waiting (the first may be waited for up to ``timeout_s``)."""
        n = 0
        msg = self.bus.recv(timeout_s)
        while msg is not None:
            self.emulator.handle(msg)
            n += 1
            msg = self.bus.recv(0.0)
        for out in self.emulator.take_outbox():
            self.bus.send(out)
        self.emulator.unplug_request = None  # nothing to unplug on a virtual bus
        return n

    def serve_forever(self, poll_s: float = 0.01) -> None:
        while not self._stop:
            self.service(poll_s)

    def stop(self) -> None:
        self._stop = True

    def close(self) -> None:
        self.bus.shutdown()


def slcan_line(msg: can.Message) -> bytes:
    """One frame in the slcan ASCII protocol (t/b for standard classic/FD frames)."""
    if msg.is_fd:
        return f"b{msg.arbitration_id:03X}{len2dlc(len(msg.data)):X}{bytes(msg.data).hex().upper()}\r".encode()
    return f"t{msg.arbitration_id:03X}{len(msg.data):d}{bytes(msg.data).hex().upper()}\r".encode()


def parse_slcan_line(line: bytes) -> can.Message | bytes | None:
    """A line from the controller: a Message for t/b/d frames, the reply bytes for a command,
    None for nothing to do. Raises ValueError for a malformed frame line."""
    if not line:
        return None
    kind = chr(line[0])
    text = line.decode("ascii", errors="replace")
    if kind in "tdb":
        fid = int(text[1:4], 16)
        code = int(text[4], 16)
        length = CAN_FD_DLC[code] if kind in "db" else code
        if kind == "t" and length > 8:
            raise ValueError(f"slcan: DLC {length} on a classic frame")
        hexdata = text[5:5 + 2 * length]
        if len(hexdata) != 2 * length:
            raise ValueError(f"slcan: frame line {text!r} is short")
        return can.Message(arbitration_id=fid, is_extended_id=False, is_fd=kind != "t", bitrate_switch=kind == "b",
                           data=bytes.fromhex(hexdata))
    if kind in "TDBrR":
        return None  # extended and remote frames are not part of the layout
    replies = {"V": b"V1013\r", "v": b"v1013\r", "N": b"NAVIS\r", "F": b"F00\r"}
    if kind in replies:
        return replies[kind]
    if kind in "OCLSsYZMmXWQ":
        return b"\r"
    return b"\a"


class SlcanTransport(PtyTransport):
    """The emulator as an slcan adapter on a pseudo-terminal (the controller opens ``port.link_path``)."""

    def __init__(self, emulator: CanNodeEmulator, port: PtyPort) -> None:
        super().__init__(emulator, port)
        self.emulator = emulator
        self._buffer = bytearray()
        self.bad_lines = 0

    def _feed(self, data: bytes) -> None:
        self._buffer.extend(data)
        while True:
            end = self._buffer.find(b"\r")
            if end < 0:
                break
            line = bytes(self._buffer[:end])
            del self._buffer[:end + 1]
            try:
                item = parse_slcan_line(line)
            except (ValueError, IndexError):
                self.bad_lines += 1
                self.port.write(b"\a")
                continue
            if isinstance(item, can.Message):
                self.emulator.handle(item)
            elif item:
                self.port.write(item)

    def _take_output(self) -> bytes:
        # slcan cannot carry error frames
        return b"".join(slcan_line(m) for m in self.emulator.take_outbox() if not m.is_error_frame)

    def _on_unplug(self) -> None:
        self._buffer.clear()


# --- process entry point -----------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_common_arguments(parser)
    parser.add_argument("--layout", choices=("classic", "fd"), default="classic")
    parser.add_argument("--no-floor-sensors", action="store_true", help="do not send FLOOR_12/FLOOR_34")


def serve(args: argparse.Namespace) -> int:
    """Run the CAN emulator until SIGTERM / SIGINT."""
    s = build_common(args)
    layout = load_layout(args.layout, not args.no_floor_sensors)
    emu = CanNodeEmulator(s.plant, layout, s.rate_hz, s.amplifiers, s.faults, s.sensor_range_m_per_s2, s.seed)
    # python-can's virtual bus exists only inside one process: a separate emulator process
    # speaks slcan on a pty (in-process tests use VirtualTransport directly).
    transport = SlcanTransport(emu, PtyPort(args.link))
    banner = f"avis emulate can: slcan at {args.link} ({transport.port.device}), {layout.name} layout, {s.rate_hz:g} Hz"
    return run_until_signalled(transport, emu, args.events, banner, transport.port.close)


def main(argv: Sequence[str] | None = None) -> int:
    return emulator_main(argv, "python -m avis.drivers.emulators.can", __doc__, add_arguments, serve)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
