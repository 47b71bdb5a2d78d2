"""The EPICS process: process variables of the running daemon over Channel Access (caproto).

Runs in a child of the daemon (:mod:`avis.runtime.service.epics`). It serves :data:`PVS`
under the prefix of ``--epics``, refreshed from

- the status over the control socket (every :data:`STATUS_PERIOD_S`, through
  :class:`avis.Client`): mode, payload, latched fault, loop health, excitation;
- the loop's ticks from the shared-memory tap (every :data:`SIGNALS_PERIOD_S`): plate rms by
  band, forces, isolation figures (:mod:`avis.runtime.service.signals`).

A value not measured yet (NaN) is served with an INVALID/UDF alarm; while the daemon does not
answer, ``UP`` is 0 and every status PV carries an INVALID/COMM alarm.

Writes: only with ``--epics-control`` (otherwise every PV is read-only to clients: CA reports no
write access), only ``mode``, ``fault-reset`` and ``excitation``, each put turned into a control
request and validated by the control protocol's own parser
(:func:`~avis.runtime.service.protocol.parse_request`) before it is sent. A refused put (bad value,
a daemon that says no) fails with ECA_PUTFAIL carrying the reason, leaves a WRITE/MAJOR alarm on
the PV, changes nothing, and its reason is in ``CMD:MSG``.
"""
from __future__ import annotations

import asyncio
import logging
import math
from dataclasses import dataclass
from typing import Any, Awaitable, Callable, NoReturn

from caproto import AccessRights, AlarmSeverity, AlarmStatus, ChannelChar, ChannelDouble, ChannelInteger, ChannelString
from caproto.asyncio.server import Context

from avis.runtime.bundle import ALL_MODES
from avis.runtime.service.protocol import ProtocolError, encode, parse_request
from avis.runtime.service.signals import BANDS_HZ, ISOLATION_BAND_HZ, SIDES, SignalTracker, Signals
from avis.runtime.service.web_link import DaemonError, StatusLink, control_request, while_parent_lives
from avis.runtime.service.web_tap import TapReader, TapSpec

log = logging.getLogger("avis.epics")

STATUS_PERIOD_S = 0.25
SIGNALS_PERIOD_S = 0.5
COMMAND_TIMEOUT_S = 60.0
EPICS_COMMANDS = ("mode", "fault-reset", "excitation")
TEXT_CHARS = 256  # long texts (fault message, command outcome) as CHAR waveforms


class WriteRefused(Exception):
    """A put that was not carried out; caproto answers it with ECA_PUTFAIL and this message."""


@dataclass(frozen=True)
class PV:
    """One process variable: name after the prefix, CA type, units, what it is."""

    suffix: str
    kind: str  # double | long | string | text
    units: str
    doc: str
    write: str | None = None  # the command a put sends (None: read-only)
    value: Any = None
    precision: int = 4


def _band(b: tuple[float, float]) -> str:
    return f"{b[0]:g}_{b[1]:g}HZ"


def _pvs() -> tuple[PV, ...]:
    out = [
        PV("UP", "long", "", "1 while the daemon answers its control socket"),
        PV("MODE", "string", "", "running mode; a put asks for another (" + ", ".join(ALL_MODES) + ")", "mode", ""),
        PV("PAYLOAD", "string", "", "payload name"),
        PV("FAULT", "long", "", "1 while a supervisor fault is latched (MAJOR alarm)"),
        PV("FAULT:CODE", "string", "", "latched fault's code, empty when none"),
        PV("FAULT:MSG", "text", "", "latched fault's message"),
        PV("FAULT:RESET", "long", "", "put 1: reset the latched fault", "fault-reset", 0),
        PV("LOOP:TICK", "double", "", "loop ticks executed (a double: exact to 2^53)", precision=0),
        PV("LOOP:RATE", "double", "Hz", "loop rate", precision=1),
        PV("LOOP:OVERRUNS", "long", "", "ticks that ended after the next deadline"),
        PV("LOOP:LATE:P50", "double", "us", "wake-up lateness, median over the timing window", precision=1),
        PV("LOOP:LATE:P99", "double", "us", "wake-up lateness, 99th percentile", precision=1),
        PV("LOOP:EXEC:P50", "double", "us", "tick execution time, median", precision=1),
        PV("LOOP:EXEC:P99", "double", "us", "tick execution time, 99th percentile", precision=1),
    ]
    for i in range(1, 5):
        for b in BANDS_HZ:
            out.append(PV(f"PLATE:Y{i}:RMS:{_band(b)}", "double", "m/s^2",
                          f"plate acceleration y{i} rms over {b[0]:g}-{b[1]:g} Hz (last seconds)", precision=6))
    for i in range(1, 5):
        out.append(PV(f"FORCE:U{i}", "double", "N", f"actuator force u{i}, newest tick"))
        out.append(PV(f"FORCE:U{i}:RMS", "double", "N", f"actuator force u{i} rms (last seconds)"))
    lo, hi = ISOLATION_BAND_HZ
    for side in SIDES:
        s = side.upper()
        out += [PV(f"ISO:{s}:T:{_band(ISOLATION_BAND_HZ)}", "double", "dB",
                   f"{side} transmissibility floor->plate, mean over {lo:g}-{hi:g} Hz (log f)", precision=2),
                PV(f"ISO:{s}:PEAK", "double", "dB", f"{side} transmissibility peak 1-200 Hz", precision=2),
                PV(f"ISO:{s}:PEAK_HZ", "double", "Hz", f"frequency of the {side} peak", precision=2),
                PV(f"ISO:{s}:COH", "double", "", f"{side} mean coherence {lo:g}-{hi:g} Hz", precision=3),
                PV(f"ISO:{s}:AVG", "long", "", f"averages behind the {side} estimate")]
    out += [
        PV("EXC:ACTIVE", "long", "", "1 while an excitation runs"),
        PV("EXC:KIND", "string", "", "excitation of EXC:START: random, multisine or sweep", "param", "random"),
        PV("EXC:CHANNELS", "string", "", "actuators of EXC:START, e.g. 1,2,3,4", "param", "1,2,3,4"),
        PV("EXC:LEVEL", "double", "N", "level of EXC:START", "param", 1.0),
        PV("EXC:F_LO", "double", "Hz", "lower band edge of EXC:START (0: the default)", "param", 0.0),
        PV("EXC:F_HI", "double", "Hz", "upper band edge of EXC:START (0: the default)", "param", 0.0),
        PV("EXC:DURATION", "double", "s", "duration of EXC:START (0: until EXC:STOP, with EXC:IDENTIFY 0)",
           "param", 30.0),
        PV("EXC:IDENTIFY", "long", "", "1: EXC:START is refused unless it can identify the 4 x 4 FRF", "param", 1),
        PV("EXC:START", "long", "", "put 1: start the excitation the EXC:* parameters describe", "excitation", 0),
        PV("EXC:STOP", "long", "", "put 1: stop the excitation", "excitation", 0),
        PV("CMD:MSG", "text", "", "outcome of the last put (accepted, or why it was refused)"),
    ]
    return tuple(out)


#: Every PV (suffixes after the prefix); docs/runtime.md lists them.
PVS = _pvs()


class _Access:
    """Mixin: access rights and a put hook on caproto's channel classes."""

    writable = False
    hook: Callable[[Any], Awaitable[Any]] | None = None

    def check_access(self, hostname: str, username: str) -> AccessRights:
        return AccessRights.READ | AccessRights.WRITE if self.writable else AccessRights.READ

    async def verify_value(self, value: Any) -> Any:
        if self.hook is None:
            return value
        return await self.hook(value)


class _Double(_Access, ChannelDouble):
    pass


class _Long(_Access, ChannelInteger):
    pass


class _String(_Access, ChannelString):
    pass


class _Text(_Access, ChannelChar):
    pass


def _channel(spec: PV) -> Any:
    if spec.kind == "double":
        return _Double(value=float("nan") if spec.value is None else spec.value, units=spec.units,
                       precision=spec.precision)
    if spec.kind == "long":
        return _Long(value=int(spec.value or 0), units=spec.units)
    if spec.kind == "string":
        return _String(value=spec.value or "")
    return _Text(value="", max_length=TEXT_CHARS, report_as_string=False)


def _channels(text: str) -> list[Any]:
    """``"1,2,3,4"`` -> [1, 2, 3, 4]; a token that is not an integer is kept as text, for the
    protocol's parser to refuse with its own message."""
    out: list[Any] = []
    for tok in text.replace(",", " ").split():
        try:
            out.append(int(tok))
        except ValueError:
            out.append(tok)
    return out


class Ioc:
    """The PV database and what keeps it current.

    Parameters
    ----------
    socket_path : str
        The daemon's control socket.
    tap : TapSpec
        The loop's tick ring.
    prefix : str
        PV prefix.
    control : bool
        Accept puts (``--epics-control``).
    """

    def __init__(self, socket_path: str, tap: TapSpec, prefix: str, control: bool) -> None:
        self.socket_path = socket_path
        self.prefix = prefix
        self.control = control
        self.reader = TapReader(tap)
        self.tracker = SignalTracker(tap.rate_hz, has_base=self.reader.has_base)
        self.ch: dict[str, Any] = {}
        for spec in PVS:
            chan = _channel(spec)
            chan.writable = control and spec.write is not None
            if chan.writable and spec.write != "param":
                chan.hook = self._hook(spec)
            self.ch[spec.suffix] = chan
        self.pvdb = {prefix + suffix: chan for suffix, chan in self.ch.items()}
        self._generation = 0  # +1 per accepted put: a status read across it is not applied
        self._status_pvs = [s.suffix for s in PVS if s.write in (None, "mode") and not s.suffix.startswith(
            ("PLATE:", "FORCE:", "ISO:", "CMD:"))]

    # -- puts --------------------------------------------------------------------------
    def _hook(self, spec: PV) -> Callable[[Any], Awaitable[Any]]:
        async def hook(value: Any) -> Any:
            chan = self.ch[spec.suffix]
            if spec.suffix == "MODE":
                request: dict[str, Any] = {"cmd": "mode", "mode": value}
            else:
                if int(value) == 0:
                    return 0  # the idle value: nothing to do
                if spec.suffix == "FAULT:RESET":
                    request = {"cmd": "fault-reset"}
                elif spec.suffix == "EXC:STOP":
                    request = {"cmd": "excitation", "action": "stop"}
                else:
                    request = self._excitation_request()
            req = await self.command(spec.suffix, request)
            await chan.alarm.write(status=AlarmStatus.NO_ALARM, severity=AlarmSeverity.NO_ALARM)
            return req.args["mode"] if spec.suffix == "MODE" else 0
        return hook

    def _excitation_request(self) -> dict[str, Any]:
        v = {k: self.ch[f"EXC:{k}"].value for k in ("KIND", "CHANNELS", "LEVEL", "F_LO", "F_HI", "DURATION",
                                                    "IDENTIFY")}
        req: dict[str, Any] = {"cmd": "excitation", "action": "start", "kind": v["KIND"],
                               "channels": _channels(str(v["CHANNELS"])), "level_N": float(v["LEVEL"]),
                               "identify": bool(v["IDENTIFY"])}
        for key, name in (("F_LO", "f_lo_hz"), ("F_HI", "f_hi_hz"), ("DURATION", "duration_s")):
            if float(v[key]) != 0.0:
                req[name] = float(v[key])
        return req

    async def command(self, pv: str, request: dict[str, Any]) -> Any:
        """Validate ``request`` as the control socket does and send it.

        Raises
        ------
        WriteRefused
            When the protocol's parser or the daemon refuses it; nothing was changed.
        """
        line = encode(request).strip()
        try:
            req = parse_request(line)
            if req.cmd not in EPICS_COMMANDS:  # pragma: no cover - the PVs build only these
                raise ProtocolError(f"command {req.cmd!r} is not offered over EPICS")
        except ProtocolError as exc:
            await self._refuse(pv, str(exc))
        loop = asyncio.get_running_loop()
        try:
            reply = await loop.run_in_executor(None, control_request, self.socket_path, line, COMMAND_TIMEOUT_S)
        except (OSError, ValueError, DaemonError) as exc:
            await self._refuse(pv, f"control socket {self.socket_path}: {exc}")
        if not reply.get("ok"):
            await self._refuse(pv, str(reply.get("error")))
        self._generation += 1
        await self._set("CMD:MSG", f"{pv}: accepted: {line.decode()}")
        log.info("EPICS put %s%s accepted: %s", self.prefix, pv, line.decode())
        return req

    async def _refuse(self, pv: str, why: str) -> NoReturn:
        await self._set("CMD:MSG", f"{pv}: refused: {why}")
        log.warning("EPICS put %s%s refused: %s", self.prefix, pv, why)
        raise WriteRefused(why)

    # -- updates -----------------------------------------------------------------------
    async def _set(self, suffix: str, value: Any, alarm: tuple[AlarmStatus, AlarmSeverity] | None = None) -> None:
        """Serve ``value`` (only a change is posted to monitors); NaN gets INVALID/UDF."""
        chan = self.ch[suffix]
        if isinstance(value, float) and not math.isfinite(value):
            alarm = alarm or (AlarmStatus.UDF, AlarmSeverity.INVALID_ALARM)
        if isinstance(chan, _Text):
            value = str(value)[:TEXT_CHARS - 1]
        status, severity = alarm or (AlarmStatus.NO_ALARM, AlarmSeverity.NO_ALARM)
        same = chan.value == value or (isinstance(value, float) and math.isnan(value) and math.isnan(chan.value))
        if same and chan.alarm.status == status and chan.alarm.severity == severity:
            return
        await chan.write(value, verify_value=False, status=status, severity=severity)

    async def apply_status(self, st: dict[str, Any]) -> None:
        """A status reply onto the status PVs."""
        t = st.get("timing") or {}
        fault = st.get("fault")
        pay = st.get("payload") or {}

        def num(v: Any) -> float:
            return float("nan") if v is None else float(v)

        await self._set("UP", 1)
        mode = self.ch["MODE"]
        # A refused put's WRITE alarm stays on MODE until the next accepted put.
        await self._set("MODE", str(st.get("mode")),
                        (mode.alarm.status, mode.alarm.severity) if mode.alarm.status == AlarmStatus.WRITE else None)
        await self._set("PAYLOAD", str(pay.get("payload")))
        await self._set("FAULT", 1 if fault else 0, (AlarmStatus.STATE, AlarmSeverity.MAJOR_ALARM) if fault else None)
        await self._set("FAULT:CODE", str(fault["code"]) if fault else "")
        await self._set("FAULT:MSG", str(fault["message"]) if fault else "")
        await self._set("LOOP:TICK", float(st.get("tick") or 0))
        await self._set("LOOP:RATE", num(st.get("rate_hz")))
        await self._set("LOOP:OVERRUNS", int(t.get("overruns") or 0))
        for key, name in (("LATE:P50", "lateness_p50_us"), ("LATE:P99", "lateness_p99_us"),
                          ("EXEC:P50", "exec_p50_us"), ("EXEC:P99", "exec_p99_us")):
            await self._set(f"LOOP:{key}", num(t.get(name)))
        await self._set("EXC:ACTIVE", 1 if st.get("excitation") else 0)

    async def stale(self) -> None:
        """The daemon does not answer: UP 0, the status PVs keep their values under INVALID/COMM."""
        await self._set("UP", 0, (AlarmStatus.COMM, AlarmSeverity.MAJOR_ALARM))
        for suffix in self._status_pvs:
            if suffix != "UP":
                chan = self.ch[suffix]
                await self._set(suffix, chan.value, (AlarmStatus.COMM, AlarmSeverity.INVALID_ALARM))

    async def apply_signals(self, sig: Signals) -> None:
        """The physical signals onto their PVs."""
        for b, values in sig.plate_rms_m_per_s2.items():
            for i, v in enumerate(values):
                await self._set(f"PLATE:Y{i + 1}:RMS:{_band(b)}", v)
        for i in range(4):
            await self._set(f"FORCE:U{i + 1}", sig.forces_N[i])
            await self._set(f"FORCE:U{i + 1}:RMS", sig.force_rms_N[i])
        for side in SIDES:
            iso = sig.isolation.get(side)
            if iso is None:
                continue
            s = side.upper()
            await self._set(f"ISO:{s}:T:{_band(ISOLATION_BAND_HZ)}", iso.band_db)
            await self._set(f"ISO:{s}:PEAK", iso.peak_db)
            await self._set(f"ISO:{s}:PEAK_HZ", iso.peak_hz)
            await self._set(f"ISO:{s}:COH", iso.coherence)
            await self._set(f"ISO:{s}:AVG", iso.segments)

    # -- sources -----------------------------------------------------------------------
    async def poll_status(self) -> None:
        loop = asyncio.get_running_loop()
        link = StatusLink(self.socket_path)
        while True:
            generation = self._generation
            try:
                reply = await loop.run_in_executor(None, link.status)
            except (OSError, ValueError, DaemonError):
                await self.stale()
            else:
                if reply.get("ok") and generation == self._generation:  # not a status from before a put
                    self.tracker.on_status(reply["status"])
                    await self.apply_status(reply["status"])
            await asyncio.sleep(STATUS_PERIOD_S)

    async def pump(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            await asyncio.sleep(SIGNALS_PERIOD_S)
            self.tracker.feed(self.reader.read(max_rows=self.tracker.capacity_rows))
            sig = await loop.run_in_executor(None, self.tracker.signals)  # Welch off the CA server's loop
            await self.apply_signals(sig)


class _QuietRefusals(logging.Filter):
    """caproto logs a put that raised with its traceback; a refusal is logged once, as a
    warning, by :meth:`Ioc._refuse`."""

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        return not isinstance(exc, WriteRefused)


async def serve(socket_path: str, tap: TapSpec, prefix: str, control: bool, report: Callable[[dict], Any],
                parent_pid: int) -> None:
    """Serve until the parent daemon goes away; ``report(dict)`` once: the port or an error."""
    for handler in logging.getLogger().handlers:
        handler.addFilter(_QuietRefusals())
    ioc = Ioc(socket_path, tap, prefix, control)
    started = asyncio.Event()
    try:
        ctx = Context(ioc.pvdb)
    except Exception as exc:  # a bad EPICS_CAS_* variable
        report({"error": f"{type(exc).__name__}: {exc}"})
        return

    async def on_start(_async_lib: Any) -> None:
        started.set()

    server = asyncio.create_task(ctx.run(startup_hook=on_start))
    waiter = asyncio.create_task(started.wait())
    await asyncio.wait({server, waiter}, return_when=asyncio.FIRST_COMPLETED)
    if not started.is_set():
        waiter.cancel()
        why = server.exception()
        report({"error": f"cannot serve Channel Access on {' '.join(ctx.interfaces)} (EPICS_CAS_INTF_ADDR_LIST), "
                          f"port {ctx.ca_server_port} (EPICS_CA_SERVER_PORT): {type(why).__name__}: {why}"})
        return
    report({"prefix": prefix, "port": ctx.port, "interfaces": list(ctx.interfaces), "pvs": len(ioc.pvdb)})
    await while_parent_lives([server, asyncio.create_task(ioc.poll_status()), asyncio.create_task(ioc.pump())],
                             parent_pid)
