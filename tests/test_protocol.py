"""The message tables: round trips, ranges, and the shipped DBC matching them."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest
from hypothesis import given, settings

from conftest import examples
from hypothesis import strategies as st

from rtctl.drivers.wire import can_codec, protocol
from rtctl.drivers.base import ProtocolError

FAST = settings(max_examples=examples(150))


def raw_values(msg: protocol.Message) -> st.SearchStrategy[dict[str, int]]:
    """Valid raw integers for every field of a message (floats: finite float32 or NaN)."""
    parts = {}
    for f in msg.fields:
        if f.is_float:
            parts[f.name] = st.one_of(st.floats(width=32, allow_nan=False, allow_infinity=False),
                                      st.just(math.nan))
        elif f.choices:
            parts[f.name] = st.sampled_from(sorted(f.choices))
        else:
            parts[f.name] = st.integers(f.raw_min, f.raw_max)
    return st.fixed_dictionaries(parts)


def physical(msg: protocol.Message, raws: dict[str, int]) -> dict[str, float]:
    return {f.name: raws[f.name] if f.is_float else raws[f.name] * f.scale + f.offset
            for f in msg.fields}


def same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


@pytest.mark.parametrize("msg", protocol.MESSAGES, ids=lambda m: m.name)
@FAST
@given(data=st.data())
def test_every_message_round_trips(msg, data):
    raws = data.draw(raw_values(msg))
    values = physical(msg, raws)
    payload = msg.encode(values)
    assert len(payload) == msg.length
    back = msg.decode(payload)
    for f in msg.fields:
        if f.is_float:
            assert same(back[f.name], values[f.name])
        else:
            assert f.to_raw(back[f.name]) == raws[f.name]
            assert back[f.name] == pytest.approx(values[f.name], rel=0, abs=f.scale * 1e-6)
    assert msg.encode(back) == payload


@FAST
@given(cmd_id=st.integers(0, 31), payload=st.binary(max_size=9))
def test_arbitrary_payload_is_rejected_or_reencodes_to_itself(cmd_id, payload):
    try:
        msg = protocol.message(cmd_id)
        values = msg.decode(payload)
    except ProtocolError:
        return
    assert msg.encode(values) == payload


def test_pack_command_matches_the_table():
    buf = bytearray(8)
    protocol.pack_command(buf, 1, 200, True, -0.0123456)
    assert protocol.COMMAND.decode(buf[1:7]) == {
        "seq": 200, "enable": 1, "current": pytest.approx(-0.0123456, abs=1e-9)}
    protocol.pack_command(buf, 0, 7, False, 0.0)
    assert protocol.COMMAND.decode(buf[:6])["enable"] == 0


@pytest.mark.parametrize("current", [math.nan, math.inf, 3.0, -2.2])
def test_unencodable_current_raises_protocol_error(current):
    with pytest.raises(ProtocolError, match="current"):
        protocol.pack_command(bytearray(6), 0, 0, True, current)


def test_reserved_bits_and_bad_choices_are_rejected():
    good = protocol.COMMAND.encode(seq=1, enable=1, current=0.001)
    bad = bytearray(good)
    bad[1] |= 0x02                      # a reserved flag bit
    with pytest.raises(ProtocolError, match="reserved"):
        protocol.COMMAND.decode(bad)
    hb = bytearray(protocol.HEARTBEAT.encode(state=protocol.STATE_ENABLED))
    hb[0] = 7                           # no such state
    with pytest.raises(ProtocolError, match="state"):
        protocol.HEARTBEAT.decode(hb)
    with pytest.raises(ProtocolError, match="payload of 5 bytes"):
        protocol.COMMAND.decode(good[:5])
    with pytest.raises(ProtocolError, match="unknown command id"):
        protocol.check(0x1F, b"")


def test_can_id_carries_node_and_command():
    assert protocol.can_id(3, protocol.CMD_FEEDBACK) == 3 << 5 | 2
    assert protocol.split_can_id(0x7FF) == (63, 31)
    with pytest.raises(ProtocolError):
        protocol.can_id(64, 1)


def _signal_facts(db):
    out = {}
    for m in db.messages:
        out[m.name] = (m.frame_id, m.length, m.senders, m.is_extended_frame, {
            s.name: (s.start, s.length, s.byte_order, s.is_signed, s.scale, s.offset, s.minimum,
                     s.maximum, s.unit, s.is_float, dict(s.choices or {}) and
                     {int(k): str(v) for k, v in s.choices.items()})
            for s in m.signals})
    return out


def test_shipped_dbc_matches_the_protocol_tables():
    assert _signal_facts(can_codec.load_dbc()) == _signal_facts(can_codec.build_database())


def test_cantools_dump_lists_every_message():
    out = subprocess.run([sys.executable, "-m", "cantools", "dump", str(can_codec.DBC_PATH)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    for m in protocol.MESSAGES:
        assert f"Name:           {m.name}" in out.stdout
        assert f"Id:             0x{protocol.can_id(protocol.DEFAULT_NODE_ID, m.cmd_id):x}" in out.stdout


def test_cantools_and_protocol_agree_on_bytes():
    db = can_codec.load_dbc()
    values = {"position": -1234, "seq": 250, "cmd_seq": 17, "faults": 2, "time": 0.12345}
    ours = protocol.FEEDBACK.encode(values)
    assert db.get_message_by_name("FEEDBACK").encode(values) == ours
    decoded = db.decode_message(protocol.can_id(protocol.DEFAULT_NODE_ID, protocol.CMD_FEEDBACK), ours)
    assert decoded["position"] == -1234 and decoded["time"] == pytest.approx(0.12345)
