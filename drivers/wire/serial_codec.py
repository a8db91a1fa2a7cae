"""Serial framing of the protocol messages: COBS, a 0x00 delimiter and CRC-16/CCITT.

On the wire one frame is

    COBS( cmd_id | payload | crc_hi crc_lo ) 0x00

with cmd_id one byte (0..31), the payload exactly as on CAN (rtctl.drivers.wire.protocol)
and the CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF: `binascii.crc_hqx(..., 0xFFFF)`)
of cmd_id + payload appended most-significant byte first, so that the CRC
over the whole decoded frame is 0. The largest frame is 13 bytes on the wire.
"""

from __future__ import annotations

import binascii
from collections.abc import Callable

from rtctl.drivers.wire import cobs, protocol
from rtctl.drivers.base import ProtocolError

DELIMITER = 0x00
CRC_INIT = 0xFFFF
# cmd_id + 8 payload bytes + 2 CRC bytes, + 1 COBS code byte.
MAX_RAW = 1 + protocol.MAX_PAYLOAD + 2
MAX_WIRE = MAX_RAW + 1


class CrcError(ProtocolError):
    """A frame whose CRC does not match (counted apart from other decode errors)."""


def crc16(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/CCITT-FALSE."""
    return binascii.crc_hqx(data, CRC_INIT)


def encode_frame(cmd_id: int, payload: bytes | bytearray | memoryview) -> bytes:
    """A complete wire frame, delimiter included; ProtocolError if the payload is invalid."""
    protocol.check(cmd_id, payload)
    return frame(cmd_id, payload)


def frame(cmd_id: int, payload: bytes | bytearray | memoryview) -> bytes:
    """A complete wire frame of an already valid payload (the cycle's path: no check)."""
    raw = bytearray((cmd_id,))
    raw += payload
    crc = crc16(raw)
    raw.append(crc >> 8)
    raw.append(crc & 0xFF)
    return cobs.encode(raw) + b"\x00"


def decode_frame(frame: bytes | bytearray | memoryview) -> tuple[int, bytes]:
    """(cmd_id, payload) of one frame without its delimiter.

    Raises CrcError for a CRC mismatch and ProtocolError for anything else wrong
    (bad COBS, length, unknown id, invalid field); never anything else.
    """
    if len(frame) > MAX_WIRE:
        raise ProtocolError(f"frame of {len(frame)} bytes, longer than any message")
    raw = cobs.decode(frame)
    if len(raw) < 3:
        raise ProtocolError(f"frame of {len(raw)} bytes, too short")
    if crc16(raw) != 0:
        raise CrcError("CRC mismatch")
    cmd_id = raw[0]
    payload = raw[1:-2]
    protocol.check(cmd_id, payload)
    return cmd_id, payload


class FrameDecoder:
    """Byte stream -> frames. Resynchronises on the next 0x00 after garbage; never raises.

    Valid frames go to `on_frame(cmd_id, payload)`. Bytes before the first
    delimiter (a frame caught half-way at start-up) are dropped without counting
    an error; after that every bad frame counts as a CRC or a decode error.
    """

    __slots__ = ("on_frame", "_buf", "_synced", "_overrun", "frames_ok", "crc_errors",
                 "decode_errors", "dropped_bytes", "last_error")

    def __init__(self, on_frame: Callable[[int, bytes], None]) -> None:
        self.on_frame = on_frame
        self._buf = bytearray()
        self.reset()

    def reset(self) -> None:
        """Forget partial data and counters; wait for the next delimiter."""
        self._buf.clear()
        self._synced = False
        self._overrun = False
        self.frames_ok = 0
        self.crc_errors = 0
        self.decode_errors = 0
        self.dropped_bytes = 0
        self.last_error = ""

    def feed(self, data: bytes | bytearray | memoryview) -> None:
        """Consume bytes; call on_frame for every valid frame they complete."""
        if isinstance(data, memoryview):
            data = data.tobytes()
        start = 0
        n = len(data)
        buf = self._buf
        while start < n:
            end = data.find(DELIMITER, start)
            if end < 0:
                chunk_len = n - start
                if self._overrun or len(buf) + chunk_len > MAX_WIRE:
                    self._overrun = True
                    self.dropped_bytes += chunk_len
                    buf.clear()
                else:
                    buf += data[start:]
                return
            if not self._synced:
                self.dropped_bytes += len(buf) + end - start
                self._synced = True
                buf.clear()
            elif self._overrun or len(buf) + end - start > MAX_WIRE:
                self.dropped_bytes += len(buf) + end - start
                self.decode_errors += 1
                self.last_error = "frame longer than any message"
                buf.clear()
            else:
                buf += data[start:end]
                if buf:      # empty frames (doubled delimiters) are ignored
                    self._frame(buf)
                buf.clear()
            self._overrun = False
            start = end + 1

    def _frame(self, frame: bytearray) -> None:
        try:
            cmd_id, payload = decode_frame(frame)
        except CrcError as exc:
            self.crc_errors += 1
            self.last_error = str(exc)
            return
        except ProtocolError as exc:
            self.decode_errors += 1
            self.last_error = str(exc)
            return
        self.frames_ok += 1
        self.on_frame(cmd_id, payload)
