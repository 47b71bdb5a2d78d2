"""What the CAN and serial drivers share: a link that can fail and be reopened, the lockstep
trigger, the sample clock and the heartbeat schedule.

A link (a python-can bus, a serial port) that fails while active is closed at once and the
failure raised as :class:`DriverOperationError`; later reads reopen it, at most every
``reconnect_interval_s`` (waiting like a timed-out read in between, so a loop polling a dead
link does not spin). Writes never reopen: only a read does, so the resynchronisation request
sent on reopening and a command set never both ask a lockstep node for a sample.

The resync request (heartbeat with its resync bit) is sent on activation, on reopening and
whenever ``read()`` comes without a ``write()`` since the previous read: a lockstep emulator
answers each command set with one sample and would otherwise wait for ever; free-running
hardware ignores the bit.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from avis.drivers.base import (N_CHANNELS, ActuatorCommand, Driver, DriverInitializationError, DriverOperationError,
                   DriverTimeoutError, LinkFault, SensorFrame)


@dataclass
class LinkStats:
    """Counters of what a link layer saw since activation (for status reports)."""

    samples: int = 0
    frames_rx: int = 0
    frames_tx: int = 0
    stale: int = 0
    reordered: int = 0
    missing_samples: int = 0
    timeouts: int = 0
    late_frames: int = 0  # samples of ticks already given up on (read timed out), dropped on arrival
    reconnects: int = 0
    amplifier_state: int = -1  # last amplifier state reported, -1 before the first


def check_link_settings(settings: Any) -> None:
    """The timing options every link driver has must be positive (raises ValueError)."""
    for name in ("read_timeout_s", "heartbeat_hz", "reconnect_interval_s"):
        if not getattr(settings, name) > 0:
            raise ValueError(f"option {name!r} must be > 0, got {getattr(settings, name)}")


class LinkDriver(Driver):
    """Base of drivers that talk to hardware over a link that can go away.

    Subclasses set ``settings`` (with ``read_timeout_s``, ``reconnect_interval_s``,
    ``heartbeat_hz``, ``floor_sensors``) and ``stats`` (with ``reconnects``) and implement
    ``_open_link() -> handle`` (raising DriverInitializationError), ``_close_link(handle)``,
    ``_send_resync()``, ``_send_stop()`` and ``_reset_link_state()``. Activation starts a new
    session: fresh ``stats`` and the tick, sample and transmit counters (``_tick``, ``_seq``,
    ``_tx_seq``, ``_hb_seq``) at zero.
    """

    settings: Any
    stats: Any
    _frame: SensorFrame  # the frame read() fills in place, made by each link driver
    _expected: int | None  # sample counter being assembled; None = resynchronise
    _lost_run: int = 0  # ticks given up on (read timed out) since the last accepted sample
    _late_only_reads: int = 0  # reads in a row that saw only late samples
    #: Modulus of the sample counter on the link (the serial SEQ is 16 bits).
    counter_modulo: int = 1 << 16

    def __init__(self, cfg: Any, rate_hz: float | None) -> None:
        super().__init__()
        if rate_hz is None:
            rate_hz = float(cfg.section("runtime")["rate_hz"]) if cfg is not None else 1000.0
        if not rate_hz > 0:
            raise DriverInitializationError(f"{self.name}: rate_hz must be > 0, got {rate_hz}")
        self.rate_hz = float(rate_hz)
        self._link: Any = None
        self._next_reconnect = 0.0
        self._trigger_pending = False
        self.last_faults = LinkFault.NONE
        self._hb_every = max(1, int(round(self.rate_hz / self.settings.heartbeat_hz)))

    @property
    def has_base_sensors(self) -> bool:
        return bool(self.settings.floor_sensors)

    @property
    def where(self) -> str:  # pragma: no cover - overridden
        return self.name

    def link_status(self) -> dict[str, Any]:
        """Link counters and the last faults, for the daemon's status (JSON-ready)."""
        return {"link": self.where, "up": self._link is not None, "last_faults": str(self.last_faults),
                **asdict(self.stats)}

    # hooks -----------------------------------------------------------------------------------
    def _open_link(self) -> Any:  # pragma: no cover - abstract
        raise NotImplementedError

    def _close_link(self, link: Any) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _send_resync(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _send_stop(self) -> None:  # pragma: no cover - abstract
        """Command zero force with the amplifiers disabled (deactivation's last words)."""
        raise NotImplementedError

    def _reset_link_state(self) -> None:
        """Forget counters / partial frames after (re)opening."""

    def _is_late(self, counter: int) -> bool:
        """Whether ``counter`` is the sample of a tick already given up on (see :meth:`_lost_sample`)."""
        if self._expected is None or not self._lost_run:
            return False
        behind = (self._expected - counter) % self.counter_modulo
        # Within half the counter's range only: beyond it "behind" and "ahead" are one residue.
        return 0 < behind <= min(self._lost_run, self.counter_modulo // 2 - 1)

    # lifecycle -------------------------------------------------------------------------------
    def _configure(self) -> None:
        self._link = self._open_link()

    def _activate(self) -> None:
        self.stats = type(self.stats)()
        self._tick = self._seq = self._tx_seq = self._hb_seq = 0
        self._next_reconnect = 0.0
        self._reset_link_state()
        self._send_resync()
        self._trigger_pending = True  # the resync asks for sample 0

    def _deactivate(self) -> None:
        # Leave the amplifiers at zero and disabled before letting go of the link.
        if self._link is not None:
            try:
                self._send_stop()
            except DriverOperationError:
                pass

    def _close(self) -> None:
        if self._link is not None:
            link, self._link = self._link, None
            self._close_link(link)

    # link ------------------------------------------------------------------------------------
    def _link_lost(self, exc: BaseException, what: str) -> DriverOperationError:
        """Close the failed link; the error to raise."""
        self.last_faults = LinkFault.BUS_ERROR
        self._close()
        self._reset_link_state()
        self._next_reconnect = time.monotonic() + self.settings.reconnect_interval_s
        return DriverOperationError(f"{self.name}: {what} failed on {self.where}: {exc}; "
                                    f"reconnecting every {self.settings.reconnect_interval_s} s")

    def _ensure_link(self, reconnect: bool = False) -> Any:
        """The open link; with ``reconnect``, reopen a lost one when its attempt is due."""
        if self._link is not None:
            return self._link
        now = time.monotonic()
        if reconnect and now < self._next_reconnect:
            time.sleep(min(self._next_reconnect - now, self.settings.read_timeout_s))
            now = time.monotonic()
        if not reconnect or now < self._next_reconnect:
            self.last_faults = LinkFault.BUS_ERROR
            raise DriverOperationError(f"{self.name}: link {self.where} is down; read() retries every "
                                       f"{self.settings.reconnect_interval_s} s")
        try:
            self._link = self._open_link()
        except DriverInitializationError as exc:
            self._next_reconnect = now + self.settings.reconnect_interval_s
            self.last_faults = LinkFault.BUS_ERROR
            raise DriverOperationError(f"{exc} (link down, retrying)") from exc
        self.stats.reconnects += 1
        self._reset_link_state()
        self._send_resync()
        self._trigger_pending = True
        return self._link

    def _begin_read(self) -> Any:
        """Start a read: the link (reopened if due), and a resync if nothing asked for a sample."""
        link = self._ensure_link(reconnect=True)
        if not self._trigger_pending:
            self._send_resync()
        self._trigger_pending = False
        return link

    @staticmethod
    def _safe_command(command: ActuatorCommand) -> tuple[np.ndarray, bool]:
        """The forces and enable flag to send: a command with NaN or inf anywhere becomes zero
        forces, disabled (never put a non-finite number on the link)."""
        force = command.force_N
        # One sum finds NaN and inf (inf - inf is NaN too), cheaper than isfinite + all.
        if not math.isfinite(force[0] + force[1] + force[2] + force[3]):
            return np.zeros(N_CHANNELS), False
        return force, bool(command.enable)

    def _heartbeat_due(self, tick: int) -> bool:
        return tick % self._hb_every == 0

    def _took_sample(self, faults: LinkFault, jumped: int, expected_next: int) -> SensorFrame:
        """A sample was read into the preallocated frame: count it, number it, expect the next.

        Parameters
        ----------
        faults : LinkFault
            What the link noticed while assembling it.
        jumped : int
            Samples the board's counter skipped before this one [samples] (lost on the link).
        expected_next : int
            The board's counter value of the next sample (modulo :attr:`counter_modulo`).

        Returns
        -------
        SensorFrame
            The frame, ``seq`` counting this tick and the skipped ones.
        """
        self.stats.missing_samples += jumped
        self._seq += 1 + jumped
        self._expected = expected_next
        self._lost_run = self._late_only_reads = 0
        self.stats.samples += 1
        f = self._frame
        f.seq = self._seq - 1
        f.t_s = f.seq / self.rate_hz
        f.link_faults = faults
        self.last_faults = faults
        return f

    def _lost_sample(self, faults: LinkFault, what: str) -> SensorFrame:
        """No usable sample within the read timeout.

        When the link delivered something that failed its checks (``faults`` not empty) the
        supervisor must see why: the preallocated frame comes back with every channel invalid
        and the flags set. When nothing at all arrived, :class:`DriverTimeoutError` is raised.
        Either way ``seq`` counts this tick, and the sample counter expected next advances past
        it: the board owes this tick's sample (lockstep: the command before asked for it; free
        running: it was taken on time), and when it arrives late, on a loaded machine, it arrives
        before the next tick's sample. Taking it as the next tick's reading would pair every
        later reading with the force of the tick before (a one-sample shift that no counter
        shows afterwards); the driver's ``_read`` drops it as late instead (:meth:`_is_late`),
        and re-anchors on it only when two reads in a row see nothing newer (a board that never
        decoded a command is a sample behind the ticks for good).
        """
        self.stats.timeouts += 1
        if self._expected is not None:
            self._expected = (self._expected + 1) % self.counter_modulo
            self._lost_run += 1
        f = self._frame
        f.seq = self._seq
        self._seq += 1
        f.t_s = f.seq / self.rate_hz
        faults = faults | LinkFault.TIMEOUT | LinkFault.MISSING
        self.last_faults = faults
        if faults == LinkFault.TIMEOUT | LinkFault.MISSING:
            raise DriverTimeoutError(f"{self.name}: {what} within {self.settings.read_timeout_s * 1e3:.1f} ms on "
                                     f"{self.where} (sample {f.seq})")
        f.valid[:] = False
        f.accel_m_per_s2[:] = 0.0
        if f.base_accel_m_per_s2 is not None:
            f.base_accel_m_per_s2[:] = 0.0
        f.link_faults = faults
        return f
