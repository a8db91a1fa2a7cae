"""The serial driver over pseudo-terminals: to the virtual DSP, and to a scripted peer."""

from __future__ import annotations

import os
import time
import tty

import pytest

from rtctl.drivers.wire import can_codec, protocol, serial_codec
from rtctl.drivers.base import DriverInitError, DriverIOError
from rtctl.drivers.registry import make_driver
from rtctl.drivers.backends.serial_driver import SerialDriver
from support.dsp import DspProcess, spin, spin_until


@pytest.fixture(scope="module")
def dsp():
    with DspProcess("--transport", "serial", "--port", "pty", "--initial-position-mm", "30", "--watchdog-ms", "2000") as p:
        yield p


def test_driver_talks_to_the_virtual_dsp(dsp):
    with make_driver("serial", port=dsp.port, baud=921600) as d:
        assert d.version[0] == protocol.PROTOCOL_VERSION
        assert d.status().extra["resolution_m"] == pytest.approx(1e-5)
        fb = d.read()
        spin(d, 30, 0.0, enable=False)
        x0 = d.read().position_m
        assert x0 == pytest.approx(0.030, abs=2e-5)
        seq0 = fb.seq
        assert spin_until(d, lambda: d.read().position_m > x0 + 1e-3, 0.004)   # + current extends
        assert spin_until(d, lambda: d.device_state == protocol.STATE_ENABLED, 0.004)
        fb = d.read()
        st = d.status()
        x1 = fb.position_m
        assert fb.seq > seq0 and st.extra["feedback_lost"] == 0
        assert st.crc_errors == 0 and st.decode_errors == 0
        assert 0 < d.rtt_s < 0.5
        assert spin_until(d, lambda: d.read().position_m < x1 - 1e-3, -0.004)
        d.write(0.0, False)


def test_parameter_read_back_over_the_link(dsp):
    # bring-up: the DSP's firmware parameters, read while the link is up (not in the cycle)
    with make_driver("serial", port=dsp.port) as d:
        assert d.request_param(protocol.PARAM_WATCHDOG_S) == pytest.approx(2.0, rel=1e-6)
        assert d.request_param(protocol.PARAM_STROKE_M) == pytest.approx(0.075, rel=1e-6)
        assert d.request_param(protocol.PARAM_LOOP_RATE_HZ) == pytest.approx(1000.0)


def test_resolution_mismatch_is_refused(dsp):
    d = SerialDriver(dsp.port, resolution_mm=0.02)
    with pytest.raises(DriverInitError, match="resolution 0.01 mm on the DSP, 0.02 mm in the config"):
        d.open()
    assert not d.status().open


# --- a scripted peer on the master side of a pty --------------------------------------------

@pytest.fixture()
def peer():
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    yield master, os.ttyname(slave)
    for fd in (master, slave):
        try:
            os.close(fd)
        except OSError:
            pass


def feedback(position: int, seq: int, t: float = 0.0) -> bytes:
    return serial_codec.encode_frame(protocol.CMD_FEEDBACK, protocol.FEEDBACK.encode(
        {"position": position, "seq": seq, "cmd_seq": 0, "faults": 0, "time": t}))


def test_resync_after_garbage_counts_crc_errors_and_keeps_newest(peer):
    master, path = peer
    with SerialDriver(path, handshake=False, resolution_mm=0.01) as d:
        corrupt = bytearray(feedback(111, 1))
        corrupt[4] ^= 0x01
        os.write(master, b"\x00" + feedback(100, 0) + b"\x13\x37garbage\x00" + bytes(corrupt)
                 + feedback(200, 2) + feedback(300, 3))
        time.sleep(0.05)
        fb = d.read()
        st = d.status()
        assert fb.fresh and fb.position_m == pytest.approx(0.003)      # the newest of three
        assert fb.seq == 3 and st.extra["feedback_lost"] == 1           # seq 1 was the bad one
        assert st.crc_errors == 1 and st.decode_errors == 1 and st.frames_rx == 3
        time.sleep(0.02)
        fb = d.read()
        assert not fb.fresh and fb.age_s >= 0.02 and fb.position_m == pytest.approx(0.003)


def test_device_time_and_seq_unwrap(peer):
    master, path = peer
    with SerialDriver(path, handshake=False, resolution_mm=0.01) as d:
        os.write(master, b"\x00" + feedback(0, 254, 0.65))
        time.sleep(0.02)
        d.read()
        os.write(master, feedback(0, 1, 0.01))        # 3 frames later, 20 ms later, both wrapped
        time.sleep(0.02)
        fb = d.read()
        assert fb.seq == 257 and fb.device_time_s == pytest.approx(0.66536, abs=1e-9)


def test_sent_command_decodes_with_cantools(peer):
    master, path = peer
    with SerialDriver(path, handshake=False, resolution_mm=0.01) as d:
        d.write(-0.0123, True)
        time.sleep(0.02)
        wire = os.read(master, 100)
    assert wire.endswith(b"\x00") and wire.count(b"\x00") == 1
    cmd_id, payload = serial_codec.decode_frame(wire[:-1])
    values = can_codec.load_dbc().decode_message(protocol.can_id(protocol.DEFAULT_NODE_ID, cmd_id), payload)
    assert values["current"] == pytest.approx(-0.0123, abs=1e-9)
    assert values["enable"] == 1 and values["seq"] == 1


def test_silent_peer_fails_open_with_one_line(peer):
    master, path = peer
    d = SerialDriver(path, open_timeout_s=0.2)
    with pytest.raises(DriverInitError) as exc:
        d.open()
    assert "no answer from the DSP within 0.2 s" in str(exc.value) and "\n" not in str(exc.value)


def test_vanished_peer_is_an_io_error(peer):
    master, path = peer
    d = SerialDriver(path, handshake=False, resolution_mm=0.01)
    d.open()
    os.close(master)
    with pytest.raises(DriverIOError) as exc:
        for _ in range(3):
            d.read()
            d.write(0.0, False)
    assert str(exc.value).startswith(f"serial {path}:") and "\n" not in str(exc.value)
    d.close()
    with pytest.raises(DriverIOError, match="closed"):
        d.read()


def test_open_errors_are_driver_init_errors():
    with pytest.raises(DriverInitError, match="cannot open"):
        SerialDriver("/nonexistent/ttyX", handshake=False, resolution_mm=0.01).open()
    with pytest.raises(DriverInitError, match="baud"):
        SerialDriver("loop://", baud=-1)
    with pytest.raises(DriverInitError, match="unexpected keyword argument 'bogus'"):
        make_driver("serial", port="loop://", bogus=1)
    # the run's world is for a backend that simulates it: a real link's backend takes none of it
    d = make_driver("serial", {"period_s": 1e-3, "x0_m": 0.03}, port="loop://", handshake=False,
                    resolution_mm=0.01)
    assert isinstance(d, SerialDriver) and not d.RUN_OPTIONS
    with pytest.raises(DriverInitError, match="resolution_mm is required"):
        SerialDriver("loop://", handshake=False)


def test_pyserial_url_works(peer):
    # loop:// echoes the host's own commands: valid frames, but not the DSP's.
    with SerialDriver("loop://", handshake=False, resolution_mm=0.01) as d:
        d.write(0.001, True)
        d.write(0.001, True)
        d.read()
        st = d.status()
        assert st.frames_tx == 2 and st.frames_rx == 0 and st.extra["foreign_frames"] == 1
        assert st.extra["low_latency"] == 0.0
