"""The CAN driver: the four accelerometers and four amplifiers as CAN nodes, through python-can.

Any python-can interface works (``socketcan`` on the controller PC, ``slcan`` adapters, the
``virtual`` bus in tests), chosen by :class:`CanSettings`. One tick is

* ``read()``: collect the sensor frames of the next sample (ACCEL_12, ACCEL_34 and, with floor
  sensors, FLOOR_12, FLOOR_34; or one FD_SENSORS). Each frame is checked before use: length,
  checksum (CRC-8 in byte 0), and its rolling counter against the sample being assembled.
  What fails is never used; it is reported in ``SensorFrame.link_faults`` (CORRUPT, STALE,
  REORDERED, MISSING, TIMEOUT, BUS_ERROR for error frames) and as ``valid`` False per channel.
  Nothing at all within ``read_timeout_s`` raises :class:`DriverTimeoutError`; a failing
  interface (bus-off, adapter unplugged) raises :class:`DriverOperationError`, and the next
  reads try to reopen it every ``reconnect_interval_s``.
* ``write()``: AMP_CMD_12 and AMP_CMD_34 (or FD_CMD) with the tick's counter and the enable
  bit, preceded every ``heartbeat`` period by AMP_HEARTBEAT. The amplifiers' own watchdog
  drops their output to zero when heartbeats stop (see drivers/emulators/can.py for the node
  side), so a dead controller PC cannot leave force on the table.

Heartbeat ``Resync`` asks the sensor node for a fresh sample: sent on activation, after a
reconnect, and when ``read()`` is called without a ``write()`` since the last read (a lockstep
emulator answers each command set with one sample and would otherwise wait forever).
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import can
import numpy as np

from avis.drivers.base import (
    N_CHANNELS, ActuatorCommand, DriverInitializationError, LinkFault,
    SensorFrame,
)
from avis.drivers.link import LinkDriver, LinkStats, check_link_settings
from avis.drivers.options import settings_from_options
from avis.drivers.can.protocol import COUNTER_MODULO, LAYOUTS, FrameError, load_layout, signal_limit

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CanSettings:
    """Options of the CAN driver (``--driver-option key=value``).

    Attributes
    ----------
    interface : str or None
        python-can interface name: socketcan, slcan, virtual, pcan, ... None (the default):
        whatever python-can's own configuration says (``CAN_INTERFACE``, ``~/.canrc``,
        ``can.rc``), exactly as ``can.Bus()`` would open; avis adds no default of its own.
    channel : str or None
        Interface channel: ``can0``, a serial port for slcan, a virtual bus name. None: from
        python-can's configuration.
    bitrate : int or None
        Nominal bit rate [bit/s] passed to the interface (None: leave as configured, e.g. by
        ``ip link`` for socketcan).
    data_bitrate : int or None
        CAN FD data-phase bit rate [bit/s] for interfaces that take it.
    layout : str
        ``classic`` or ``fd`` (docs/can.md).
    floor_sensors : bool
        Expect the floor accelerometers (FLOOR_12/FLOOR_34 on classic CAN).
    read_timeout_s : float
        Longest wait for one sample's frames [s].
    heartbeat_hz : float
        AMP_HEARTBEAT rate [Hz]; the amplifiers' watchdog must be several periods long.
    reconnect_interval_s : float
        Wait between attempts to reopen a lost interface [s].
    sleep_after_open_s : float
        slcan only: settle time after opening the serial port [s] (python-can's default is 2 s).
    tty_baudrate : int
        slcan only: serial baud rate of the adapter.
    emulated_bus : bool
        The link has no physical bit rate (an emulator on a pty, python-can's virtual bus): the
        start-up bus-load check then warns instead of refusing a layout a real bus cannot carry.
    """

    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = None
    data_bitrate: int | None = None
    layout: str = "classic"
    floor_sensors: bool = True
    read_timeout_s: float = 0.05
    heartbeat_hz: float = 100.0
    reconnect_interval_s: float = 0.2
    sleep_after_open_s: float = 0.0
    tty_baudrate: int = 115200
    emulated_bus: bool = False

    def __post_init__(self) -> None:
        if self.layout not in LAYOUTS:
            raise ValueError(f"option 'layout' must be one of {', '.join(LAYOUTS)}, got {self.layout!r}")
        check_link_settings(self)
        if self.sleep_after_open_s < 0:
            raise ValueError(f"option 'sleep_after_open_s' must be >= 0, got {self.sleep_after_open_s}")


@dataclass
class CanLinkStats(LinkStats):
    """Link counters of the CAN driver."""

    corrupt: int = 0
    error_frames: int = 0


def _interface_kwargs(s: CanSettings) -> dict[str, Any]:
    # Only what was set: the rest is python-can's configuration (can.util.load_config).
    kwargs: dict[str, Any] = {k: v for k, v in (("interface", s.interface), ("channel", s.channel)) if v is not None}
    if s.bitrate is not None:
        kwargs["bitrate"] = s.bitrate
    if s.layout == "fd" and s.interface not in ("slcan",):
        kwargs["fd"] = True
        if s.data_bitrate is not None:
            kwargs["data_bitrate"] = s.data_bitrate
    if s.interface == "slcan":
        kwargs["sleep_after_open"] = s.sleep_after_open_s
        kwargs["tty_baudrate"] = s.tty_baudrate
    return kwargs


class CanDriver(LinkDriver):
    """Sensors and amplifiers on a CAN bus (layout in config/avis.dbc).

    Parameters
    ----------
    cfg : PayloadConfig, optional
        The payload; gives the loop rate (``runtime.rate_hz``) when ``rate_hz`` is omitted.
    rate_hz : float, optional
        Loop rate [Hz]; sets the sample clock ``t_s = seq / rate_hz`` and the heartbeat period.
    settings : CanSettings or mapping of option name -> value, optional
        Interface, channel, bit rates, layout and timeouts (:class:`CanSettings`); a mapping
        is converted and checked like ``--driver-opt``. Default: every option's default.
    bus_factory : callable, optional
        ``(**kwargs) -> can.BusABC``; ``can.Bus`` by default (tests may wrap it).
    """

    name = "can"
    options_class = CanSettings
    counter_modulo = COUNTER_MODULO

    def __init__(self, cfg: Any = None, rate_hz: float | None = None,
                 settings: CanSettings | Mapping[str, Any] | None = None,
                 bus_factory: Callable[..., can.BusABC] | None = None) -> None:
        self.settings = settings_from_options(CanSettings, settings, self.name)
        self.stats = CanLinkStats()
        super().__init__(cfg, rate_hz)
        self._bus_factory = bus_factory or can.Bus
        self.layout = load_layout(self.settings.layout, self.settings.floor_sensors)
        self._frame = SensorFrame(base_accel_m_per_s2=np.zeros(N_CHANNELS) if self.settings.floor_sensors else None)
        # Pre-resolved hot-path tables: sensor frame id -> index, per-frame signal -> channel.
        self._sensor_index = {spec.frame_id: i for i, spec in enumerate(self.layout.sensors)}
        self._status_id = self.layout.status.frame_id
        self._filled = np.zeros(len(self.layout.sensors), dtype=bool)
        self._tx = [(spec, spec.can_message(), {"Counter": 0, "Enable": 0, **{n: 0.0 for n, _, _ in spec.channels}})
                    for spec in self.layout.commands]
        self._hb_spec = self.layout.heartbeat
        self._hb_msg = self._hb_spec.can_message()
        lo, hi = signal_limit(self.layout.commands[0], self.layout.commands[0].channels[0][0])
        self.force_limit_N = min(-lo, hi)
        self.bus_load = self._check_bus_load()

    def _check_bus_load(self) -> float:
        """Worst-case bus load of this layout at this rate (drivers/can/budget.py), checked at
        start, before anything is designed or opened: over 100 % the samples cannot all arrive
        in a tick (refused on a real bus; python-can's virtual bus has no bit rate, so a
        warning there, and with ``emulated_bus``), over 70 % (docs/can.md's design rule) a warning."""
        from avis.drivers.can.budget import budget

        s = self.settings
        nominal = float(s.bitrate or 1e6)  # unset: the classic maximum, the most lenient case
        data = float(s.data_bitrate or 5e6)
        bb = budget(self.layout, nominal, data, s.heartbeat_hz)
        load = bb.load(self.rate_hz)
        what = (f"can: layout {s.layout}{' with floor sensors' if s.floor_sensors else ''} at {self.rate_hz:g} Hz "
                f"needs {100 * load:.0f} % of a {nominal / 1e6:g} Mbit/s bus"
                + (f" ({data / 1e6:g} Mbit/s data phase)" if s.layout == "fd" else "") + " (worst-case stuffing)")
        rate = f"--rate <= {bb.max_rate_hz(1.0):.0f} Hz ({bb.max_rate_hz(0.7):.0f} Hz for 70 %)"
        fix = (f"--driver-opt layout=fd, --driver-opt floor_sensors=false, or {rate}" if s.layout == "classic"
               else f"a higher --driver-opt data_bitrate=..., floor_sensors=false, or {rate}")
        emulated = s.emulated_bus or s.interface == "virtual"
        if load > 1.0 and not emulated:
            raise DriverInitializationError(f"{what}: the samples of a tick cannot all arrive within it; use {fix}")
        if load > 0.7:
            log.warning("%s: over the 70 %% design rule of docs/can.md%s; consider %s", what,
                        " (an emulated bus has no bit rate: a real one would not keep up)" if load > 1.0 else "", fix)
        return load

    @property
    def where(self) -> str:
        iface = self.settings.interface or "python-can's configured interface"
        chan = self.settings.channel if self.settings.channel is not None else "python-can's configured channel"
        return f"{iface} {chan!r}"

    # link ------------------------------------------------------------------------------------
    def _open_link(self) -> can.BusABC:
        kwargs = _interface_kwargs(self.settings)
        try:
            bus = self._bus_factory(**kwargs)
        except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
            raise DriverInitializationError(f"can: cannot open {self.where}: {exc} (the bus is not there, or "
                                            "interface/channel are wrong: --driver-opt interface=... channel=...)") from exc
        if self.settings.interface != "virtual":  # software filtering on virtual would cost per frame
            ids = [s.frame_id for s in self.layout.sensors] + [self._status_id]
            try:
                bus.set_filters([{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids])
            except (can.CanError, NotImplementedError):
                pass
        return bus

    def _close_link(self, bus: can.BusABC) -> None:
        try:
            bus.shutdown()
        except (can.CanError, OSError):
            pass

    def _reset_link_state(self) -> None:
        self._expected: int | None = None  # sample counter being assembled; None = resynchronise
        self._lost_run = self._late_only_reads = 0

    def _send_stop(self) -> None:
        self._send_commands(np.zeros(N_CHANNELS), enable=False)
        self._send_heartbeat(enable=False, resync=False)

    def _send(self, msg: can.Message, what: str) -> None:
        bus = self._ensure_link()
        try:
            bus.send(msg)
        except (can.CanError, OSError, ValueError) as exc:
            raise self._link_lost(exc, f"sending {what}") from exc
        self.stats.frames_tx += 1

    def _send_resync(self) -> None:
        self._send_heartbeat(enable=False, resync=True)

    def _send_heartbeat(self, enable: bool, resync: bool) -> None:
        values: dict[str, float] = {"Counter": self._hb_seq, "Enable": int(enable), "Resync": int(resync)}
        # python-can declares Message.data a bytearray; bytes are what it deep-copies for free.
        self._hb_msg.data = bytes(self._hb_spec.encode(values))  # type: ignore[assignment]
        self._send(self._hb_msg, "AMP_HEARTBEAT")
        self._hb_seq = (self._hb_seq + 1) % COUNTER_MODULO

    def _send_commands(self, force_N: np.ndarray, enable: bool) -> None:
        lim = self.force_limit_N
        counter = self._tx_seq
        for spec, msg, values in self._tx:
            values["Counter"] = counter
            values["Enable"] = int(enable)
            for sig, ch, _ in spec.channels:
                f = float(force_N[ch])
                values[sig] = lim if f > lim else (-lim if f < -lim else f)
            # Immutable bytes: python-can's virtual bus deep-copies every frame it sends, and a
            # deep copy of bytes is free where one of a bytearray costs microseconds.
            msg.data = bytes(spec.encode(values))  # type: ignore[assignment]
            self._send(msg, spec.name)

    # data ----------------------------------------------------------------------------------
    def _write(self, command: ActuatorCommand) -> None:
        force, enable = self._safe_command(command)
        if self._heartbeat_due(self._tick):
            self._send_heartbeat(enable=enable, resync=False)
        self._send_commands(force, enable)
        self._tx_seq = (self._tx_seq + 1) % COUNTER_MODULO
        self._tick += 1
        self._trigger_pending = True

    def _read(self) -> SensorFrame:
        bus = self._begin_read()
        f = self._frame
        filled = self._filled
        filled[:] = False
        faults = LinkFault.NONE
        expected: int | None = self._expected
        resync = expected is None
        sensors = self.layout.sensors
        index = self._sensor_index
        accel, base = f.accel_m_per_s2, f.base_accel_m_per_s2
        valid = f.valid
        valid[:] = True
        st = self.stats
        deadline = time.monotonic() + self.settings.read_timeout_s
        jumped = 0
        n_needed = len(sensors)
        n_have = 0
        late = 0
        saw_late = False
        while n_have < n_needed:
            # Past the deadline, frames already queued are still taken (a descheduled reader
            # must not call a sample lost that has arrived), but only a bounded number.
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                remaining = 0.0
                late += 1
                if late > 4 * n_needed:
                    break
            try:
                msg = bus.recv(remaining)
            except (can.CanError, OSError) as exc:
                raise self._link_lost(exc, "receiving") from exc
            except (ValueError, IndexError):
                # A malformed line from a serial adapter (slcan): line noise, not a frame.
                faults |= LinkFault.CORRUPT
                st.corrupt += 1
                continue
            if msg is None:
                break
            st.frames_rx += 1
            if msg.is_error_frame:
                faults |= LinkFault.BUS_ERROR
                st.error_frames += 1
                continue
            i = index.get(msg.arbitration_id)
            if i is None:
                if msg.arbitration_id == self._status_id:
                    self._on_status(msg)
                continue
            spec = sensors[i]
            try:
                values = spec.decode(msg.data)
            except FrameError:
                faults |= LinkFault.CORRUPT
                st.corrupt += 1
                continue
            counter = int(values["Counter"])
            if self._is_late(counter):
                st.late_frames += 1  # of a tick whose read timed out: this tick's sample follows
                saw_late = True
                continue
            if expected is None:
                expected = counter
            d = (counter - expected) % COUNTER_MODULO
            if d == 0:
                if filled[i]:
                    faults |= LinkFault.STALE  # the same frame twice in one sample
                    st.stale += 1
                    continue
            elif d == COUNTER_MODULO - 1:
                faults |= LinkFault.STALE  # counter did not advance: old or repeated data
                st.stale += 1
                continue
            elif d > COUNTER_MODULO // 2:
                faults |= LinkFault.REORDERED  # older sample arriving late
                st.reordered += 1
                continue
            else:
                # A newer sample started: the one being assembled is lost.
                faults |= LinkFault.REORDERED | LinkFault.MISSING
                st.reordered += 1
                jumped += d
                expected = counter
                filled[:] = False
                valid[:] = True
                n_have = 0
            filled[i] = True
            n_have += 1
            for sig, ch, kind in spec.channels:
                if kind == "accel":
                    accel[ch] = values[sig]
                elif base is not None:
                    base[ch] = values[sig]
            for sig, ch, kind in spec.flags:
                if kind == "accel" and values[sig]:
                    valid[ch] = False
        if n_have == 0:
            if saw_late:
                # Only late samples, twice running: the node is a sample behind the ticks (in
                # lockstep, a command set it never decoded asked for no sample); resynchronise
                # on the next complete sample (see LinkDriver._lost_sample).
                self._late_only_reads += 1
                if self._late_only_reads >= 2:
                    self._expected = None
            return self._lost_sample(faults, "no sensor frame")
        if n_have < n_needed:
            faults |= LinkFault.TIMEOUT | LinkFault.MISSING
            st.timeouts += 1
            for missing in np.flatnonzero(~filled):
                for sig, ch, kind in sensors[int(missing)].channels:
                    if kind == "accel":
                        valid[ch] = False
                        accel[ch] = 0.0
                    elif base is not None:
                        base[ch] = 0.0
        if resync and n_have == n_needed:
            # The first sample after (re)start or a timeout re-anchors the counter; the gap
            # was already reported when it happened.
            faults &= ~(LinkFault.REORDERED | LinkFault.MISSING)
            jumped = 0
        assert expected is not None  # n_have > 0: some frame set it
        return self._took_sample(faults, jumped, (expected + 1) % COUNTER_MODULO)

    def _on_status(self, msg: can.Message) -> None:
        try:
            values = self.layout.status.decode(msg.data)
        except FrameError:
            self.stats.corrupt += 1
            return
        self.stats.amplifier_state = int(values["State"])
