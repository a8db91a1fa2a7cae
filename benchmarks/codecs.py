"""Random and corrupted frames through each codec: no wrong frame accepted, no stray exception.

    python -m benchmarks.codecs [--frames N] [--seed S]

Serial (COBS + CRC-16): valid frames of random messages and field values, the same
frames damaged the ways a noisy UART damages them (1-3 flipped bits, a burst of up to
16 bits, a byte replaced, lost or inserted, a cut frame, two bytes swapped, a lost
delimiter joining two frames), and random byte strings. Each goes through the stream
decoder (`FrameDecoder`) and `decode_frame`. A frame is *accepted wrong* when the decoder
hands on anything but the frame that was sent. CRC-16/CCITT has Hamming distance 4 at
these lengths and catches every burst up to 16 bits, so every damage model above is
detected by construction; `scattered_3_bytes` (three bytes replaced at random places) is
beyond that guarantee and is reported apart, with its residual rate (~2^-16 per frame
that reaches the CRC check).

CAN: a received classic frame has passed the bus CRC, so damage here means frames that
are not ours or not valid: random ids and data, wrong DLC, flipped data bits, extended,
remote and FD frames. The oracle is cantools reading the shipped DBC (lengths, signal
ranges, value tables, unused bits), independent of `rtctl.drivers.wire.protocol`; a frame is
accepted wrong when `can_codec.decode` accepts what the DBC rejects or the values differ.
"""

from __future__ import annotations

import argparse
import math
import random
import struct
import time
from collections.abc import Callable
from typing import Any

from rtctl.drivers.wire import can_codec, protocol, serial_codec
from rtctl.drivers.base import ProtocolError
from rtctl.core.text import first_line

_F32 = struct.Struct("<f")
_U32 = struct.Struct("<I")


def random_payload(rng: random.Random, msg: protocol.Message) -> bytes:
    """A valid payload with random field values (floats: finite float32, sometimes NaN)."""
    w = 0
    for f in msg.fields:
        if f.is_float:
            r = 0x7FC00000 if rng.random() < 0.05 else _U32.unpack(_F32.pack(
                rng.uniform(-1e6, 1e6)))[0]
        elif f.choices:
            r = rng.choice(sorted(f.choices))
        else:
            r = rng.randint(f.raw_min, f.raw_max)
        w |= (r & f.mask) << f.start
    return w.to_bytes(msg.length, "little")


# --- serial -------------------------------------------------------------------------------

def _flip_bits(rng: random.Random, b: bytes, n: int) -> bytes:
    out = bytearray(b)
    for i in rng.sample(range(8 * len(out)), n):
        out[i >> 3] ^= 1 << (i & 7)
    return bytes(out)


def _burst(rng: random.Random, b: bytes) -> bytes:
    """Up to 16 consecutive bits changed (first and last of the burst flipped)."""
    nbits = 8 * len(b)
    length = rng.randint(1, min(16, nbits))
    start = rng.randrange(nbits - length + 1)
    pattern = 1 | (1 << (length - 1)) | (rng.getrandbits(length) if length > 2 else 0)
    w = int.from_bytes(b, "little") ^ (pattern << start)
    return w.to_bytes(len(b), "little")


def _replace_byte(rng: random.Random, b: bytes) -> bytes:
    i = rng.randrange(len(b))
    return b[:i] + bytes((b[i] ^ rng.randint(1, 255),)) + b[i + 1:]


def _drop_byte(rng: random.Random, b: bytes) -> bytes:
    i = rng.randrange(len(b))
    return b[:i] + b[i + 1:]


def _insert_byte(rng: random.Random, b: bytes) -> bytes:
    i = rng.randrange(len(b) + 1)
    return b[:i] + bytes((rng.randrange(256),)) + b[i:]


def _truncate(rng: random.Random, b: bytes) -> bytes:
    return b[:rng.randrange(len(b))]


def _swap(rng: random.Random, b: bytes) -> bytes:
    if len(b) < 2:
        return _replace_byte(rng, b)
    i = rng.randrange(len(b) - 1)
    if b[i] == b[i + 1]:
        return _replace_byte(rng, b)
    return b[:i] + b[i + 1:i + 2] + b[i:i + 1] + b[i + 2:]


def _scatter3(rng: random.Random, b: bytes) -> bytes:
    out = bytearray(b)
    for i in rng.sample(range(len(out)), min(3, len(out))):
        out[i] ^= rng.randint(1, 255)
    return bytes(out)


Damage = Callable[[random.Random, bytes], bytes]
SERIAL_DAMAGE: dict[str, Damage] = {
    "flip_1_bit": lambda r, b: _flip_bits(r, b, 1),
    "flip_2_bits": lambda r, b: _flip_bits(r, b, 2),
    "flip_3_bits": lambda r, b: _flip_bits(r, b, 3),
    "burst_16_bits": _burst,
    "byte_replaced": _replace_byte,
    "byte_lost": _drop_byte,
    "byte_inserted": _insert_byte,
    "frame_cut": _truncate,
    "bytes_swapped": _swap,
}


class _Sink:
    """Frames handed on by the stream decoder since the last clear."""

    def __init__(self) -> None:
        self.frames: list[tuple[int, bytes]] = []

    def __call__(self, cmd_id: int, payload: bytes) -> None:
        self.frames.append((cmd_id, bytes(payload)))


def _serial_one(dec: serial_codec.FrameDecoder, sink: _Sink, body: bytes,
                sent: tuple[int, bytes] | None) -> tuple[int, int]:
    """Feed one frame body (no delimiter) + delimiter; (accepted, accepted_wrong)."""
    sink.frames.clear()
    dec.feed(body + b"\x00")
    accepted = len(sink.frames)
    wrong = sum(1 for f in sink.frames if f != sent)
    # The same bytes through decode_frame, part by part: the same verdict, only ProtocolError.
    direct = []
    for part in body.split(b"\x00"):
        if part:
            try:
                c, p = serial_codec.decode_frame(part)
                direct.append((c, bytes(p)))
            except ProtocolError:
                pass
    if direct != sink.frames:
        raise AssertionError(f"stream decoder and decode_frame disagree on {body.hex()}")
    return accepted, wrong


def _counts() -> dict[str, int]:
    """The tally of one kind of frame."""
    return {"frames": 0, "accepted": 0, "accepted_wrong": 0, "valid_rejected": 0}


def _totals(kinds: dict[str, dict[str, int]], unexpected: list[str], frames: int,
            frames_per_s: float) -> dict[str, Any]:
    """A codec's result: the totals over the kinds, then the kinds."""
    return {
        "frames": frames,
        "accepted_wrong": sum(k["accepted_wrong"] for k in kinds.values()),
        "valid_rejected": sum(k["valid_rejected"] for k in kinds.values()),
        "unexpected_exceptions": len(unexpected),
        "first_unexpected": unexpected[0] if unexpected else None,
        "frames_per_s": frames_per_s,
        "kinds": kinds,
    }


def _serial_case(rng: random.Random, i: int, n: int,
                 models: list[str]) -> tuple[str, bytes, bool, tuple[int, bytes] | None]:
    """Frame `i`: (kind, the bytes on the wire, whether it must be accepted, what was sent);
    the frames after the first `n` are damaged beyond the CRC's guarantee."""
    msg = rng.choice(protocol.MESSAGES)
    payload = random_payload(rng, msg)
    sent = (msg.cmd_id, payload)
    body = serial_codec.frame(msg.cmd_id, payload)[:-1]
    if i >= n:
        return "scattered_3_bytes", _scatter3(rng, body), False, sent
    r = rng.random()
    if r < 0.2:
        return "valid", body, True, sent
    if r < 0.3:
        wire = bytes(rng.randrange(256) for _ in range(rng.randint(1, 2 * serial_codec.MAX_WIRE)))
        return "random_bytes", wire, False, None
    if r < 0.35:
        other = rng.choice(protocol.MESSAGES)
        second = serial_codec.frame(other.cmd_id, random_payload(rng, other))[:-1]
        return "delimiter_lost", body + second, False, sent
    kind = models[i % len(models)]
    return kind, SERIAL_DAMAGE[kind](rng, body), False, sent


def bench_serial(n: int, seed: int = 1) -> dict[str, Any]:
    rng = random.Random(seed)
    sink = _Sink()
    dec = serial_codec.FrameDecoder(sink)
    dec.feed(b"\x00")           # synchronised, as after the first delimiter on a live link
    kinds: dict[str, dict[str, int]] = {}
    unexpected: list[str] = []
    models = list(SERIAL_DAMAGE)
    n_beyond = max(1, n // 10)
    start = time.perf_counter()
    for i in range(n + n_beyond):
        kind, wire, expect, sent = _serial_case(rng, i, n, models)
        try:
            accepted, wrong = _serial_one(dec, sink, wire, sent)
        except Exception as exc:  # noqa: BLE001 - counting them is the point
            unexpected.append(f"{kind}: {type(exc).__name__}: {exc}")
            continue
        k = kinds.setdefault(kind, _counts())
        k["frames"] += 1
        k["accepted"] += accepted
        k["accepted_wrong"] += wrong
        if expect and accepted != 1:
            k["valid_rejected"] += 1
    elapsed = time.perf_counter() - start
    beyond = kinds.pop("scattered_3_bytes", {"frames": 0, "accepted_wrong": 0})
    out = _totals(kinds, unexpected, sum(k["frames"] for k in kinds.values()), (n + n_beyond) / elapsed)
    out["beyond_crc_guarantee"] = {"model": "scattered_3_bytes", "frames": beyond["frames"],
                                   "accepted_wrong": beyond["accepted_wrong"]}
    return out


# --- CAN ----------------------------------------------------------------------------------

class DbcOracle:
    """What the shipped DBC says about a received frame, read with cantools only."""

    def __init__(self) -> None:
        db = can_codec.load_dbc()
        self._msgs = {}
        for m in db.messages:
            used = 0
            for s in m.signals:
                used |= ((1 << s.length) - 1) << s.start
            self._msgs[m.frame_id & protocol.CMD_MASK] = (m, used)

    def decode(self, arb: int, data: bytes, ext: bool, rtr: bool, fd: bool) -> dict[str, float] | None:
        """Physical values of a valid frame, None for one the DBC does not allow."""
        if ext or rtr or fd or not 0 <= arb <= 0x7FF:
            return None
        entry = self._msgs.get(arb & protocol.CMD_MASK)
        if entry is None:
            return None
        m, used = entry
        if len(data) != m.length or int.from_bytes(data, "little") & ~used:
            return None
        raw = m.decode(data, decode_choices=False, scaling=False)
        for s in m.signals:
            r = raw[s.name]
            if s.is_float:
                # Not expressible in a DBC: the protocol forbids inf and non-canonical NaN.
                if not math.isfinite(r) and not (math.isnan(r) and _canonical_nan(data, s.start)):
                    return None
                continue
            if s.choices is not None and r not in s.choices:
                return None
            if s.minimum is not None and (r * s.scale + s.offset) < s.minimum - 1e-9 * abs(s.scale):
                return None
            if s.maximum is not None and (r * s.scale + s.offset) > s.maximum + 1e-9 * abs(s.scale):
                return None
        return m.decode(data, decode_choices=False, scaling=True)


def _canonical_nan(data: bytes, start: int) -> bool:
    return (int.from_bytes(data, "little") >> start) & 0xFFFFFFFF == 0x7FC00000


def _same(a: float, b: float) -> bool:
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)


def _can_case(rng: random.Random) -> tuple[str, int, bytes, bool, bool, bool]:
    """One frame: (kind, arbitration id, data, extended, remote, FD)."""
    msg = rng.choice(protocol.MESSAGES)
    node = rng.randint(0, protocol.MAX_NODE_ID)
    arb = protocol.can_id(node, msg.cmd_id)
    data = random_payload(rng, msg)
    r = rng.random()
    if r < 0.2:
        return "valid", arb, data, False, False, False
    if r < 0.4:
        arb = rng.randrange(0x800)
        return "random_frame", arb, bytes(rng.randrange(256) for _ in range(rng.randint(0, 8))), False, False, False
    if r < 0.55:
        data = _flip_bits(rng, data, rng.randint(1, 3)) if data else bytes((rng.randrange(1, 256),))
        return "data_bits_flipped", arb, data, False, False, False
    if r < 0.7:
        length = rng.randint(0, 8)
        while length == msg.length:
            length = rng.randint(0, 8)
        data = (data + bytes(rng.randrange(256) for _ in range(8)))[:length]
        return "wrong_dlc", arb, data, False, False, False
    if r < 0.85:
        return "id_bits_flipped", arb ^ (1 << rng.randrange(11)), data, False, False, False
    which = rng.randrange(3)
    ext, rtr, fd = which == 0, which == 1, which == 2
    if ext:
        arb = rng.randrange(1 << 29)
    return "not_classic", arb, data, ext, rtr, fd


def _can_decode(arb: int, data: bytes, ext: bool, rtr: bool, fd: bool) -> dict[str, float] | None:
    """What our codec makes of a frame: its physical values, None for a rejected one."""
    try:
        _, cmd_id, payload = can_codec.decode(arb, data, is_extended_id=ext, is_remote_frame=rtr, is_fd=fd)
        return protocol.BY_ID[cmd_id].decode(payload)
    except ProtocolError:
        return None


def bench_can(n: int, seed: int = 1) -> dict[str, Any]:
    rng = random.Random(seed)
    oracle = DbcOracle()
    kinds: dict[str, dict[str, int]] = {}
    unexpected: list[str] = []
    start = time.perf_counter()
    for _ in range(n):
        kind, arb, data, ext, rtr, fd = _can_case(rng)
        k = kinds.setdefault(kind, _counts())
        k["frames"] += 1
        try:
            ours = _can_decode(arb, data, ext, rtr, fd)
            truth = oracle.decode(arb, data, ext, rtr, fd)
        except Exception as exc:  # noqa: BLE001
            unexpected.append(f"{kind}: {type(exc).__name__}: {exc}")
            continue
        if ours is not None:
            k["accepted"] += 1
            if truth is None or set(ours) != set(truth) or not all(_same(ours[s], truth[s]) for s in ours):
                k["accepted_wrong"] += 1
        elif truth is not None:
            k["valid_rejected"] += 1
        if kind == "valid" and truth is None:
            k["valid_rejected"] += 1        # the generator and the DBC disagree
    elapsed = time.perf_counter() - start
    return _totals(kinds, unexpected, n, n / elapsed)


def bench_codecs(n: int = 10**6, seed: int = 1) -> dict[str, Any]:
    """`n` random and corrupted frames through the serial and the CAN codec."""
    return {"frames_per_codec": n, "seed": seed, "serial": bench_serial(n, seed),
            "can": bench_can(n, seed)}


def main(argv: list[str] | None = None) -> int:
    import json

    ap = argparse.ArgumentParser(prog="python -m benchmarks.codecs", description=first_line(__doc__))
    ap.add_argument("--frames", type=int, default=10**6, help="frames per codec (default 10^6)")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    out = bench_codecs(args.frames, args.seed)
    print(json.dumps(out, indent=2))
    bad = sum(out[c]["accepted_wrong"] + out[c]["unexpected_exceptions"] + out[c]["valid_rejected"]
              for c in ("serial", "can"))
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
