"""The C reference of the device side (firmware/): it builds warning-free with the system C
compiler, its codecs agree with the host's (drivers/wire/) frame for frame, and the host's
own serial driver and daemon run against it on a pseudo-terminal as against the board."""

from __future__ import annotations

import binascii
import ctypes
import random
import subprocess
import sys

import pytest

from conftest import CONFIGS, ROOT, assert_daemon_ran
from support import firmware

pytestmark = pytest.mark.skipif(firmware.compiler() is None, reason="no C compiler")


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    so = firmware.build(tmp_path_factory.mktemp("fw"), shared=True)
    lib = ctypes.CDLL(str(so))
    lib.rt_crc16.restype = ctypes.c_uint16
    lib.rt_serial_frame.restype = ctypes.c_size_t
    lib.rt_cobs_decode.restype = ctypes.c_int
    lib.rt_can_id.restype = ctypes.c_uint16
    return lib


def test_crc_cobs_frames_and_can_ids_agree_with_the_hosts_codecs(lib):
    """10^4 seeded random messages: the C frame is the Python frame byte for byte, and decodes back."""
    from rtctl.drivers.wire import cobs, protocol, serial_codec

    rng = random.Random(2026)
    out = ctypes.create_string_buffer(32)
    back = ctypes.create_string_buffer(32)
    for _ in range(10_000):
        cmd_id = rng.randrange(1, 8)
        payload = bytes(rng.randrange(256) if rng.random() < 0.7 else 0 for _ in range(rng.randrange(9)))
        assert lib.rt_crc16(payload, len(payload)) == binascii.crc_hqx(payload, 0xFFFF)
        n = lib.rt_serial_frame(cmd_id, payload, len(payload), out)
        wire = out.raw[:n]
        assert wire == serial_codec.frame(cmd_id, payload)
        m = lib.rt_cobs_decode(wire[:-1], n - 1, back, 32)
        assert back.raw[:m] == cobs.decode(wire[:-1])
        node = rng.randrange(64)
        assert lib.rt_can_id(node, cmd_id) == protocol.can_id(node, cmd_id)
    assert lib.rt_cobs_decode(b"\x05\x01", 2, back, 32) == -1      # a code running past the end


def test_the_cores_unit_checks_pass(tmp_path):
    """firmware/test_rtdsp.c: CAN frame checks, COMMAND layout, clamp, watchdog, latch, hold."""
    exe = tmp_path / "test_rtdsp"
    build = subprocess.run([firmware.compiler(), *firmware.CFLAGS, "-o", str(exe), str(firmware.FIRMWARE / "rtdsp.c"),
                            str(firmware.FIRMWARE / "test_rtdsp.c"), "-lm"], capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    run = subprocess.run([str(exe)], capture_output=True, text=True, timeout=30)
    assert run.returncode == 0 and run.stdout.strip() == "ok", run.stdout


def test_the_host_runs_against_the_c_device_over_a_pty(tmp_path):
    """`rtctl run` with the shipped serial config, its handshake and its 1 kHz loop, against
    the C reference: it runs, holds, and stops cleanly (the device saw its commands)."""
    from rtctl.config import load_config

    exe = firmware.build(tmp_path)
    cfg = load_config(CONFIGS / "serial-dsp.yaml")
    rig = tmp_path / "rig.yaml"
    rig.write_text("extends: serial-dsp.yaml\ndaemon: {sched_fifo_priority: 50}\nenvelope: {host_stall_ms: 1000}\n")
    with firmware.FirmwareProcess(exe, *firmware.sim_args(cfg)) as dev:
        proc = subprocess.run([sys.executable, "-m", "rtctl", "run", "--config", str(rig), "--port", dev.port,
                               "--duration-s", "2", "--socket", str(tmp_path / "s")],
                              cwd=ROOT, capture_output=True, text=True, timeout=60)
        exit_line = dev.stop()
    assert_daemon_ran(proc)
    assert "running: pid at 1000 Hz on serial" in proc.stderr
    rx_ok = int(firmware.parse(exit_line)["rx_ok"])
    assert rx_ok > 1000, exit_line      # ~2000 commands in 2 s
