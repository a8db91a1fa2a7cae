"""Random and corrupted frames through both codecs (a few thousand; the 10^6 run is a benchmark)."""

from __future__ import annotations

import json
import subprocess
import sys

from conftest import ROOT
from benchmarks import codecs as bench_codecs
from rtctl.drivers.wire import protocol, serial_codec

N = 4000


def test_serial_codec_accepts_no_wrong_frame():
    out = bench_codecs.bench_serial(N, seed=3)
    assert out["frames"] == N
    assert out["accepted_wrong"] == 0 and out["valid_rejected"] == 0
    assert out["unexpected_exceptions"] == 0, out["first_unexpected"]
    kinds = out["kinds"]
    assert set(bench_codecs.SERIAL_DAMAGE) | {"valid", "random_bytes", "delimiter_lost"} == set(kinds)
    assert kinds["valid"]["accepted"] == kinds["valid"]["frames"] > 0
    assert all(kinds[k]["accepted"] == 0 for k in bench_codecs.SERIAL_DAMAGE if k != "byte_inserted")


def test_can_codec_agrees_with_the_dbc():
    out = bench_codecs.bench_can(N, seed=3)
    assert out["accepted_wrong"] == 0 and out["valid_rejected"] == 0
    assert out["unexpected_exceptions"] == 0, out["first_unexpected"]
    kinds = out["kinds"]
    assert kinds["valid"]["accepted"] == kinds["valid"]["frames"] > 0
    assert kinds["not_classic"]["accepted"] == 0 and kinds["wrong_dlc"]["accepted"] == 0
    assert 0 < kinds["random_frame"]["accepted"] < kinds["random_frame"]["frames"]


def test_a_codec_without_crc_check_is_caught(monkeypatch):
    """The bench must see wrong frames when the CRC stops protecting them."""
    real = serial_codec.crc16
    monkeypatch.setattr(serial_codec, "crc16", lambda data: 0 if len(data) > 2 else real(data))
    out = bench_codecs.bench_serial(1000, seed=3)
    assert out["accepted_wrong"] > 0


def test_a_can_codec_ignoring_reserved_bits_is_caught(monkeypatch):
    real = protocol.Message.word

    def lax(self, payload):
        if len(payload) != self.length:
            raise protocol.ProtocolError("length")
        return int.from_bytes(payload, "little")

    monkeypatch.setattr(protocol.Message, "word", lax)
    out = bench_codecs.bench_can(2000, seed=3)
    monkeypatch.setattr(protocol.Message, "word", real)
    assert out["accepted_wrong"] > 0


def test_unexpected_exceptions_are_counted(monkeypatch):
    def boom(frame):
        raise KeyError("oops")

    monkeypatch.setattr(serial_codec, "decode_frame", boom)
    out = bench_codecs.bench_serial(50, seed=3)
    assert out["unexpected_exceptions"] >= 50 and "KeyError" in out["first_unexpected"]


def test_command_line_prints_json_and_exits_0():
    proc = subprocess.run([sys.executable, "-m", "benchmarks.codecs", "--frames", "300"],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    for codec in ("serial", "can"):
        assert out[codec]["frames"] == 300 and out[codec]["accepted_wrong"] == 0
