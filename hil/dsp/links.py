"""The virtual DSP's links to the host: COBS/CRC frames over a byte port (`SerialLink`),
an slcan adapter's device end (`SlcanLink`) and a python-can bus (`CanLink`). Each takes
the frames addressed to its node to the DSP (`DspCore.receive`) and counts the rejected
ones (`DspCore.rx_error`)."""

from __future__ import annotations

from rtctl.drivers.wire import can_codec, protocol, serial_codec

from rtctl.drivers.backends import slcan_device
from rtctl.drivers.base import ProtocolError
from rtctl.hil.dsp.ports import BytePort
from rtctl.hil.dsp.runner import DspCore


class _PortLink:
    """A link over a byte port. A poll keeps the device core and its time for the frame
    callbacks the decoder makes while it feeds them."""

    def __init__(self, port: BytePort, path: str) -> None:
        self.port = port
        self.path = path
        self._core: DspCore | None = None
        self._now = 0.0

    def _read(self, core: DspCore, now_s: float) -> bytes:
        self._core = core
        self._now = now_s
        return self.port.read()

    def close(self) -> None:
        self.port.close()


class SerialLink(_PortLink):
    """COBS/CRC frames over a byte port."""

    kind = "serial"

    def __init__(self, port: BytePort, path: str) -> None:
        super().__init__(port, path)
        self._errors_seen = 0
        self._decoder = serial_codec.FrameDecoder(self._frame)

    def _frame(self, cmd_id: int, payload: bytes) -> None:
        self._core.receive(cmd_id, payload, self._now)

    def poll(self, core: DspCore, now_s: float) -> None:
        data = self._read(core, now_s)
        if data:
            d = self._decoder
            d.feed(data)
            errors = d.crc_errors + d.decode_errors
            if errors != self._errors_seen:
                core.rx_error(errors - self._errors_seen)
                self._errors_seen = errors

    def send(self, cmd_id: int, payload: bytes) -> None:
        self.port.write(serial_codec.frame(cmd_id, payload))


class SlcanLink(_PortLink):
    """An slcan adapter's device end: CAN frames as ASCII lines over a byte port."""

    kind = "slcan"

    def __init__(self, port: BytePort, path: str, node_id: int) -> None:
        super().__init__(port, path)
        self.node_id = node_id
        self.device = slcan_device.SlcanDevice(self._frame)

    def _frame(self, arb: int, data: bytes, extended: bool, remote: bool) -> None:
        try:
            node, cmd_id, payload = can_codec.decode(arb, data, is_extended_id=extended,
                                                     is_remote_frame=remote)
        except ProtocolError:
            if extended or arb >> protocol.NODE_SHIFT == self.node_id:
                self._core.rx_error()
            return
        if node == self.node_id:
            self._core.receive(cmd_id, payload, self._now)

    def poll(self, core: DspCore, now_s: float) -> None:
        data = self._read(core, now_s)
        if data:
            reply = self.device.feed(data)
            if reply:
                self.port.write(reply)

    def send(self, cmd_id: int, payload: bytes) -> None:
        if self.device.is_open:     # a closed adapter forwards nothing
            self.port.write(slcan_device.encode_frame(protocol.can_id(self.node_id, cmd_id), payload))


class CanLink:
    """A python-can bus (socketcan, virtual, pcan, ...)."""

    kind = "can"

    def __init__(self, interface: str, channel: str, bitrate: int | None, node_id: int) -> None:
        import can

        kwargs = {} if bitrate is None else {"bitrate": bitrate}
        self.bus = can.Bus(interface=interface, channel=channel, **kwargs)
        self.path = f"{interface}:{channel}"
        self.node_id = node_id
        self._msgs = {m.cmd_id: can.Message(arbitration_id=protocol.can_id(node_id, m.cmd_id),
                                            is_extended_id=False, data=bytearray(m.length))
                      for m in protocol.MESSAGES if m.sender == "DSP"}

    def poll(self, core: DspCore, now_s: float) -> None:
        for _ in range(256):
            msg = self.bus.recv(0.0)
            if msg is None:
                return
            if msg.is_error_frame:
                continue
            try:
                node, cmd_id, payload = can_codec.decode(
                    msg.arbitration_id, msg.data, is_extended_id=msg.is_extended_id,
                    is_remote_frame=msg.is_remote_frame, is_fd=msg.is_fd)
            except ProtocolError:
                if msg.arbitration_id >> protocol.NODE_SHIFT == self.node_id:
                    core.rx_error()
                continue
            if node == self.node_id:
                core.receive(cmd_id, payload, now_s)

    def send(self, cmd_id: int, payload: bytes) -> None:
        msg = self._msgs[cmd_id]
        msg.data[:] = payload
        try:
            self.bus.send(msg, timeout=0.0)
        except Exception:  # no ACK / full queue: a DSP drops the frame and goes on
            pass

    def close(self) -> None:
        self.bus.shutdown()
