"""Serial driver on pyserial: COBS/CRC frames (rtctl.drivers.wire.serial_codec) over a port or URL.

`port` is a device path (`/dev/ttyUSB0`, `/dev/pts/3`) or any pyserial URL
(`loop://`, `socket://host:port`, `rfc2217://...`). Reads never block: each
`read()` drains what the OS has buffered. Garbage resynchronises on the next
0x00; CRC and decode errors are counted in `status()`.
"""

from __future__ import annotations

import os

from rtctl.drivers.wire import serial_codec
from rtctl.drivers.base import DriverInitError, DriverIOError, DriverStatus
from rtctl.drivers.backends.host_protocol import ProtocolDriver, _is_num, _option
from rtctl.core.text import exception_line


class SerialDriver(ProtocolDriver):
    """Host end of the serial link to the DSP."""

    name = "serial"
    # 50 baud to the 12 Mbaud of the fastest USB-serial bridges.
    OPTION_RANGES = {**ProtocolDriver.OPTION_RANGES, "baud": (50, 12_000_000), "write_timeout_s": (0.0, 10.0)}

    def __init__(self, port: str, baud: int = 921600, *, low_latency: bool = True,
                 write_timeout_s: float = 0.01, resolution_mm: float | None = None,
                 position_offset_mm: float = 0.0, handshake: bool = True,
                 open_timeout_s: float = 1.0, current_sign: int = 1, position_sign: int = 1) -> None:
        _option(isinstance(port, str) and bool(port), "serial: port must be a device path or URL")
        _option(isinstance(baud, int) and not isinstance(baud, bool) and baud > 0,
                f"serial: baud must be a positive integer, got {baud!r}")
        _option(_is_num(write_timeout_s) and write_timeout_s >= 0,
                "serial: write_timeout_s must be a number >= 0")
        self.port = port
        self.baud = baud
        self.low_latency_requested = bool(low_latency)
        self.low_latency = False
        self.write_timeout_s = float(write_timeout_s)
        self._ser = None
        self._fd = -1
        self._decoder = serial_codec.FrameDecoder(self._frame)
        self._rx_s = 0.0
        super().__init__(resolution_mm=resolution_mm, position_offset_mm=position_offset_mm,
                         handshake=handshake, open_timeout_s=open_timeout_s, current_sign=current_sign,
                         position_sign=position_sign)

    def _describe(self) -> str:
        return f"serial {self.port}"

    def _open_transport(self) -> None:
        import serial

        try:
            ser = serial.serial_for_url(self.port, baudrate=self.baud, timeout=0,
                                        write_timeout=self.write_timeout_s)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DriverInitError(f"serial {self.port}: cannot open: {exception_line(exc)}") from None
        self.low_latency = False
        if self.low_latency_requested and hasattr(ser, "set_low_latency_mode"):
            try:
                ser.set_low_latency_mode(True)
                self.low_latency = True
            except (ValueError, OSError, NotImplementedError):
                pass        # ptys and many adapters have no ASYNC_LOW_LATENCY flag
        try:
            ser.reset_input_buffer()
        except (serial.SerialException, OSError):
            pass
        self._ser = ser
        fd = getattr(ser, "fd", None)
        self._fd = fd if isinstance(fd, int) else -1
        self._decoder.reset()

    def _close_transport(self) -> None:
        ser, self._ser = self._ser, None
        self._fd = -1
        if ser is not None:
            ser.close()

    def _send(self, cmd_id: int, payload: bytes | bytearray) -> None:
        frame = serial_codec.frame(cmd_id, payload)
        try:
            if self._fd >= 0:
                # A device's fd is non-blocking: write straight to the kernel buffer. (pyserial's
                # write() waits for room *after* writing, and spins on EAGAIN with timeout 0.)
                n = os.write(self._fd, frame)
                if n != len(frame):
                    raise OSError("output buffer full, frame cut")
            else:
                self._ser.write(frame)
        except BlockingIOError:
            self._fail("write failed: output buffer full (is the DSP reading?)")
        except Exception as exc:  # SerialException, SerialTimeoutException, OSError
            self._fail(f"write failed: {exception_line(exc)}")

    def _fail(self, what: str) -> None:
        msg = f"serial {self.port}: {what}"
        self._status.last_error = msg
        raise DriverIOError(msg) from None

    def _poll(self, now_s: float) -> None:
        ser = self._ser
        self._rx_s = now_s
        try:
            n = ser.in_waiting
            if n:
                self._decoder.feed(ser.read(n))
        except Exception as exc:  # SerialException, OSError (unplugged adapter: EIO)
            self._fail(f"read failed: {exception_line(exc)}")
        d = self._decoder
        st = self._status
        st.crc_errors = d.crc_errors
        st.decode_errors = d.decode_errors
        if d.last_error:
            st.last_error = d.last_error

    def _frame(self, cmd_id: int, payload: bytes) -> None:
        self._on_message(cmd_id, payload, self._rx_s)

    def status(self) -> DriverStatus:
        st = super().status()
        st.extra["low_latency"] = 1.0 if self.low_latency else 0.0
        st.extra["dropped_bytes"] = float(self._decoder.dropped_bytes)
        return st



__all__ = ["SerialDriver"]
