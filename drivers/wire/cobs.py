"""Consistent Overhead Byte Stuffing (Cheshire & Baker, 1999).

`encode` removes every 0x00 from a block so that 0x00 can delimit frames on a
byte stream; the overhead is one byte per started 254 bytes.
"""

from __future__ import annotations

from rtctl.drivers.base import ProtocolError


def encode(data: bytes | bytearray | memoryview) -> bytes:
    """COBS-encode `data` (the result contains no 0x00; the delimiter is not added)."""
    out = bytearray()
    code_at = 0
    out.append(0)           # placeholder for the first code byte
    code = 1
    for b in bytes(data):
        if b:
            out.append(b)
            code += 1
            if code == 0xFF:
                out[code_at] = code
                code_at = len(out)
                out.append(0)
                code = 1
        else:
            out[code_at] = code
            code_at = len(out)
            out.append(0)
            code = 1
    out[code_at] = code
    return bytes(out)


def decode(data: bytes | bytearray | memoryview) -> bytes:
    """Inverse of `encode`; ProtocolError on a 0x00 inside or a code running past the end."""
    src = bytes(data)
    out = bytearray()
    i = 0
    n = len(src)
    while i < n:
        code = src[i]
        if code == 0:
            raise ProtocolError("COBS: zero byte inside a frame")
        end = i + code
        if end > n:
            raise ProtocolError("COBS: code byte runs past the end of the frame")
        block = src[i + 1:end]
        if 0 in block:
            raise ProtocolError("COBS: zero byte inside a frame")
        out += block
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)
