"""The CAN message layout: the DBC database, and the checksum and rolling counter of every frame.

The layout lives in ``config/avis.dbc`` and is encoded and decoded with cantools; this module
only adds what a DBC cannot express: the checksum's value. Every frame of the database carries

* ``Checksum`` in byte 0: CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF) over the frame id
  (two bytes, little-endian, so a frame that lands on the wrong id fails its check, as AUTOSAR
  E2E's "data ID" does) followed by bytes 1..n-1;
* ``Counter`` in bits 8-11: a 4-bit rolling counter, +1 per sample or per tick.

:func:`load_layout` checks both placements against the DBC when it loads, so the byte-0 fast
path in :func:`seal` / :func:`checksum_ok` is what the database says, not an assumption.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cantools
import can

import avis.config
from avis.errors import AvisError

DBC_PATH = Path(avis.config.__file__).resolve().parent / "avis.dbc"
COUNTER_MODULO = 16
LAYOUTS = ("classic", "fd")


def _crc8_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8 = _crc8_table()


def crc8_update(data: bytes | bytearray | memoryview, crc: int = 0xFF) -> int:
    """CRC-8/SAE-J1850 register after ``data``, starting from ``crc`` (no final xor)."""
    table = _CRC8
    for b in data:
        crc = table[crc ^ b]
    return crc


def crc8_j1850(data: bytes | bytearray | memoryview, crc: int = 0xFF) -> int:
    """CRC-8/SAE-J1850 of ``data`` (check value of b"123456789" is 0x4B).

    Parameters
    ----------
    data : bytes-like
        The bytes to check.
    crc : int
        Register to start from: 0xFF (the standard's init), or :func:`crc8_update` of the
        bytes before ``data`` to continue a CRC.

    Returns
    -------
    int
        The CRC, 0..255, with the final xor 0xFF applied.
    """
    return crc8_update(data, crc) ^ 0xFF


class FrameError(AvisError, ValueError):
    """A received frame cannot be used: wrong length, failed checksum."""


@dataclass(frozen=True)
class FrameSpec:
    """One message of the database, pre-resolved for the hot path.

    Attributes
    ----------
    name : str
    frame_id : int
    length : int
        Payload bytes (DLC as a length).
    is_fd : bool
    message : cantools Message
    channels : tuple of (signal name, channel index 0..3, kind)
        ``kind`` is ``accel``, ``floor`` or ``force``.
    flags : tuple of (signal name, channel index, kind)
        Over-range bits of sensor channels.
    """

    name: str
    frame_id: int
    length: int
    is_fd: bool
    message: Any = field(repr=False, compare=False)
    channels: tuple[tuple[str, int, str], ...] = ()
    flags: tuple[tuple[str, int, str], ...] = ()
    crc_prefix: bytes = b""
    crc_seed: int = 0xFF  # CRC register after crc_prefix
    #: The signals' bit fields for :meth:`decode` (:func:`bit_fields`); None: cantools decodes.
    fields: tuple[tuple[str, int, int, int, Any, Any], ...] | None = field(default=None, repr=False, compare=False)

    def encode(self, values: dict[str, float]) -> bytearray:
        """Encode signal values as cantools does and seal the checksum (``Checksum`` is ignored).

        Parameters
        ----------
        values : dict of str to float
            Physical value of every signal of the message by DBC name, in the DBC's units
            [N for Force*, m/s^2 for Accel* and Floor*, - for counters, states and flags];
            its ``Checksum`` entry is set to 0 in place.

        Returns
        -------
        bytearray
            The frame's :attr:`length` bytes, checksum in byte 0.
        """
        values["Checksum"] = 0
        fields = self.fields
        if fields is not None:
            # cantools' encode (each signal's own scaled-to-raw conversion, bit fields OR-ed, no
            # padding) with the bits packed into one integer; a raw value beyond its field
            # (never on the hot path: the driver clamps forces to the DBC's range) goes to cantools.
            bits = 0
            for name, start, mask, sign, _scaled, to_raw in fields:
                raw = to_raw(values[name])
                if not (-sign <= raw <= mask - sign if sign else 0 <= raw <= mask):
                    break
                bits |= (raw & mask) << start
            else:
                return seal(self, bytearray(bits.to_bytes(self.length, "little")))
        data = bytearray(self.message.encode(values, scaling=True, padding=False, strict=False))
        return seal(self, data)

    def decode(self, data: bytes | bytearray) -> dict[str, float | int]:
        """Check length and checksum, then decode as cantools does.

        Parameters
        ----------
        data : bytes or bytearray
            The received frame's payload.

        Returns
        -------
        dict of str to float or int
            Physical value of every signal by DBC name, in the DBC's units.

        Raises
        ------
        FrameError
            Wrong length or failed checksum; the message says which frame and why.
        """
        if len(data) != self.length:
            raise FrameError(f"{self.name} (0x{self.frame_id:03X}): {len(data)} bytes, expected {self.length}")
        if not checksum_ok(self, data):
            raise FrameError(f"{self.name} (0x{self.frame_id:03X}): checksum 0x{data[0]:02X} does not match "
                             f"0x{expected_checksum(self, data):02X}")
        fields = self.fields
        if fields is None:
            return self.message.decode(data, decode_choices=False, scaling=True)
        # What cantools does (bitstruct unpack, then each signal's own conversion), with the
        # bit fields cut out of one integer: 1 us instead of 5 us per frame at 2 kHz x 4 frames.
        bits = int.from_bytes(data, "little")
        out: dict[str, float | int] = {}
        for name, start, mask, sign, scaled, _to_raw in fields:
            raw = (bits >> start) & mask
            if raw & sign:
                raw -= sign << 1
            out[name] = scaled(raw, False)
        return out

    def can_message(self) -> can.Message:
        """A python-can Message with this frame's id and format (data filled in later)."""
        return can.Message(arbitration_id=self.frame_id, is_extended_id=False, is_fd=self.is_fd,
                           bitrate_switch=self.is_fd, data=bytes(self.length))


def expected_checksum(spec: FrameSpec, data: bytes | bytearray | memoryview) -> int:
    """CRC-8 over the frame id then bytes 1..n-1 (the id's part is pre-computed per message)."""
    return crc8_update(memoryview(data)[1:], spec.crc_seed) ^ 0xFF


def seal(spec: FrameSpec, data: bytearray) -> bytearray:
    """Write the checksum into byte 0 of an encoded frame."""
    data[0] = expected_checksum(spec, data)
    return data


def checksum_ok(spec: FrameSpec, data: bytes | bytearray | memoryview) -> bool:
    return len(data) == spec.length and data[0] == expected_checksum(spec, data)


@dataclass(frozen=True)
class CanLayout:
    """Which frames make up one tick on the bus.

    Attributes
    ----------
    name : str
        ``classic`` (8-byte frames, 1 Mbit/s) or ``fd`` (CAN FD, one frame per direction).
    floor_sensors : bool
        Whether the sensor node also sends the floor accelerometers b1..b4.
    commands : tuple of FrameSpec
        Controller -> amplifiers, every tick, in sending order; the last one completes a set.
    sensors : tuple of FrameSpec
        Sensor node -> controller, every sample.
    heartbeat, status : FrameSpec
    """

    name: str
    floor_sensors: bool
    commands: tuple[FrameSpec, ...]
    sensors: tuple[FrameSpec, ...]
    heartbeat: FrameSpec
    status: FrameSpec

    @property
    def by_id(self) -> dict[int, FrameSpec]:
        return {s.frame_id: s for s in (*self.commands, *self.sensors, self.heartbeat, self.status)}


@functools.lru_cache(maxsize=4)
def load_database(path: str | None = None) -> Any:
    """Load and check the DBC: every message has Checksum at bits 0-7 and Counter at bits 8-11."""
    where = path or str(DBC_PATH)
    try:
        db = cantools.database.load_file(where)
    except (OSError, cantools.database.UnsupportedDatabaseFormatError) as exc:
        raise ValueError(f"{where}: cannot load the CAN database: {exc}") from None
    if not isinstance(db, cantools.database.can.Database):
        raise ValueError(f"{where}: is not a CAN database (DBC)")
    for msg in db.messages:
        for name, start, length in (("Checksum", 0, 8), ("Counter", 8, 4)):
            try:
                sig = msg.get_signal_by_name(name)
            except KeyError:
                raise ValueError(f"{where}: message {msg.name} has no {name} signal") from None
            if sig.start != start or sig.length != length or sig.byte_order != "little_endian" or sig.is_signed:
                raise ValueError(f"{where}: {msg.name}.{name} must be unsigned little-endian {start}|{length}, "
                                 f"got {sig.start}|{sig.length}")
    return db


def bit_fields(msg: Any) -> tuple[tuple[str, int, int, int, Any, Any], ...] | None:
    """Per signal (name, start bit, mask, sign bit or 0, its conversion's ``raw_to_scaled`` and
    ``numeric_scaled_to_raw``): what :meth:`FrameSpec.decode` and :meth:`FrameSpec.encode` use.

    For a message whose signals are all little-endian integers without multiplexing (every
    message of config/avis.dbc); None for any other, which cantools then decodes.
    """
    if msg.is_multiplexed() or getattr(msg, "is_container", False):
        return None
    out = []
    for sig in msg.signals:
        if sig.byte_order != "little_endian" or sig.conversion.is_float or sig.start + sig.length > 8 * msg.length:
            return None
        sign = 1 << (sig.length - 1) if sig.is_signed else 0
        conv = sig.conversion
        out.append((sig.name, sig.start, (1 << sig.length) - 1, sign, conv.raw_to_scaled, conv.numeric_scaled_to_raw))
    return tuple(out)


def _spec(db: Any, name: str) -> FrameSpec:
    msg = db.get_message_by_name(name)
    channels: list[tuple[str, int, str]] = []
    flags: list[tuple[str, int, str]] = []
    for sig in msg.signals:
        for prefix, kind, target in (("Accel", "accel", channels), ("Floor", "floor", channels),
                                     ("Force", "force", channels), ("OverRange", "accel", flags),
                                     ("FloorOverRange", "floor", flags)):
            rest = sig.name[len(prefix):]
            if sig.name.startswith(prefix) and rest.isdigit():
                target.append((sig.name, int(rest) - 1, kind))
    return FrameSpec(name=msg.name, frame_id=msg.frame_id, length=msg.length, is_fd=msg.is_fd, message=msg,
                     channels=tuple(channels), flags=tuple(flags), crc_prefix=msg.frame_id.to_bytes(2, "little"),
                     crc_seed=crc8_update(msg.frame_id.to_bytes(2, "little")), fields=bit_fields(msg))


@functools.lru_cache(maxsize=8)
def load_layout(name: str = "classic", floor_sensors: bool = True, dbc_path: str | None = None) -> CanLayout:
    """The frames of one layout, resolved from the DBC.

    Raises
    ------
    ValueError
        Unknown layout name, or a DBC that lacks the layout's messages.
    """
    if name not in LAYOUTS:
        raise ValueError(f"unknown CAN layout {name!r}; known: {', '.join(LAYOUTS)}")
    db = load_database(dbc_path)
    commands: tuple[str, ...]
    sensors: tuple[str, ...]
    if name == "classic":
        commands = ("AMP_CMD_12", "AMP_CMD_34")
        sensors = ("ACCEL_12", "ACCEL_34") + (("FLOOR_12", "FLOOR_34") if floor_sensors else ())
    else:
        commands, sensors = ("FD_CMD",), ("FD_SENSORS",)
    try:
        return CanLayout(name=name, floor_sensors=floor_sensors,
                         commands=tuple(_spec(db, n) for n in commands),
                         sensors=tuple(_spec(db, n) for n in sensors),
                         heartbeat=_spec(db, "AMP_HEARTBEAT"), status=_spec(db, "AMP_STATUS"))
    except KeyError as exc:
        raise ValueError(f"CAN database lacks message {exc}") from None


def signal_limit(spec: FrameSpec, signal: str) -> tuple[float, float]:
    """(minimum, maximum) of a signal as the DBC declares it."""
    sig = spec.message.get_signal_by_name(signal)
    return float(sig.minimum), float(sig.maximum)
