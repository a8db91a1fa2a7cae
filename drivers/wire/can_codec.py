"""CAN framing of the protocol messages, and the DBC generated from rtctl.drivers.wire.protocol.

A frame is a classic CAN 2.0A data frame (11-bit id, no RTR, no FD) with
`arbitration_id = node_id << 5 | cmd_id` and exactly the message's length as DLC.
The shipped DBC (`configs/rtctl.dbc`) describes node `protocol.DEFAULT_NODE_ID` (1), the
node of the shipped configs and of the virtual DSP, so `cantools decode` reads a logged
run as it is; `rtctl dbc --node-id N` writes the DBC of another node, and
`rtctl dbc --out configs/rtctl.dbc --overwrite` regenerates the shipped one.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from rtctl.drivers.wire import protocol
from rtctl.drivers.base import ProtocolError

if TYPE_CHECKING:
    import cantools.database

def _shipped_dbc() -> Path:
    from importlib.resources import files

    return Path(str(files("rtctl.configs") / "rtctl.dbc"))


DBC_PATH = _shipped_dbc()   # package data rtctl.configs (configs/ in a source checkout)
NODES = ("HOST", "DSP")


def encode(node_id: int, cmd_id: int, payload: bytes | bytearray) -> int:
    """Arbitration id for a validated payload; ProtocolError if it is invalid."""
    protocol.check(cmd_id, payload)
    return protocol.can_id(node_id, cmd_id)


def decode(arbitration_id: int, data: bytes | bytearray | memoryview, *, is_extended_id: bool = False,
           is_remote_frame: bool = False, is_fd: bool = False) -> tuple[int, int, bytes]:
    """(node_id, cmd_id, payload) of a received frame; ProtocolError for anything not ours."""
    if is_extended_id or is_remote_frame or is_fd:
        raise ProtocolError("extended, remote or FD frame")
    if not 0 <= arbitration_id <= 0x7FF:
        raise ProtocolError(f"arbitration id 0x{arbitration_id:x} is not an 11-bit id")
    node_id, cmd_id = protocol.split_can_id(arbitration_id)
    payload = bytes(data)
    protocol.check(cmd_id, payload)
    return node_id, cmd_id, payload


def build_database(node_id: int = protocol.DEFAULT_NODE_ID) -> "cantools.database.Database":
    """A cantools database of every message for one node, from rtctl.drivers.wire.protocol."""
    from cantools.database import Database
    from cantools.database.can import Message, Node, Signal
    from cantools.database.conversion import BaseConversion

    messages = []
    for m in protocol.MESSAGES:
        receiver = "DSP" if m.sender == "HOST" else "HOST"
        signals = [
            Signal(
                name=f.name, start=f.start, length=f.length, byte_order="little_endian",
                is_signed=f.signed,
                conversion=BaseConversion.factory(scale=f.scale, offset=f.offset,
                                                  choices=dict(f.choices) if f.choices else None,
                                                  is_float=f.is_float),
                minimum=None if f.is_float else f.minimum,
                maximum=None if f.is_float else f.maximum,
                unit=f.unit or None, comment=f.comment or None, receivers=[receiver])
            for f in m.fields]
        messages.append(Message(
            frame_id=protocol.can_id(node_id, m.cmd_id), name=m.name, length=m.length,
            signals=signals, comment=m.comment or None, senders=[m.sender],
            cycle_time=m.cycle_time_ms or None))
    return Database(messages=messages, nodes=[Node(n) for n in NODES],
                    version=str(protocol.PROTOCOL_VERSION))


def load_dbc(path: str | Path = DBC_PATH) -> "cantools.database.Database":
    """The shipped DBC, read with cantools."""
    import cantools

    return cantools.database.load_file(str(path), database_format="dbc")


def dbc_text(node_id: int = protocol.DEFAULT_NODE_ID) -> str:
    """The DBC file of one node (ProtocolError for a node id outside 0..MAX_NODE_ID)."""
    if isinstance(node_id, bool) or not isinstance(node_id, int) or not 0 <= node_id <= protocol.MAX_NODE_ID:
        raise ProtocolError(f"node id {node_id!r} outside 0..{protocol.MAX_NODE_ID}")
    return build_database(node_id).as_dbc_string()
