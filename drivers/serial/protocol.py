"""The framed binary protocol of the serial (USB) DAQ board, both directions.

Frame (all integers little-endian; docs/serial.md is the firmware author's reference)::

    offset  size  field
    0       2     SYNC   0xA5 0x5A
    2       1     LEN    payload length in bytes (0..MAX_PAYLOAD)
    3       2     SEQ    u16 sequence number, +1 per frame of this type and direction
    5       1     TYPE   message type (below)
    6       LEN   PAYLOAD
    6+LEN   2     CRC    CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) over LEN, SEQ, TYPE, PAYLOAD

Types and payloads:

* ``SENSOR`` 0x10, board -> host, 33 bytes: u8 over-range flags (bits 0-3 accelerometers
  1-4, bits 4-7 floor 1-4), i32 accel[4], i32 floor[4] in units of ACCEL_LSB (2.5 um/s^2).
* ``STATUS`` 0x11, board -> host, 4 bytes: u8 amplifier state (0 disabled, 1 enabled,
  2 watchdog, 3 fault), u8 rejected commands, u16 CRC errors the board saw.
* ``COMMAND`` 0x20, host -> board, 17 bytes: u8 flags (bit 0 enable), i32 force[4] in units
  of FORCE_LSB (1 uN).
* ``HEARTBEAT`` 0x21, host -> board, 1 byte: u8 flags (bit 0 enable, bit 1 resync).

:class:`StreamDecoder` finds frames in a byte stream: it skips bytes until SYNC, rejects a
length above MAX_PAYLOAD or different from the type's, waits for the rest of a partial frame,
and on a CRC failure resumes the search one byte after the false SYNC, so garbage or a torn
frame costs at most the frames it overlaps.
"""
from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass

SYNC = b"\xA5\x5A"
HEADER = struct.Struct("<2sBHB")  # sync, len, seq, type
HEADER_SIZE = HEADER.size  # 6
CRC_SIZE = 2
MAX_PAYLOAD = 64

SENSOR, STATUS, COMMAND, HEARTBEAT = 0x10, 0x11, 0x20, 0x21
ACCEL_LSB_M_PER_S2 = 2.5e-6
FORCE_LSB_N = 1e-6

SENSOR_PAYLOAD = struct.Struct("<B4i4i")
STATUS_PAYLOAD = struct.Struct("<BBH")
COMMAND_PAYLOAD = struct.Struct("<B4i")
HEARTBEAT_PAYLOAD = struct.Struct("<B")
PAYLOAD_SIZES = {SENSOR: SENSOR_PAYLOAD.size, STATUS: STATUS_PAYLOAD.size,
                 COMMAND: COMMAND_PAYLOAD.size, HEARTBEAT: HEARTBEAT_PAYLOAD.size}
TYPE_NAMES = {SENSOR: "SENSOR", STATUS: "STATUS", COMMAND: "COMMAND", HEARTBEAT: "HEARTBEAT"}
I32_MAX = 2**31 - 1


def crc16_ccitt(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE (check value of b"123456789" is 0x29B1).

    :func:`binascii.crc_hqx` is this CRC (poly 0x1021, MSB first, no reflection, no final
    xor) with the register passed in, computed in C: 0.15 us instead of 4.5 us per 40-byte
    frame in a Python table loop (tests/drivers/serial keep the table loop as the reference).

    Parameters
    ----------
    data : bytes-like
        The bytes to check: a frame's LEN, SEQ, TYPE and PAYLOAD.
    crc : int
        Register to start from: 0xFFFF (the standard's init), or the result over the bytes
        before ``data`` to continue a CRC (there is no final xor).

    Returns
    -------
    int
        The CRC, 0..0xFFFF; a frame carries it little-endian after the payload.
    """
    return binascii.crc_hqx(data, crc)


def encode_frame(msg_type: int, seq: int, payload: bytes) -> bytes:
    """One complete frame.

    Parameters
    ----------
    msg_type : int
        Message type, ``SENSOR``, ``STATUS``, ``COMMAND`` or ``HEARTBEAT`` (not checked here).
    seq : int
        Sequence number; written modulo 2**16.
    payload : bytes
        The packed payload, at most :data:`MAX_PAYLOAD` bytes.

    Returns
    -------
    bytes
        SYNC, LEN, SEQ, TYPE, PAYLOAD and the CRC-16 over LEN..PAYLOAD.

    Raises
    ------
    ValueError
        For a payload longer than :data:`MAX_PAYLOAD`.
    """
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    head = HEADER.pack(SYNC, len(payload), seq & 0xFFFF, msg_type)
    body = head[2:] + payload
    return head + payload + crc16_ccitt(body).to_bytes(2, "little")


@dataclass(frozen=True)
class Frame:
    """A frame that passed every check.

    Attributes
    ----------
    msg_type : int
        Message type (``SENSOR``, ``STATUS``, ``COMMAND``, ``HEARTBEAT``).
    seq : int
        Its u16 sequence number.
    payload : bytes
        The payload, of the type's length.
    """

    msg_type: int
    seq: int
    payload: bytes


def _counts(values, lsb: float) -> list[int]:
    out = []
    for v in values:
        c = round(float(v) / lsb)
        out.append(I32_MAX if c > I32_MAX else (-I32_MAX if c < -I32_MAX else c))
    return out


def encode_sensor(seq: int, accel_m_per_s2, floor_m_per_s2, overrange: int = 0) -> bytes:
    return encode_frame(SENSOR, seq, SENSOR_PAYLOAD.pack(overrange & 0xFF, *_counts(accel_m_per_s2, ACCEL_LSB_M_PER_S2),
                                                         *_counts(floor_m_per_s2, ACCEL_LSB_M_PER_S2)))


def encode_command(seq: int, force_N, enable: bool) -> bytes:
    return encode_frame(COMMAND, seq, COMMAND_PAYLOAD.pack(int(bool(enable)), *_counts(force_N, FORCE_LSB_N)))


def encode_heartbeat(seq: int, enable: bool, resync: bool) -> bytes:
    return encode_frame(HEARTBEAT, seq, HEARTBEAT_PAYLOAD.pack(int(bool(enable)) | (int(bool(resync)) << 1)))


def encode_status(seq: int, amp_state: int, rejected: int, crc_errors: int) -> bytes:
    return encode_frame(STATUS, seq, STATUS_PAYLOAD.pack(amp_state & 0xFF, min(rejected, 255), crc_errors & 0xFFFF))


class StreamDecoder:
    """Frames out of a byte stream, with resynchronisation.

    Parameters
    ----------
    accept : tuple of int or None
        Message types to accept (a host reads ``SENSOR`` and ``STATUS``, the board
        ``COMMAND`` and ``HEARTBEAT``); a header of another type counts as a false SYNC.
        None: every type of the protocol.

    Attributes
    ----------
    garbage_bytes : int
        Bytes skipped that belonged to no valid frame.
    crc_errors : int
        Candidate frames whose CRC failed.
    length_errors : int
        Headers with an impossible length for their type.
    frames : int
        Frames accepted.
    """

    def __init__(self, accept: tuple[int, ...] | None = None) -> None:
        self._buf = bytearray()
        self._accept = set(accept) if accept is not None else set(PAYLOAD_SIZES)
        self.garbage_bytes = 0
        self.crc_errors = 0
        self.length_errors = 0
        self.frames = 0

    @property
    def errors(self) -> int:
        """Everything that was not a frame: garbage bytes + CRC + length errors."""
        return self.garbage_bytes + self.crc_errors + self.length_errors

    @property
    def buffered(self) -> int:
        """Bytes fed and not yet consumed by :meth:`next_frame`."""
        return len(self._buf)

    def reset(self) -> None:
        """Drop the buffered bytes (when the link is opened again); the counters are kept."""
        self._buf.clear()

    def feed(self, data: bytes | bytearray | memoryview) -> None:
        """Append received bytes; :meth:`next_frame` takes the frames out.

        Parameters
        ----------
        data : bytes-like
            Bytes as they came off the port, frames whole, torn or mixed with garbage.
        """
        self._buf.extend(data)

    def next_frame(self) -> Frame | None:
        """The next valid frame in what was fed, or None until more bytes arrive."""
        buf = self._buf
        while True:
            start = buf.find(SYNC)
            if start < 0:
                # Keep a trailing 0xA5: it may be the first half of the next SYNC.
                keep = 1 if buf[-1:] == SYNC[:1] else 0
                self.garbage_bytes += len(buf) - keep
                del buf[:len(buf) - keep]
                return None
            if start:
                self.garbage_bytes += start
                del buf[:start]
            if len(buf) < HEADER_SIZE:
                return None
            _, length, seq, msg_type = HEADER.unpack_from(buf)
            if msg_type not in self._accept or PAYLOAD_SIZES[msg_type] != length:
                self.length_errors += 1
                self.garbage_bytes += 1
                del buf[:1]  # a false SYNC: search again from the next byte
                continue
            end = HEADER_SIZE + length + CRC_SIZE
            if len(buf) < end:
                return None
            crc = int.from_bytes(buf[end - 2:end], "little")
            if crc16_ccitt(memoryview(buf)[2:end - 2]) != crc:
                self.crc_errors += 1
                self.garbage_bytes += 1
                del buf[:1]
                continue
            payload = bytes(buf[HEADER_SIZE:end - 2])
            del buf[:end]
            self.frames += 1
            return Frame(msg_type, seq, payload)


def decode_sensor(frame: Frame) -> tuple[int, tuple[float, ...], tuple[float, ...]]:
    """(over-range flags, accel[4], floor[4]) [m/s^2] of a SENSOR frame."""
    flags, *counts = SENSOR_PAYLOAD.unpack(frame.payload)
    return flags, tuple(c * ACCEL_LSB_M_PER_S2 for c in counts[:4]), tuple(c * ACCEL_LSB_M_PER_S2 for c in counts[4:])


def decode_command(frame: Frame) -> tuple[bool, tuple[float, ...]]:
    flags, *counts = COMMAND_PAYLOAD.unpack(frame.payload)
    return bool(flags & 1), tuple(c * FORCE_LSB_N for c in counts)


def decode_heartbeat(frame: Frame) -> tuple[bool, bool]:
    (flags,) = HEARTBEAT_PAYLOAD.unpack(frame.payload)
    return bool(flags & 1), bool(flags & 2)


def decode_status(frame: Frame) -> tuple[int, int, int]:
    return STATUS_PAYLOAD.unpack(frame.payload)
