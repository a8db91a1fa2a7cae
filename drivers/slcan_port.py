"""A serial port read in chunks, for python-can's slcan bus.

python-can's slcan backend reads its serial port one byte per `read(1)` call, and each of
pyserial's reads is a select() and a read() system call: ~15 bytes a frame, two frames a
cycle at 1 kHz came to ~0.5-0.7 ms of the loop's 1 ms period, and the loop missed half its
deadlines. `ChunkedPort` hands the backend those bytes from one read of all that is waiting.
"""

from __future__ import annotations

from typing import Any


class ChunkedPort:
    """Wraps a pyserial port: `read` serves from a buffer filled by one read of what is waiting;
    every other attribute is the port's."""

    def __init__(self, port: Any) -> None:
        self._port = port
        self._buf = bytearray()

    @property
    def in_waiting(self) -> int:
        return len(self._buf) + self._port.in_waiting

    def read(self, size: int = 1) -> bytes:
        if not self._buf:
            waiting = self._port.in_waiting
            if not waiting:
                return self._port.read(size)   # nothing there: the port's own timeout applies
            self._buf += self._port.read(waiting)
        out = bytes(self._buf[:size])
        del self._buf[:size]
        return out

    def reset_input_buffer(self) -> None:
        self._buf.clear()
        self._port.reset_input_buffer()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._port, name)
