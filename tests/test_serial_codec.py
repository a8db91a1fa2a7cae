"""COBS + CRC framing: round trips, resynchronisation, and corrupted streams."""

from __future__ import annotations

import binascii

import pytest
from hypothesis import given, settings

from conftest import examples
from hypothesis import strategies as st

from rtctl.drivers.wire import cobs, protocol, serial_codec
from rtctl.drivers.base import ProtocolError
from tests.test_protocol import physical, raw_values

FAST = settings(max_examples=examples(200))


@st.composite
def frames(draw) -> tuple[int, bytes]:
    """A valid (cmd_id, payload) of any message."""
    msg = draw(st.sampled_from(protocol.MESSAGES))
    return msg.cmd_id, msg.encode(physical(msg, draw(raw_values(msg))))


def collect() -> tuple[serial_codec.FrameDecoder, list[tuple[int, bytes]]]:
    out: list[tuple[int, bytes]] = []
    return serial_codec.FrameDecoder(lambda c, p: out.append((c, bytes(p)))), out


@FAST
@given(st.binary(max_size=600))
def test_cobs_round_trip_has_no_zero(data):
    enc = cobs.encode(data)
    assert 0 not in enc
    assert cobs.decode(enc) == data
    assert len(enc) <= len(data) + 1 + len(data) // 254


@FAST
@given(st.binary(max_size=40))
def test_cobs_decode_raises_only_protocol_error(data):
    try:
        cobs.decode(data)
    except ProtocolError:
        pass


@FAST
@given(frames())
def test_frame_round_trip_and_size(frame):
    cmd_id, payload = frame
    wire = serial_codec.encode_frame(cmd_id, payload)
    assert wire[-1] == 0 and 0 not in wire[:-1]
    assert len(wire) <= 13            # a FEEDBACK frame is 13 bytes with its delimiter
    assert serial_codec.decode_frame(wire[:-1]) == (cmd_id, payload)
    raw = cobs.decode(wire[:-1])
    assert binascii.crc_hqx(raw, 0xFFFF) == 0          # CRC appended MSB first


@FAST
@given(st.binary(max_size=20))
def test_decode_frame_rejects_or_is_consistent(data):
    try:
        cmd_id, payload = serial_codec.decode_frame(data)
    except ProtocolError:
        return
    assert serial_codec.encode_frame(cmd_id, payload)[:-1] == data


@FAST
@given(st.lists(frames(), min_size=1, max_size=8), st.lists(st.binary(max_size=30), min_size=9, max_size=9))
def test_stream_with_garbage_between_frames_yields_every_frame(fs, garbage):
    decoder, out = collect()
    stream = bytearray(garbage[0] + b"\x00")
    for i, (c, p) in enumerate(fs):
        stream += serial_codec.encode_frame(c, p)
        stream += garbage[i + 1].replace(b"\x00", b"") + b"\x00"
    for k in range(0, len(stream), 7):              # arbitrary read boundaries
        decoder.feed(bytes(stream[k:k + 7]))
    assert out == fs
    assert decoder.frames_ok == len(fs)


@FAST
@given(st.lists(frames(), min_size=1, max_size=10), st.data())
def test_corrupted_stream_never_yields_a_wrong_frame(fs, data):
    wire = bytearray(b"\x00")
    for c, p in fs:
        wire += serial_codec.encode_frame(c, p)
    n_edits = data.draw(st.integers(1, 6))
    for _ in range(n_edits):
        kind = data.draw(st.sampled_from(["flip", "insert", "delete", "replace"]))
        i = data.draw(st.integers(0, len(wire) - 1))
        if kind == "flip":
            wire[i] ^= 1 << data.draw(st.integers(0, 7))
        elif kind == "insert":
            wire.insert(i, data.draw(st.integers(0, 255)))
        elif kind == "delete" and len(wire) > 1:
            del wire[i]
        else:
            wire[i] = data.draw(st.integers(0, 255))
    decoder, out = collect()
    decoder.feed(bytes(wire))
    # Every frame that comes out is one that went in, in order.
    it = iter(fs)
    assert all(any(f == g for g in it) for f in out)


@FAST
@given(st.binary(max_size=400))
def test_random_bytes_never_raise(data):
    decoder, out = collect()
    decoder.feed(data)
    for c, p in out:          # whatever survives is at least a well-formed message
        protocol.check(c, p)


def test_crc_and_decode_errors_are_counted_and_stream_resyncs():
    decoder, out = collect()
    good = serial_codec.encode_frame(protocol.CMD_HEARTBEAT, protocol.HEARTBEAT.encode(dict(
        state=1, faults=2, rx_ok=0x0505, rx_errors=0x0606, watchdog_trips=0x0707)))
    assert len(good) == 13 and good[0] == 12      # no zero inside: byte 3 is data, not a COBS code
    bad_crc = bytearray(good)
    bad_crc[3] ^= 0x40
    decoder.feed(b"\x00" + bytes(bad_crc) + b"\x01\x02\x00" + b"\xff" * 100 + b"\x00" + good)
    assert decoder.crc_errors == 1
    assert decoder.decode_errors == 2       # a 2-byte fragment and an overlong run
    assert len(out) == 1 and protocol.HEARTBEAT.decode(out[0][1])["rx_ok"] == 0x0505


def test_bytes_before_the_first_delimiter_are_dropped_silently():
    decoder, out = collect()
    good = serial_codec.encode_frame(protocol.CMD_FEEDBACK, protocol.FEEDBACK.encode({"position": 42}))
    decoder.feed(good[4:] + good)
    assert len(out) == 1 and decoder.crc_errors == decoder.decode_errors == 0


def test_encode_frame_validates():
    with pytest.raises(ProtocolError):
        serial_codec.encode_frame(protocol.CMD_COMMAND, b"\x00" * 5)
