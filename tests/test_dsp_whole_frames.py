"""The virtual DSP writes whole frames or none to a slow reader (issue 11, row 14).

A reader that does not keep up fills the pty; a real adapter then drops frames, it never
sends half of one. The DSP's port is written far past the pty's buffer without reading,
then drained: every slcan line must be a complete frame, and the frames received plus
those counted as dropped must be all that were sent.
"""

from __future__ import annotations

import os
import re
import tty

from rtctl.drivers.backends import slcan_device
from rtctl.hil.dsp.ports import FdPort as _FdPort

FRAME = re.compile(rb"t[0-9A-F]{3}([0-8])([0-9A-F]*)")


def drain(fd: int) -> bytes:
    out = b""
    while True:
        try:
            chunk = os.read(fd, 65536)
        except BlockingIOError:
            return out
        if not chunk:
            return out
        out += chunk


def test_slow_reader_gets_whole_slcan_frames_or_none():
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(slave, False)
    port = _FdPort(master, keep_fd=slave)
    sent = 0
    wire = b""
    try:
        for burst in range(6):              # write well past the buffer, then read some
            for i in range(3000):
                port.write(slcan_device.encode_frame(0x22, bytes([i & 0xFF, burst, 1, 2, 3, 4, 5, 6])))
                sent += 1
            wire += drain(slave)
        for _ in range(3):                  # the begun frame is completed by the next reads
            port.read()
            wire += drain(slave)
    finally:
        port.close()
    assert port.tx_dropped > 0, "the test did not overfill the pty"
    received = [x for x in wire.split(b"\r") if x]
    for line in received:
        m = FRAME.fullmatch(line)
        assert m is not None and len(m.group(2)) == 2 * int(m.group(1)), line[:80]
    assert len(received) + port.tx_dropped == sent
