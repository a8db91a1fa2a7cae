"""The virtual DSP's byte ports: a pty it made itself, or a serial device / pyserial URL,
each non-blocking and writing whole frames as a UART's transmit FIFO does."""

from __future__ import annotations

import errno
import os
import tty


class WholeFrames:
    """Writes whole frames or none, as a UART with a transmit FIFO does: a frame the OS takes
    only part of is completed before anything else is sent, and a frame that finds that
    remainder still waiting is dropped whole (counted in `tx_dropped`). A reader that is slow
    thus loses frames, never receives a truncated one."""

    tx_dropped = 0
    _pending = b""

    def _raw_write(self, data: bytes) -> int:
        raise NotImplementedError

    def _try(self, data: bytes) -> int:
        try:
            return self._raw_write(data)
        except (BlockingIOError, InterruptedError):
            return 0

    def _flush(self) -> bool:
        """Send what is left of a begun frame; True when nothing is left."""
        if self._pending:
            self._pending = self._pending[self._try(self._pending):]
        return not self._pending

    def write(self, data: bytes) -> None:
        if not self._flush():
            self.tx_dropped += 1
            return
        n = self._try(data)
        if n == 0:
            self.tx_dropped += 1            # a UART does not wait for a reader either
        elif n < len(data):
            self._pending = data[n:]


class FdPort(WholeFrames):
    """A non-blocking file descriptor (the master of a pty the DSP made itself)."""

    def __init__(self, fd: int, keep_fd: int | None = None) -> None:
        os.set_blocking(fd, False)
        self.fd = fd
        self._keep = keep_fd    # the slave, held open so the pty stays raw between host sessions
        self.tx_dropped = 0

    def read(self) -> bytes:
        try:
            self._flush()
        except OSError:
            self._pending = b""
        try:
            return os.read(self.fd, 4096)
        except BlockingIOError:
            return b""
        except OSError as exc:
            if exc.errno == errno.EIO:      # no process has the other end open
                return b""
            raise

    def _raw_write(self, data: bytes) -> int:
        try:
            return os.write(self.fd, data)
        except OSError as exc:
            if isinstance(exc, BlockingIOError):
                raise
            self._pending = b""
            return len(data)                # no reader at all: the frame is gone, not half sent

    def close(self) -> None:
        for fd in (self.fd, self._keep):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass


class PyserialPort(WholeFrames):
    """A serial device or pyserial URL, non-blocking both ways."""

    def __init__(self, port: str, baud: int) -> None:
        import serial

        self._ser = serial.serial_for_url(port, baudrate=baud, timeout=0, write_timeout=0)
        fd = getattr(self._ser, "fd", None)
        self._fd = fd if isinstance(fd, int) else -1
        self.tx_dropped = 0

    def read(self) -> bytes:
        self._flush()
        n = self._ser.in_waiting
        return self._ser.read(n) if n else b""

    def _raw_write(self, data: bytes) -> int:
        if self._fd >= 0:     # pyserial's non-blocking write spins on EAGAIN
            return os.write(self._fd, data)
        return self._ser.write(data) or 0

    def close(self) -> None:
        self._ser.close()


BytePort = FdPort | PyserialPort


def open_port(port: str, baud: int) -> tuple[BytePort, str]:
    """(port, path for the host). `pty` makes a pseudo-terminal pair in raw mode."""
    if port == "pty":
        master, slave = os.openpty()
        tty.setraw(slave)
        return FdPort(master, keep_fd=slave), os.ttyname(slave)
    return PyserialPort(port, baud), port
