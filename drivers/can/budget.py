"""Bus budget of a CAN layout: bits per frame with worst-case stuffing, load at a loop rate.

Counting follows ISO 11898-1 for 11-bit identifiers, counted honestly:

* **Classic CAN** frame = SOF 1 + ID 11 + RTR 1 + IDE 1 + r0 1 + DLC 4 + data 8n + CRC 15
  + CRC delimiter 1 + ACK 2 + EOF 7 + intermission 3 = 47 + 8n bits. Bit stuffing covers SOF
  through the CRC (34 + 8n bits); the worst case inserts one stuff bit per 4 bits after the
  first, floor((34 + 8n - 1) / 4), so an 8-byte frame costs 135 bit times.
* **CAN FD** (with bit-rate switch): the arbitration phase (SOF .. BRS, 17 bits, plus its
  worst-case stuff bits) and the tail (CRC delimiter, ACK 2, EOF 7, intermission 3 = 13 bits)
  run at the nominal rate; ESI, DLC, data, the dynamic stuff bits of the data phase, the stuff
  count (4) and the CRC (17 bits up to 16 data bytes, 21 above) with its fixed stuff bits (one
  per 4 bits, plus the leading one) run at the data rate.

Load is busy time over the tick period. The design rule (docs/can.md) is classic CAN < 70 %
at 1 kHz and CAN FD < 50 % at 2 kHz.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from avis.drivers.can.protocol import CanLayout

FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def classic_frame_bits(n_bytes: int, worst_case_stuffing: bool = True) -> int:
    """Bit times of one classic CAN data frame with an 11-bit identifier.

    Parameters
    ----------
    n_bytes : int
        Data bytes of the frame, 0..8.
    worst_case_stuffing : bool
        Add the most stuff bits the SOF..CRC region can need, floor((34 + 8 n - 1) / 4);
        False counts none.

    Returns
    -------
    int
        Bit times, 47 + 8 n plus the stuff bits (135 for 8 bytes, worst case).
    """
    if not 0 <= n_bytes <= 8:
        raise ValueError(f"classic CAN carries 0..8 data bytes, got {n_bytes}")
    stuffed_region = 34 + 8 * n_bytes
    stuff = (stuffed_region - 1) // 4 if worst_case_stuffing else 0
    return 47 + 8 * n_bytes + stuff


def fd_frame_time_s(n_bytes: int, nominal_bitrate: float, data_bitrate: float,
                    worst_case_stuffing: bool = True) -> float:
    """Duration [s] of one CAN FD frame with bit-rate switch and an 11-bit identifier.

    Parameters
    ----------
    n_bytes : int
        Data bytes, one of :data:`FD_LENGTHS` (0..8, 12, 16, 20, 24, 32, 48, 64).
    nominal_bitrate : float
        Arbitration-phase bit rate [bit/s], for SOF..BRS and the tail.
    data_bitrate : float
        Data-phase bit rate [bit/s], for ESI, DLC, data, stuff count and CRC.
    worst_case_stuffing : bool
        Add the most dynamic stuff bits the frame can need; False counts only the CRC's
        fixed stuff bits.

    Returns
    -------
    float
        Bus time of the frame [s].
    """
    if n_bytes not in FD_LENGTHS:
        raise ValueError(f"CAN FD carries one of {FD_LENGTHS} data bytes, got {n_bytes}")
    arbitration = 17  # SOF, ID 11, RRS, IDE, FDF, res, BRS
    data_phase_plain = 1 + 4 + 8 * n_bytes  # ESI, DLC, data
    dynamic = (arbitration + data_phase_plain - 1) // 4 if worst_case_stuffing else 0
    arb_stuff = min(dynamic, (arbitration - 1) // 4)
    crc_len = 17 if n_bytes <= 16 else 21
    fixed_stuff = 1 + (4 + crc_len) // 4
    nominal_bits = arbitration + arb_stuff + 13
    data_bits = data_phase_plain + (dynamic - arb_stuff) + 4 + crc_len + fixed_stuff
    return nominal_bits / nominal_bitrate + data_bits / data_bitrate


@dataclass(frozen=True)
class BusBudget:
    """Bus time one layout needs.

    Attributes
    ----------
    layout : str
    frames_per_tick : int
        Frames every tick (commands + sensors), heartbeat and status not included.
    tick_time_s : float
        Bus time of those frames [s], worst-case stuffing.
    periodic_time_per_s : float
        Bus time per second of heartbeat + amplifier status at ``heartbeat_hz`` [s/s].
    """

    layout: str
    frames_per_tick: int
    tick_time_s: float
    periodic_time_per_s: float

    def load(self, rate_hz: float) -> float:
        """Fraction of the bus busy at a loop rate (1.0 = saturated).

        Parameters
        ----------
        rate_hz : float
            Loop rate [Hz]: one set of :attr:`frames_per_tick` frames per tick.

        Returns
        -------
        float
            Busy time per second [-], heartbeat and status included.
        """
        return self.tick_time_s * rate_hz + self.periodic_time_per_s

    def max_rate_hz(self, load_limit: float) -> float:
        """Highest loop rate [Hz] that keeps the load at or under ``load_limit``.

        Parameters
        ----------
        load_limit : float
            Largest acceptable bus load as a fraction [-] (docs/can.md: 0.7 for classic CAN,
            0.5 for CAN FD).

        Returns
        -------
        float
            The rate [Hz]; 0 when heartbeat and status alone exceed the limit.
        """
        return max(0.0, (load_limit - self.periodic_time_per_s) / self.tick_time_s)


def budget(layout: CanLayout, nominal_bitrate: float = 1e6, data_bitrate: float = 5e6,
           heartbeat_hz: float = 100.0) -> BusBudget:
    """Worst-case bus budget of a layout.

    Parameters
    ----------
    layout : CanLayout
    nominal_bitrate : float
        Arbitration (classic: only) bit rate [bit/s].
    data_bitrate : float
        CAN FD data-phase bit rate [bit/s]; ignored for classic frames.
    heartbeat_hz : float
        Rate of AMP_HEARTBEAT and of the AMP_STATUS answer [Hz].
    """
    def frame_time(spec) -> float:
        if spec.is_fd:
            return fd_frame_time_s(spec.length, nominal_bitrate, data_bitrate)
        return classic_frame_bits(spec.length) / nominal_bitrate

    per_tick = (*layout.commands, *layout.sensors)
    tick = math.fsum(frame_time(s) for s in per_tick)
    periodic = heartbeat_hz * (frame_time(layout.heartbeat) + frame_time(layout.status))
    return BusBudget(layout.name, len(per_tick), tick, periodic)


#: The layouts docs/can.md tabulates: (label, layout name, floor sensors, data bit rate).
DOC_CASES = (
    ("classic 1 Mbit/s, accelerometers only", "classic", False, 5e6),
    ("classic 1 Mbit/s, with floor sensors", "classic", True, 5e6),
    ("CAN FD 1 / 2 Mbit/s", "fd", True, 2e6),
    ("CAN FD 1 / 4 Mbit/s", "fd", True, 4e6),
    ("CAN FD 1 / 5 Mbit/s", "fd", True, 5e6),
    ("CAN FD 1 / 8 Mbit/s", "fd", True, 8e6),
)


def budget_table() -> str:
    """The bus budget of :data:`DOC_CASES` as a markdown table (docs/can.md)."""
    from avis.drivers.can.protocol import load_layout

    rows = ["| layout | frames per tick | bus time per tick | load at 500 Hz | 1 kHz | 2 kHz | highest rate < 70 % | < 50 % |",
            "|---|---|---|---|---|---|---|---|"]
    for label, name, floor, data in DOC_CASES:
        b = budget(load_layout(name, floor), data_bitrate=data)
        rows.append(f"| {label} | {b.frames_per_tick} | {b.tick_time_s * 1e6:.0f} us | {b.load(500):.1%} | "
                    f"{b.load(1000):.1%} | {b.load(2000):.1%} | {b.max_rate_hz(0.7) / 1e3:.2f} kHz | "
                    f"{b.max_rate_hz(0.5) / 1e3:.2f} kHz |")
    return "\n".join(rows)
