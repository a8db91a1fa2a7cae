"""CAN driver on python-can: any backend (socketcan, pcan, kvaser, slcan, virtual, ...).

The interface, channel and bitrate come from the config's `driver:` section;
keys starting with `bus_` are passed to `can.Bus` without the prefix (for
backend-specific options such as `bus_sleep_after_open` of slcan). Frames of
other nodes are ignored; `read()` drains the receive queue without blocking.
"""

from __future__ import annotations

import time
from typing import Any

from rtctl.drivers.wire import can_codec, protocol
from rtctl.drivers.base import DriverInitError, DriverIOError, ProtocolError
from rtctl.drivers.backends.host_protocol import ProtocolDriver, _is_num, _option
from rtctl.core.text import exception_line

# Upper bound of frames taken per read(), so a flooded bus cannot stall the cycle.
MAX_DRAIN = 1024
# A backend timestamp within this many seconds of the wall clock is trusted for the age.
_TIMESTAMP_TRUST_S = 1.0


class CanDriver(ProtocolDriver):
    """Host end of the CAN link to one DSP node."""

    name = "can"
    # 10 kbit/s (the slowest CiA rate) to 8 Mbit/s (a CAN FD data phase).
    OPTION_RANGES = {**ProtocolDriver.OPTION_RANGES, "bitrate": (10_000, 8_000_000),
                     "node_id": (0, protocol.MAX_NODE_ID), "tx_timeout_s": (0.0, 10.0)}

    def __init__(self, interface: str, channel: str | int, bitrate: int | None = None, *,
                 node_id: int = 1, tx_timeout_s: float | None = None, kernel_filter: bool = False,
                 resolution_mm: float | None = None, position_offset_mm: float = 0.0,
                 handshake: bool = True, open_timeout_s: float = 1.0, current_sign: int = 1,
                 position_sign: int = 1, **bus_options: Any) -> None:
        _option(isinstance(interface, str) and bool(interface), "can: interface must be a name")
        _option(isinstance(channel, (str, int)) and not isinstance(channel, bool),
                "can: channel must be a string or an integer")
        _option(bitrate is None or (isinstance(bitrate, int) and not isinstance(bitrate, bool)
                                    and bitrate > 0), "can: bitrate must be a positive integer")
        _option(isinstance(node_id, int) and 0 <= node_id <= protocol.MAX_NODE_ID,
                f"can: node_id must be an integer 0..{protocol.MAX_NODE_ID}, got {node_id!r}")
        _option(tx_timeout_s is None or (_is_num(tx_timeout_s) and tx_timeout_s >= 0),
                "can: tx_timeout_s must be >= 0")
        bad = [k for k in bus_options if not k.startswith("bus_")]
        _option(not bad, f"can: unknown option(s) {', '.join(sorted(bad))}")
        self.interface = interface
        self.channel = channel
        self.bitrate = bitrate
        self.node_id = node_id
        self.tx_timeout_s = None if tx_timeout_s is None else float(tx_timeout_s)
        self.kernel_filter = bool(kernel_filter)
        self.bus_options = {k[4:]: v for k, v in bus_options.items()}
        if interface == "slcan":
            # python-can reads slcan with a 1 ms serial timeout per call; 0 makes recv(0) non-blocking.
            self.bus_options.setdefault("timeout", 0.0)
        self._bus = None
        self._pending = None
        self._msgs: dict[int, Any] = {}
        super().__init__(resolution_mm=resolution_mm, position_offset_mm=position_offset_mm,
                         handshake=handshake, open_timeout_s=open_timeout_s, current_sign=current_sign,
                         position_sign=position_sign)

    def _describe(self) -> str:
        return f"can {self.interface}:{self.channel} node {self.node_id}"

    def _open_transport(self) -> None:
        try:
            import can
        except ImportError as exc:
            raise DriverInitError(f"can: python-can is not installed ({exc})") from None
        kwargs = dict(self.bus_options)
        if self.bitrate is not None:
            kwargs["bitrate"] = self.bitrate
        if self.kernel_filter:
            kwargs["can_filters"] = [{"can_id": self.node_id << protocol.NODE_SHIFT,
                                      "can_mask": 0x7FF & ~protocol.CMD_MASK, "extended": False}]
        try:
            self._bus = can.Bus(interface=self.interface, channel=self.channel, **kwargs)
        except Exception as exc:  # CanError, ValueError, OSError, ImportError from the backend
            raise DriverInitError(f"{self._describe()}: cannot open: {exception_line(exc)}") from None
        # One preallocated message per command id: write() refills data in place.
        self._msgs = {}
        for m in protocol.MESSAGES:
            if m.sender == "HOST":
                self._msgs[m.cmd_id] = can.Message(
                    arbitration_id=protocol.can_id(self.node_id, m.cmd_id), is_extended_id=False,
                    data=bytearray(m.length))
        # slcan's recv() also returns None for a non-frame line (an adapter's "z\r" ack), so
        # "None" only means "drained" once its serial port has no byte waiting.
        self._pending = getattr(self._bus, "serialPortOrig", None)
        if self._pending is not None:   # slcan: read its port in chunks, not a byte per call
            self._pending = self._bus.serialPortOrig = ChunkedPort(self._pending)

    def _close_transport(self) -> None:
        bus, self._bus = self._bus, None
        if bus is not None:
            bus.shutdown()

    def _send(self, cmd_id: int, payload: bytes | bytearray) -> None:
        msg = self._msgs[cmd_id]
        msg.data[:] = payload
        try:
            self._bus.send(msg, timeout=self.tx_timeout_s)
        except Exception as exc:  # CanOperationError (bus off, ENOBUFS), OSError, queue.Full
            text = f"{self._describe()}: send failed: {exception_line(exc)}"
            self._status.last_error = text
            raise DriverIOError(text) from None

    def _poll(self, now_s: float) -> None:
        bus = self._bus
        wall = time.time()
        node = self.node_id
        st = self._status
        pending = self._pending
        for _ in range(MAX_DRAIN):
            try:
                msg = bus.recv(0.0)
                if msg is None:
                    if pending is None or not pending.in_waiting:
                        break
                    continue
            except Exception as exc:  # CanOperationError, OSError, serial errors of slcan
                text = f"{self._describe()}: receive failed: {exception_line(exc)}"
                st.last_error = text
                raise DriverIOError(text) from None
            if msg.is_error_frame:
                st.decode_errors += 1
                continue
            try:
                node_id, cmd_id, payload = can_codec.decode(
                    msg.arbitration_id, msg.data, is_extended_id=msg.is_extended_id,
                    is_remote_frame=msg.is_remote_frame, is_fd=msg.is_fd)
            except ProtocolError as exc:
                if not msg.is_extended_id and msg.arbitration_id >> protocol.NODE_SHIFT != node:
                    self.foreign_frames += 1      # another node's traffic is not an error
                else:
                    st.decode_errors += 1
                    st.last_error = str(exc)
                continue
            if node_id != node:
                self.foreign_frames += 1
                continue
            lag = wall - msg.timestamp
            rx_s = now_s - lag if 0.0 <= lag < _TIMESTAMP_TRUST_S else now_s
            self._on_message(cmd_id, payload, rx_s)


# python-can's slcan backend reads its serial port one byte per `read(1)` call, and each of
# pyserial's reads is a select() and a read() system call: ~15 bytes a frame, two frames a
# cycle at 1 kHz came to ~0.5-0.7 ms of the loop's 1 ms period, and the loop missed half its
# deadlines. `ChunkedPort` hands the backend those bytes from one read of all that is waiting.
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


__all__ = ["CanDriver", "ChunkedPort"]
