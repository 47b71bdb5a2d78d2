"""The serial driver: a USB DAQ board with the four accelerometers and four amplifier outputs.

Speaks the framed protocol of :mod:`avis.drivers.serial.protocol` through pyserial. One tick:

* ``read()``: bytes from the port go through the :class:`StreamDecoder` until the next SENSOR
  frame. Its sequence number is checked against the last one: repeated -> STALE, backwards ->
  REORDERED, a gap -> MISSING (and REORDERED: the counter jumped); bytes that were no valid
  frame (garbage, torn frames, CRC failures) -> CORRUPT. Nothing within ``read_timeout_s``
  raises :class:`DriverTimeoutError`; the sample of that tick, when it comes late, is dropped
  (``late_frames``), never taken as the next tick's reading (LinkDriver._lost_sample). A port that fails or disappears raises
  :class:`DriverOperationError`; later reads reopen it every ``reconnect_interval_s``.
* ``write()``: one COMMAND frame, preceded every heartbeat period by a HEARTBEAT (the board's
  watchdog zeroes the amplifiers when heartbeats stop).

As with CAN, a HEARTBEAT with the resync bit asks the board for a fresh sample on activation,
after a reconnect, and when ``read()`` comes without a ``write()`` since the previous read.
"""
from __future__ import annotations

import select
import time
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np
import serial

from avis.drivers.base import N_CHANNELS, ActuatorCommand, DriverInitializationError, LinkFault, SensorFrame
from avis.drivers.link import LinkDriver, LinkStats, check_link_settings
from avis.drivers.options import settings_from_options
from avis.drivers.serial import protocol as p


@dataclass(frozen=True)
class SerialSettings:
    """Options of the serial driver (``--driver-option key=value``).

    Attributes
    ----------
    port : str
        Device path (``/dev/serial/by-id/...``, ``/dev/ttyACM0``) or a pyserial URL.
    baudrate : int
        UART baud rate (ignored by USB CDC boards and pseudo-terminals).
    floor_sensors : bool
        Report the floor accelerometers (b1..b4) from the SENSOR frames.
    read_timeout_s : float
        Longest wait for one SENSOR frame [s].
    heartbeat_hz : float
        HEARTBEAT rate [Hz].
    reconnect_interval_s : float
        Wait between attempts to reopen a lost port [s].
    """

    port: str = "/dev/ttyACM0"
    baudrate: int = 2000000
    floor_sensors: bool = True
    read_timeout_s: float = 0.05
    heartbeat_hz: float = 100.0
    reconnect_interval_s: float = 0.2

    def __post_init__(self) -> None:
        check_link_settings(self)
        if self.baudrate <= 0:
            raise ValueError(f"option 'baudrate' must be > 0, got {self.baudrate}")


@dataclass
class SerialLinkStats(LinkStats):
    """Link counters of the serial driver."""

    garbage_bytes: int = 0
    crc_errors: int = 0
    board_crc_errors: int = 0


class SerialDriver(LinkDriver):
    """Sensors and amplifiers behind a serial DAQ board.

    Parameters
    ----------
    cfg : PayloadConfig, optional
        Gives the loop rate when ``rate_hz`` is omitted.
    rate_hz : float, optional
        Loop rate [Hz] (sample clock ``t_s = seq / rate_hz``, heartbeat period).
    settings : SerialSettings or mapping of option name -> value, optional
        Port, baud rate, floor sensors and timeouts (:class:`SerialSettings`); a mapping is
        converted and checked like ``--driver-opt``. Default: every option's default.
    port_factory : callable, optional
        ``(port, baudrate) -> serial.Serial``; ``serial.serial_for_url`` by default.
    """

    name = "serial"
    options_class = SerialSettings

    def __init__(self, cfg: Any = None, rate_hz: float | None = None,
                 settings: SerialSettings | Mapping[str, Any] | None = None,
                 port_factory: Callable[..., Any] | None = None) -> None:
        self.settings = settings_from_options(SerialSettings, settings, self.name)
        self.stats = SerialLinkStats()
        super().__init__(cfg, rate_hz)
        self._port_factory = port_factory or (lambda port, baudrate: serial.serial_for_url(
            port, baudrate=baudrate, timeout=0, write_timeout=1.0, exclusive=True))
        self._decoder = p.StreamDecoder(accept=(p.SENSOR, p.STATUS))
        self._frame = SensorFrame(base_accel_m_per_s2=np.zeros(N_CHANNELS) if self.settings.floor_sensors else None)
        self.force_limit_N = p.I32_MAX * p.FORCE_LSB_N

    @property
    def where(self) -> str:
        return repr(self.settings.port)

    # link ------------------------------------------------------------------------------------
    def _open_link(self) -> Any:
        try:
            port = self._port_factory(self.settings.port, self.settings.baudrate)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DriverInitializationError(f"serial: cannot open {self.where}: {exc}") from exc
        try:
            port.reset_input_buffer()  # whatever the board sent before we listened is not this run's
        except (serial.SerialException, OSError):
            pass
        self._decoder.reset()
        return port

    def _close_link(self, port: Any) -> None:
        try:
            port.close()
        except (serial.SerialException, OSError):
            pass

    def _reset_link_state(self) -> None:
        self._expected: int | None = None
        self._lost_run = self._late_only_reads = 0
        self._errors_seen = self._decoder.errors

    def _send_stop(self) -> None:
        self._send(p.encode_command(self._tx_seq, np.zeros(N_CHANNELS), False), "COMMAND")
        self._heartbeat(enable=False, resync=False)

    def _send(self, data: bytes, what: str) -> None:
        port = self._ensure_link()
        try:
            port.write(data)
        except (serial.SerialException, OSError) as exc:
            raise self._link_lost(exc, f"writing {what}") from exc
        self.stats.frames_tx += 1

    def _send_resync(self) -> None:
        self._heartbeat(enable=False, resync=True)

    def _heartbeat(self, enable: bool, resync: bool) -> None:
        self._send(p.encode_heartbeat(self._hb_seq, enable, resync), "HEARTBEAT")
        self._hb_seq = (self._hb_seq + 1) & 0xFFFF

    # data ----------------------------------------------------------------------------------
    def _write(self, command: ActuatorCommand) -> None:
        force, enable = self._safe_command(command)
        if self._heartbeat_due(self._tick):
            self._heartbeat(enable=enable, resync=False)
        self._send(p.encode_command(self._tx_seq, force, enable), "COMMAND")
        self._tx_seq = (self._tx_seq + 1) & 0xFFFF
        self._tick += 1
        self._trigger_pending = True

    def _next_sensor(self, port: Any, deadline: float) -> p.Frame | None:
        dec = self._decoder
        while True:
            fr = dec.next_frame()
            if fr is not None:
                if fr.msg_type == p.SENSOR:
                    return fr
                self._on_status(fr)
                continue
            # Past the deadline, bytes already waiting are still read (a descheduled reader
            # must not call a sample lost that has arrived), up to a second timeout at most.
            now = time.monotonic()
            if now > deadline + self.settings.read_timeout_s:
                return None
            remaining = max(0.0, deadline - now)
            try:
                ready, _, _ = select.select([port.fileno()], [], [], remaining)
                if not ready:
                    return None
                data = port.read(max(1, port.in_waiting))
            except (serial.SerialException, OSError, ValueError) as exc:
                raise self._link_lost(exc, "reading") from exc
            if data:
                dec.feed(data)

    def _read(self) -> SensorFrame:
        port = self._begin_read()
        f = self._frame
        st = self.stats
        faults = LinkFault.NONE
        deadline = time.monotonic() + self.settings.read_timeout_s
        resync = self._expected is None
        jumped = 0
        late: p.Frame | None = None
        fr: p.Frame | None = None
        while True:
            fr = self._next_sensor(port, deadline)
            if fr is None:
                break
            st.frames_rx += 1
            if self._expected is None:
                self._expected = fr.seq
            if self._is_late(fr.seq):
                st.late_frames += 1  # its tick was reported lost; this tick's sample follows it
                late = fr
                continue
            d = (fr.seq - self._expected) & 0xFFFF
            if d == 0xFFFF:
                faults |= LinkFault.STALE
                st.stale += 1
                continue
            if d >= 0x8000:
                faults |= LinkFault.REORDERED
                st.reordered += 1
                continue
            if d:
                faults |= LinkFault.MISSING | LinkFault.REORDERED
                jumped = d
            break
        if fr is None and late is not None:
            # Only samples of ticks given up on came, nothing newer. Once, that is a second
            # late tick (its sample comes with the next one); twice running, the board is a
            # sample behind the ticks (in lockstep, a command it never decoded asked for no
            # sample): its newest sample re-anchors the counter, held as no reading of this tick.
            self._late_only_reads += 1
            if self._late_only_reads >= 2:
                fr = late
                self._expected = fr.seq
                faults |= LinkFault.STALE
        errors = self._decoder.errors
        if errors != self._errors_seen:
            if not resync or fr is None:
                faults |= LinkFault.CORRUPT
            st.garbage_bytes = self._decoder.garbage_bytes
            st.crc_errors = self._decoder.crc_errors
            self._errors_seen = errors
        if fr is None:
            return self._lost_sample(faults, "no SENSOR frame")
        flags, accel, floor = p.decode_sensor(fr)
        f.accel_m_per_s2[:] = accel
        for ch in range(N_CHANNELS):
            f.valid[ch] = not (flags >> ch) & 1
        if f.base_accel_m_per_s2 is not None:
            f.base_accel_m_per_s2[:] = floor
        if resync:
            faults &= ~(LinkFault.MISSING | LinkFault.REORDERED)
            jumped = 0
        return self._took_sample(faults, jumped, (fr.seq + 1) & 0xFFFF)

    def _on_status(self, fr: p.Frame) -> None:
        state, _rejected, crc_errors = p.decode_status(fr)
        self.stats.amplifier_state = state
        self.stats.board_crc_errors = crc_errors
