"""Serial driver: a USB DAQ board speaking a framed binary protocol (start marker, length,
sequence, payload, CRC-16) through pyserial, with resynchronisation, read timeouts and
reconnection (protocol reference for firmware authors: docs/serial.md)."""
from avis.drivers.serial.driver import SerialDriver, SerialLinkStats, SerialSettings
from avis.drivers.serial.protocol import Frame, StreamDecoder, crc16_ccitt, encode_frame

__all__ = ["SerialDriver", "SerialLinkStats", "SerialSettings", "Frame", "StreamDecoder", "crc16_ccitt",
           "encode_frame"]
