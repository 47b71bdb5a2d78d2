"""A typed Python client of a running avis daemon: ``avis.Client``.

    import avis

    with avis.Client() as table:                      # the default socket, as `avis ctl` finds it
        st = table.status()                           # avis.client.Status (frozen dataclass)
        print(st.mode, st.payload, st.timing.lateness_p99_us, st.fault)
        table.set_mode("loop_shaping")
        table.start_excitation("random", channels=(1, 2, 3, 4), level_N=0.5, f_hi_hz=200)
        for msg in table.subscribe(("traces",), limit=10):   # needs `avis run --web`
            print(msg.data["t"][-1], msg.data["y"][0][-1])

It speaks the control socket's protocol (one JSON object per line, see
avis/runtime/service/protocol.py) and, for :meth:`Client.subscribe`, the web process's
server-sent event stream. Standard library only (and avis.errors), so ``import avis`` stays
cheap and a notebook needs nothing else. Every call blocks until the daemon replied; a refused
request raises :class:`DaemonError` with the daemon's reason.
"""
from __future__ import annotations

import json
import numbers
import os
import socket
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterable, Iterator, Mapping, Sequence

if TYPE_CHECKING:  # http.client (ssl, email) is imported by stream() alone: `avis ctl` starts without it
    import http.client

from avis.errors import AvisError
from avis.request_rules import excitation_start_args

#: Where the systemd unit's daemon listens (RuntimeDirectory=avis in config/avis.service).
SYSTEM_SOCKET = Path("/run/avis/avis.sock")


class DaemonError(AvisError):
    """The daemon refused a request or cannot be reached; the message says why."""


def _plain(v: Any) -> Any:
    """numpy's numbers as the JSON numbers they are (an int stays an int, so the rules can
    still refuse a float where a whole number is needed); anything else unchanged."""
    if isinstance(v, bool):
        return v
    if isinstance(v, numbers.Integral):
        return int(v)
    if isinstance(v, numbers.Real):
        return float(v)
    return v


def default_socket_path() -> Path:
    """The control socket: the one rule the daemon (where it listens) and every client (where it
    looks) share.

    In order: ``$AVIS_SOCKET``; ``$RUNTIME_DIRECTORY/avis.sock`` (systemd sets the variable
    from the unit's ``RuntimeDirectory=avis``, so the system service's daemon listens at
    ``/run/avis/avis.sock``); the system service's :data:`SYSTEM_SOCKET` when it exists (a
    client on the same machine finds that daemon; a second daemon started by hand finds the
    socket taken and says so instead of fighting it for the hardware);
    ``$XDG_RUNTIME_DIR/avis.sock``; ``/tmp/avis-UID.sock``.

    Returns
    -------
    Path
        The socket's path (it need not exist).
    """
    if os.environ.get("AVIS_SOCKET"):
        return Path(os.environ["AVIS_SOCKET"])
    if os.environ.get("RUNTIME_DIRECTORY"):
        return Path(os.environ["RUNTIME_DIRECTORY"].split(":")[0]) / "avis.sock"
    if SYSTEM_SOCKET.exists():
        return SYSTEM_SOCKET
    if os.environ.get("XDG_RUNTIME_DIR"):
        return Path(os.environ["XDG_RUNTIME_DIR"]) / "avis.sock"
    return Path(f"/tmp/avis-{os.getuid()}.sock")


@dataclass(frozen=True)
class Fault:
    """A latched supervisor fault: ``code``, ``message``, the ``tick`` and time ``t_s`` [s after start]."""

    code: str
    message: str
    tick: int
    t_s: float
    channel: int | None = None


@dataclass(frozen=True)
class Timing:
    """Loop timing [us] over the status window, counters since start (None: not measured yet)."""

    lateness_p50_us: float | None
    lateness_p99_us: float | None
    max_lateness_us: float | None
    exec_p50_us: float | None
    exec_p99_us: float | None
    overruns: int
    skipped_slots: int


@dataclass(frozen=True)
class Event:
    """One entry of the loop's event log."""

    n: int
    tick: int
    t_s: float
    kind: str
    message: str


@dataclass(frozen=True)
class Status:
    """What the daemon reports (``avis ctl status``), typed. ``raw`` holds the full reply."""

    tick: int
    loop_time_s: float
    mode: str
    payload: str
    config: str | None
    rate_hz: float
    modes: tuple[str, ...]
    fault: Fault | None
    forces_N: tuple[float, ...]
    timing: Timing
    excitation: Mapping[str, Any] | None
    recording: Mapping[str, Any] | None
    events: tuple[Event, ...]
    uptime_s: float
    web_url: str | None
    raw: Mapping[str, Any] = field(repr=False, compare=False, default_factory=dict)

    @classmethod
    def from_dict(cls, st: Mapping[str, Any]) -> "Status":
        t = st.get("timing") or {}
        pay = st.get("payload") or {}
        f = st.get("fault")
        web = st.get("web") or {}
        return cls(
            tick=int(st["tick"]), loop_time_s=float(st["loop_time_s"]), mode=str(st["mode"]),
            payload=str(pay.get("payload")), config=pay.get("config"), rate_hz=float(st["rate_hz"]),
            modes=tuple(pay.get("modes") or ()),
            fault=None if not f else Fault(f["code"], f["message"], int(f["tick"]), float(f["t_s"]), f.get("channel")),
            forces_N=tuple(float(x) for x in st.get("forces_N") or ()),
            timing=Timing(t.get("lateness_p50_us"), t.get("lateness_p99_us"), t.get("max_lateness_us"),
                          t.get("exec_p50_us"), t.get("exec_p99_us"), int(t.get("overruns") or 0),
                          int(t.get("skipped_slots") or 0)),
            excitation=st.get("excitation"), recording=st.get("recording"),
            events=tuple(Event(int(e["n"]), int(e["tick"]), float(e["t_s"]), str(e["kind"]), str(e["message"]))
                         for e in st.get("events") or ()),
            uptime_s=float(st.get("uptime_s") or 0.0), web_url=(web.get("urls") or {}).get("web"), raw=dict(st))


@dataclass(frozen=True)
class StreamMessage:
    """One server-sent event of the live stream: ``event`` (status, traces, spectra,
    transmissibility, model) and its decoded ``data``."""

    event: str
    data: Any


def parse_sse(lines: Iterable[bytes | str]) -> Iterator[tuple[str, str]]:
    """``(event, data)`` of each server-sent event in ``lines`` (the text/event-stream format:
    ``event:`` and ``data:`` fields, a blank line ends an event, ``:`` lines are comments;
    several ``data:`` lines join with newlines; an event without data is not dispatched)."""
    event, data = "message", []
    for raw in lines:
        line = (raw.decode("utf-8") if isinstance(raw, bytes) else raw).rstrip("\r\n")
        if line.startswith(":"):
            continue
        if line:
            key, _, value = line.partition(":")
            value = value[1:] if value.startswith(" ") else value
            if key == "event":
                event = value
            elif key == "data":
                data.append(value)
            continue
        if data:
            yield event, "\n".join(data)
        event, data = "message", []


def _unix_http_connection(path: str, timeout: float) -> "http.client.HTTPConnection":
    """An HTTP connection over the Unix socket ``path`` (the web view's ``unix:PATH`` address)."""
    import http.client

    class _UnixHTTPConnection(http.client.HTTPConnection):
        def connect(self) -> None:
            self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            self.sock.settimeout(self.timeout)
            self.sock.connect(path)

    return _UnixHTTPConnection("localhost", timeout=timeout)


class Client:
    """A connection to the daemon's control socket.

    Parameters
    ----------
    socket_path : str or Path, optional
        Default: :func:`default_socket_path`.
    timeout_s : float
        Longest wait for one reply [s] (a payload swap designs for a few seconds).

    Raises
    ------
    DaemonError
        When the socket cannot be reached.
    """

    def __init__(self, socket_path: str | Path | None = None, timeout_s: float = 60.0) -> None:
        self.socket_path = Path(socket_path) if socket_path is not None else default_socket_path()
        self.timeout_s = timeout_s
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._sock.settimeout(timeout_s)
        try:
            self._sock.connect(str(self.socket_path))
        except OSError as exc:
            self._sock.close()
            raise DaemonError(f"cannot reach the daemon at {self.socket_path}: {exc}") from None
        self._file = self._sock.makefile("rwb")
        self._id = 0

    # -- protocol ------------------------------------------------------------------------
    def send_line(self, line: bytes) -> dict[str, Any]:
        """Send one raw request line as the daemon receives it; its whole reply, refused or not.

        Parameters
        ----------
        line : bytes
            One JSON object (a newline is added when missing); what `avis ctl raw` and the
            hardening tests send, malformed on purpose or not.

        Returns
        -------
        dict
            The reply as the daemon sent it (``ok``, ``error`` when refused, ``id``).

        Raises
        ------
        DaemonError
            When the connection fails, the daemon closes it, or the reply is not JSON.
        """
        try:
            self._file.write(line if line.endswith(b"\n") else line + b"\n")
            self._file.flush()
            reply_line = self._file.readline()
        except OSError as exc:
            raise DaemonError(f"connection to {self.socket_path} failed: {exc}") from None
        if not reply_line:
            raise DaemonError(f"the daemon at {self.socket_path} closed the connection")
        try:
            reply = json.loads(reply_line)
        except ValueError:
            raise DaemonError(f"the daemon at {self.socket_path} replied with something that is not JSON: "
                              f"{reply_line[:80]!r}") from None
        if not isinstance(reply, dict):
            raise DaemonError(f"the daemon at {self.socket_path} replied with a JSON {type(reply).__name__}, "
                              "not an object")
        return reply

    def call(self, cmd: str, **args: Any) -> dict[str, Any]:
        """Send one request; the daemon's whole reply (``ok`` and ``error`` included), never raising on a refusal.

        Parameters
        ----------
        cmd : str
            The command (``status``, ``mode``, ``payload``, ...: avis/runtime/service/protocol.py).
        **args
            Its arguments, as the protocol names them (units in the names).

        Returns
        -------
        dict
            The reply; ``reply["ok"]`` says whether the daemon did it.
        """
        self._id += 1
        return self.send_line(json.dumps({"cmd": cmd, **args, "id": self._id}).encode())

    def request(self, cmd: str, **args: Any) -> dict[str, Any]:
        """Send one request; the reply without ``ok`` and ``id``.

        Parameters
        ----------
        cmd : str
            The command.
        **args
            Its arguments.

        Returns
        -------
        dict
            What the daemon answered.

        Raises
        ------
        DaemonError
            When the daemon refused (its reason in the message) or cannot be reached.
        """
        reply = self.call(cmd, **args)
        if not reply.get("ok"):
            raise DaemonError(f"{cmd}: {reply.get('error')}")
        return {k: v for k, v in reply.items() if k not in ("ok", "id")}

    def status(self) -> Status:
        """The daemon's status snapshot (``avis ctl status``), typed; raises DaemonError if refused."""
        return Status.from_dict(self.request("status")["status"])

    def set_mode(self, mode: str) -> dict[str, Any]:
        """Switch mode at a tick boundary (the modes below; the daemon lists them when refusing).

        Parameters
        ----------
        mode : str
            A mode the daemon knows (avis/runtime/service/protocol.py): ``passive``,
            ``loop_shaping``, ``pole_placement``, ``lqg`` (alias ``observer``), each active one
            also with ``+ff`` (floor feedforward), and ``loop_shaping+fxlms``.

        Returns
        -------
        dict
            The reply without ``ok`` and ``id``: the mode now running and whether it changed.

        Raises
        ------
        DaemonError
            When the daemon refuses (unknown mode, latched fault, shutting down) or is gone.
        """
        return self.request("mode", mode=mode)

    def swap_payload(self, path: str | Path) -> dict[str, Any]:
        """Load, design, check and swap to a payload file (bumpless); nothing changes on failure.

        Parameters
        ----------
        path : str or Path
            The payload YAML; sent resolved to an absolute path, since the daemon's working
            directory is not the caller's.

        Returns
        -------
        dict
            The reply without ``ok`` and ``id``: the new payload's name, the previous one, the
            mode it runs in and the modes its designs could not provide.

        Raises
        ------
        DaemonError
            When the file is refused (invalid, a design or check fails) or the daemon is gone.
        """
        return self.request("payload", path=str(Path(path).resolve()))

    def reload(self) -> dict[str, Any]:
        """Load the current payload file again, as SIGHUP does; the reply as :meth:`swap_payload`."""
        return self.request("reload")

    def fault_reset(self) -> dict[str, Any]:
        """Clear a latched fault (once its cause is repaired); raises DaemonError if refused."""
        return self.request("fault-reset")

    def start_recording(self, directory: str | Path | None = None) -> dict[str, Any]:
        """Start recording the loop's signals.

        Parameters
        ----------
        directory : str, Path or None
            Where to write (sent resolved to an absolute path); None: the daemon's
            record directory (``avis run --record DIR``), else ``avis-recordings`` in its working
            directory.

        Returns
        -------
        dict
            The reply without ``ok`` and ``id``: the directory and the file prefix recorded to.

        Raises
        ------
        DaemonError
            When the daemon cannot record there or is gone.
        """
        args = {} if directory is None else {"dir": str(Path(directory).resolve())}
        return self.request("recording", action="start", **args)

    def stop_recording(self) -> dict[str, Any]:
        """Stop recording; the reply names the files and counts the rows written and dropped."""
        return self.request("recording", action="stop")

    def start_excitation(self, kind: str = "random", channels: Sequence[int] = (1, 2, 3, 4), level_N: float = 1.0,
                         f_lo_hz: float | None = None, f_hi_hz: float | None = None, duration_s: float | None = None,
                         period_s: float | None = None, seed: int | None = None,
                         identify: bool = True, saturate: bool = False) -> dict[str, Any]:
        """Inject excitation on the actuators (random, multisine or sweep; recorded as e1..e4).

        ``identify`` (default): the daemon refuses an excitation that cannot identify the 4 x 4
        FRF and says why; pass False for a test signal on some channels (a fault injection, a
        check of one actuator).

        Parameters
        ----------
        kind : str
            ``random`` (band-limited noise), ``multisine`` or ``sweep`` (logarithmic sine
            sweep), as avis/runtime/excitation.py builds them.
        channels : sequence of int
            Actuators 1..4 to drive, each at most once.
        level_N : float
            RMS per channel for ``random`` and ``multisine``, amplitude for ``sweep`` [N].
        f_lo_hz, f_hi_hz : float or None
            Band edges [Hz]; None: the daemon's defaults (2 and 200 Hz). f_hi_hz must lie
            below the loop's Nyquist frequency.
        duration_s : float or None
            Stop by itself after this long [s]; None: a block kind with ``identify`` plays its
            four Hadamard blocks once, otherwise it runs until :meth:`stop_excitation`.
        period_s : float or None
            Period of the multisine or sweep (line spacing 1 / period_s), or the length of
            the random realisation when open-ended [s]; None: the daemon's default (4 s).
        seed : int or None
            Seed of the random amplitudes and phases; None: the daemon's default (0).
        identify : bool
            Whether the daemon must refuse an excitation that cannot identify the 4 x 4 FRF.
        saturate : bool
            Play it even when its peak exceeds the payload's force limit (a deliberate fault
            injection); by default the daemon refuses it with the level that fits.

        Returns
        -------
        dict
            The reply without ``ok`` and ``id``: the excitation as the daemon will play it
            and the mode it runs on top of.

        Raises
        ------
        RequestError
            Before anything is sent, for an argument the daemon's rules refuse (the same rules
            and message: avis.request_rules).
        DaemonError
            When the daemon refuses the excitation (and says why: e.g. a peak over the force
            limit, an excitation that cannot identify) or is gone.
        """
        args: dict[str, Any] = {"kind": kind, "channels": [_plain(c) for c in channels], "level_N": _plain(level_N),
                                "identify": identify}
        for key, val in (("f_lo_hz", f_lo_hz), ("f_hi_hz", f_hi_hz), ("duration_s", duration_s),
                         ("period_s", period_s), ("seed", seed)):
            if val is not None:
                args[key] = _plain(val)
        if saturate:
            args["saturate"] = True
        excitation_start_args(dict(args))  # the daemon's own rules, here first
        return self.request("excitation", action="start", **args)

    def stop_excitation(self) -> dict[str, Any]:
        """Fade the excitation out; the reply says whether one was running."""
        return self.request("excitation", action="stop")

    # -- live stream ---------------------------------------------------------------------
    def subscribe(self, events: Sequence[str] | None = ("traces",), url: str | None = None,
                  limit: int | None = None) -> Iterator[StreamMessage]:
        """The web process's decimated live stream (``avis run --web``), message by message.

        Parameters
        ----------
        events : sequence of str or None
            Which events to yield (None: all): ``traces`` (decimated y, u), ``spectra``,
            ``transmissibility``, ``status``, ``model``.
        url : str, optional
            The page's address (``http://HOST:PORT/`` or ``unix:PATH``); default: from the status.
        limit : int, optional
            Stop after this many messages.
        """
        if url is None:
            url = self.status().web_url
            if url is None:
                raise DaemonError("the daemon serves no live stream: start it with --web")
        import http.client
        from urllib.parse import urlsplit

        if url.startswith("unix:"):
            conn: http.client.HTTPConnection = _unix_http_connection(url[5:], self.timeout_s)
            path = "/api/stream"
        else:
            u = urlsplit(url)
            conn = http.client.HTTPConnection(u.hostname or "localhost", u.port or 80, timeout=self.timeout_s)
            path = (u.path.rstrip("/") or "") + "/api/stream"
        try:
            conn.request("GET", path, headers={"Accept": "text/event-stream"})
            resp = conn.getresponse()
            if resp.status != 200:
                raise DaemonError(f"stream {url}: HTTP {resp.status}")
            n = 0
            for event, data in parse_sse(resp):
                if events is None or event in events:
                    yield StreamMessage(event, json.loads(data))
                    n += 1
                    if limit is not None and n >= limit:
                        return
        except OSError as exc:
            raise DaemonError(f"stream {url}: {exc}") from None
        finally:
            conn.close()

    # -- lifecycle -----------------------------------------------------------------------
    def close(self) -> None:
        """Close the connection (the daemon keeps running)."""
        try:
            self._file.close()
        finally:
            self._sock.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
