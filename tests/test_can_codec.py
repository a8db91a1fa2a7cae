"""CAN framing: node id in the arbitration id, random frames, and the slcan device codec."""

from __future__ import annotations

import pytest
from hypothesis import given, settings

from conftest import examples
from hypothesis import strategies as st

from rtctl.drivers.wire import can_codec, protocol

from rtctl.drivers.backends import slcan_device
from rtctl.drivers.base import ProtocolError
from tests.test_protocol import physical, raw_values

FAST = settings(max_examples=examples(200))


@FAST
@given(node=st.integers(0, protocol.MAX_NODE_ID), data=st.data())
def test_round_trip_every_message_and_node(node, data):
    msg = data.draw(st.sampled_from(protocol.MESSAGES))
    payload = msg.encode(physical(msg, data.draw(raw_values(msg))))
    arb = can_codec.encode(node, msg.cmd_id, payload)
    assert arb == node << 5 | msg.cmd_id and arb <= 0x7FF
    assert can_codec.decode(arb, payload) == (node, msg.cmd_id, payload)


@FAST
@given(arb=st.integers(0, 0x1FFFFFFF), data=st.binary(max_size=8), ext=st.booleans(),
       rtr=st.booleans())
def test_random_frames_are_rejected_or_consistent(arb, data, ext, rtr):
    try:
        node, cmd_id, payload = can_codec.decode(arb, data, is_extended_id=ext, is_remote_frame=rtr)
    except ProtocolError:
        return
    assert not ext and not rtr
    assert can_codec.encode(node, cmd_id, payload) == arb and payload == data


@pytest.mark.parametrize("kw", [{"is_extended_id": True}, {"is_remote_frame": True}, {"is_fd": True}])
def test_non_classic_frames_are_rejected(kw):
    payload = protocol.HEARTBEAT.encode(state=0)
    with pytest.raises(ProtocolError):
        can_codec.decode(protocol.can_id(1, protocol.CMD_HEARTBEAT), payload, **kw)


def test_wrong_dlc_is_rejected():
    with pytest.raises(ProtocolError, match="expected 8"):
        can_codec.decode(protocol.can_id(1, protocol.CMD_FEEDBACK), b"\x00" * 7)


# --- slcan device side ------------------------------------------------------------------

def make_device():
    got: list[tuple[int, bytes, bool, bool]] = []
    return slcan_device.SlcanDevice(lambda *a: got.append(a)), got


def test_slcan_device_answers_python_can_open_sequence():
    dev, got = make_device()
    # what python-can's slcanBus sends for bitrate=500000: close, bitrate, empty data rate, open, open
    assert dev.feed(b"C\rS6\r\rO\rO\r") == b"\r" * 5
    assert dev.is_open and dev.bitrate == 500_000
    assert dev.feed(b"V\rN\r") == b"V1013\rNRTCL\r"


def test_slcan_device_frames_both_ways():
    dev, got = make_device()
    assert dev.feed(b"t1232AB") == b""           # partial line waits
    assert dev.feed(b"CD\r") == b"\a"            # channel closed: refused
    dev.feed(b"O\r")
    assert dev.feed(b"t1232ABCD\rT1ABCDEF80\rr0220\r") == b"z\rZ\rz\r"
    assert got == [(0x123, b"\xab\xcd", False, False), (0x1ABCDEF8, b"", True, False),
                   (0x022, b"", False, True)]
    assert slcan_device.encode_frame(0x22, b"\x01\xff") == b"t022201FF\r"
    assert slcan_device.encode_frame(0x1ABCDEF8, b"", extended=True) == b"T1ABCDEF80\r"


@pytest.mark.parametrize("line", [b"t12\r", b"t1232AB\r", b"t12G0\r", b"t8001\r00", b"X" * 40 + b"\r",
                                  b"t1239" + b"00" * 9 + b"\r", b"?\r"])
def test_slcan_device_rejects_malformed_lines(line):
    dev, got = make_device()
    dev.feed(b"O\r")
    reply = dev.feed(line)
    assert reply.startswith(b"\a") and got == []


@FAST
@given(st.binary(max_size=200))
def test_slcan_device_never_raises_on_random_bytes(data):
    dev, got = make_device()
    dev.feed(b"O\r")
    reply = dev.feed(data)
    assert set(reply.split(b"\r")[-1]) <= {7}     # replies are whole lines or bells
    for arb, payload, ext, rtr in got:
        assert len(payload) <= 8 and arb <= (0x1FFFFFFF if ext else 0x7FF)
