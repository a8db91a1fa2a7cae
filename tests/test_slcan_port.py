"""ChunkedPort: python-can's slcan backend reads a byte per call; the port underneath is read once per chunk."""

from __future__ import annotations

from rtctl.drivers.backends.can_driver import ChunkedPort


class FakePort:
    """A pyserial-like port holding `data`; counts the reads that reach it."""

    def __init__(self, data: bytes) -> None:
        self.data = bytearray(data)
        self.reads = 0
        self.baudrate = 921600

    @property
    def in_waiting(self) -> int:
        return len(self.data)

    def read(self, size: int = 1) -> bytes:
        self.reads += 1
        out = bytes(self.data[:size])
        del self.data[:size]
        return out

    def reset_input_buffer(self) -> None:
        self.data.clear()


def test_byte_reads_are_served_from_one_read_of_what_is_waiting():
    frames = b"t0228A1B2C3D4E5F60708\rt10220102\r"
    port = FakePort(frames)
    p = ChunkedPort(port)
    got = bytearray()
    while p.in_waiting:              # what python-can's slcan _read does: read(1) in_waiting times
        got += p.read(1)
    assert bytes(got) == frames and port.reads == 1
    assert p.read(1) == b"" and port.reads == 2      # nothing waiting: the port's own read (timeout)
    port.data += b"abc"
    assert p.read(2) == b"ab" and p.in_waiting == 1
    p.reset_input_buffer()
    assert p.in_waiting == 0 and p.baudrate == 921600   # other attributes are the port's
