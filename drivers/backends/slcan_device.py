"""The device end of the slcan (Lawicel CAN-USB) ASCII protocol.

What python-can's `slcan` interface talks to: commands end in `\\r`; the device
answers `\\r` (OK) or `\\a` (error). Frames are `tIIILDD..` (11-bit id) and
`TIIIIIIIILDD..` (29-bit id), hex upper case; `r`/`R` are remote requests.
A transmit request is acknowledged with `z\\r` / `Z\\r`. Frames flow in both
directions only while the channel is open (`O` or `L`, closed by `C`).
"""

from __future__ import annotations

from collections.abc import Callable

OK = b"\r"
ERROR = b"\a"
MAX_LINE = 32          # longest valid command: T + 8 id + 1 dlc + 16 data = 26 characters
BITRATES = {"S0": 10_000, "S1": 20_000, "S2": 50_000, "S3": 100_000, "S4": 125_000,
            "S5": 250_000, "S6": 500_000, "S7": 750_000, "S8": 1_000_000, "S9": 83_300}
_HEX = frozenset(b"0123456789ABCDEFabcdef")


class SlcanDevice:
    """Parse the host's byte stream; hand frames to `on_frame(arbitration_id, data, extended, remote)`.

    `feed()` returns the bytes to send back (acknowledgements and answers).
    """

    def __init__(self, on_frame: Callable[[int, bytes, bool, bool], None], *,
                 version: str = "1013", serial_number: str = "RTCL") -> None:
        self.on_frame = on_frame
        self.version = version
        self.serial_number = serial_number
        self.is_open = False
        self.listen_only = False
        self.bitrate: int | None = None
        self.errors = 0
        self.frames_rx = 0
        self._line = bytearray()
        self._overlong = False

    def feed(self, data: bytes) -> bytes:
        """Consume bytes from the host; return the reply bytes."""
        out = bytearray()
        for b in data:
            if b == 0x0D:
                if self._overlong:
                    self._overlong = False
                    self.errors += 1
                    out += ERROR
                else:
                    out += self._command(bytes(self._line))
                self._line.clear()
            elif b == 0x0A:     # tolerate CR LF from terminals
                continue
            elif len(self._line) >= MAX_LINE:
                self._overlong = True
            else:
                self._line.append(b)
        return bytes(out)

    def _command(self, line: bytes) -> bytes:
        if not line:
            return OK
        c = line[:1]
        if c in b"tTrR":
            return self._frame(line)
        rest = line[1:]
        if c == b"O" or c == b"L":
            self.is_open = True
            self.listen_only = c == b"L"
            return OK
        if c == b"C":
            self.is_open = False
            return OK
        if c == b"S" and line.decode("ascii", "replace") in BITRATES:
            if self.is_open:
                return self._error()
            self.bitrate = BITRATES[line.decode()]
            return OK
        if c == b"s" and len(rest) == 4 and all(x in _HEX for x in rest):
            return OK if not self.is_open else self._error()
        if c == b"V":
            return b"V" + self.version.encode() + OK
        if c == b"v":
            return b"v" + self.version.encode() + OK
        if c == b"N":
            return b"N" + self.serial_number.encode() + OK
        if c == b"F":
            return b"F00" + OK
        if c in b"ZMmXQU":           # timestamps, acceptance filters, auto-poll, ...: accepted
            return OK
        return self._error()

    def _frame(self, line: bytes) -> bytes:
        kind = line[:1]
        extended = kind in b"TR"
        remote = kind in b"rR"
        n_id = 8 if extended else 3
        head = line[1:1 + n_id + 1]
        if len(head) != n_id + 1 or not all(x in _HEX for x in head[:n_id]) or not 0x30 <= head[n_id] <= 0x38:
            return self._error()
        arb = int(head[:n_id], 16)
        dlc = head[n_id] - 0x30
        body = line[2 + n_id:]
        if arb > (0x1FFFFFFF if extended else 0x7FF):
            return self._error()
        if remote:
            if body:
                return self._error()
            data = b""
        else:
            if len(body) != 2 * dlc or not all(x in _HEX for x in body):
                return self._error()
            data = bytes.fromhex(body.decode())
        if not self.is_open or self.listen_only:
            return self._error()
        self.frames_rx += 1
        self.on_frame(arb, data, extended, remote)
        return b"Z\r" if extended else b"z\r"

    def _error(self) -> bytes:
        self.errors += 1
        return ERROR


def encode_frame(arbitration_id: int, data: bytes | bytearray, extended: bool = False) -> bytes:
    """The ASCII line the device sends to the host for a received CAN frame."""
    if extended:
        head = b"T%08X%d" % (arbitration_id, len(data))
    else:
        head = b"t%03X%d" % (arbitration_id, len(data))
    return head + bytes(data).hex().upper().encode() + OK
