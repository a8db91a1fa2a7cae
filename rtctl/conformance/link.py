"""The conformance tester's side of a link: raw frames, well-formed or deliberately not.

Unlike the host drivers (rtctl/drivers/backends/), which only ever send valid frames, the
tester sends frames with a bad CRC, reserved bits set or a wrong length, and keeps every
frame the device sends with its host arrival time, counting those the host must reject.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from rtctl.drivers.base import DriverInitError, DriverIOError, ProtocolError
from rtctl.drivers.wire import can_codec, cobs, protocol, serial_codec


@dataclass(frozen=True, slots=True)
class Frame:
    """A frame the device sent: host arrival time (monotonic s), cmd_id, payload."""

    t_s: float
    cmd_id: int
    payload: bytes


class SerialTester:
    """A serial port (pyserial: a device path, a pty, a URL)."""

    kind = "serial"
    checks_crc = True   # on serial the CRC is the protocol's (on CAN the controller's)

    def __init__(self, port: str, baud: int) -> None:
        import serial

        try:
            self.port = serial.serial_for_url(port, baudrate=baud, timeout=0, write_timeout=0.5)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DriverInitError(f"cannot open {port}: {exc}") from None
        self._serial = serial
        self.name = port
        self.frames: list[Frame] = []
        self._decoder = serial_codec.FrameDecoder(self._on_frame)
        self._write(b"\x00")   # the device drops bytes up to the first delimiter after opening

    @property
    def rejected(self) -> int:
        """Frames from the device the host rejected (CRC, COBS, length, fields)."""
        return self._decoder.crc_errors + self._decoder.decode_errors

    @property
    def last_error(self) -> str:
        return self._decoder.last_error

    def _on_frame(self, cmd_id: int, payload: bytes) -> None:
        self.frames.append(Frame(time.monotonic(), cmd_id, bytes(payload)))

    def pump(self) -> None:
        """Take what has arrived."""
        try:
            data = self.port.read(65536)
        except (OSError, self._serial.SerialException) as exc:
            raise DriverIOError(f"{self.name}: read failed: {exc}") from None
        if data:
            self._decoder.feed(data)

    def _write(self, data: bytes) -> None:
        try:
            self.port.write(data)
        except (OSError, self._serial.SerialException) as exc:
            raise DriverIOError(f"{self.name}: write failed: {exc}") from None

    def send(self, cmd_id: int, payload: bytes) -> None:
        self._write(serial_codec.encode_frame(cmd_id, payload))

    def send_unchecked(self, cmd_id: int, payload: bytes) -> None:
        """A frame of any payload (a wrong length, reserved bits), with a correct CRC."""
        self._write(serial_codec.frame(cmd_id, payload))

    def send_bad_crc(self, cmd_id: int, payload: bytes) -> None:
        raw = bytearray((cmd_id, *payload))
        crc = serial_codec.crc16(raw) ^ 0x0001          # one bit off
        raw += bytes((crc >> 8, crc & 0xFF))
        self._write(cobs.encode(raw) + b"\x00")

    def close(self) -> None:
        self.port.close()


class CanTester:
    """A python-can bus (socketcan, udp_multicast, pcan, ...) and the device's node."""

    kind = "can"
    checks_crc = False

    def __init__(self, interface: str, channel: str, node_id: int, bitrate: int | None = None) -> None:
        import can

        kwargs = {} if bitrate is None else {"bitrate": bitrate}
        try:
            self.bus = can.Bus(interface=interface, channel=channel, **kwargs)
        except Exception as exc:  # noqa: BLE001 - every backend raises its own; one line for the user
            raise DriverInitError(f"cannot open CAN {interface}:{channel}: {exc}") from None
        self._can = can
        self.name = f"{interface}:{channel}"
        self.node_id = node_id
        self.frames: list[Frame] = []
        self.rejected = 0
        self.last_error = ""

    def pump(self) -> None:
        for _ in range(4096):
            msg = self.bus.recv(0.0)
            if msg is None:
                return
            if msg.is_error_frame or msg.arbitration_id >> protocol.NODE_SHIFT != self.node_id:
                continue
            try:
                _, cmd_id, payload = can_codec.decode(msg.arbitration_id, msg.data, is_extended_id=msg.is_extended_id,
                                                      is_remote_frame=msg.is_remote_frame, is_fd=msg.is_fd)
            except ProtocolError as exc:
                self.rejected += 1
                self.last_error = str(exc)
                continue
            if protocol.message(cmd_id).sender == "DSP":
                self.frames.append(Frame(time.monotonic(), cmd_id, payload))

    def send_unchecked(self, cmd_id: int, payload: bytes) -> None:
        msg = self._can.Message(arbitration_id=protocol.can_id(self.node_id, cmd_id), is_extended_id=False,
                                data=payload)
        try:
            self.bus.send(msg, timeout=0.05)
        except Exception:  # noqa: BLE001 - a frame the bus did not take is a frame the device did not see
            pass

    def send(self, cmd_id: int, payload: bytes) -> None:
        protocol.check(cmd_id, payload)
        self.send_unchecked(cmd_id, payload)

    def send_bad_crc(self, cmd_id: int, payload: bytes) -> None:
        raise NotImplementedError("on CAN the controller checks the CRC")

    def close(self) -> None:
        self.bus.shutdown()
